#!/usr/bin/env python
"""Render time of the ``btf`` plugin against ``diffuse`` + bitmap, each render in a fresh process.

Every measurement is one child process: it loads the scene (a sphere under a point light, 256²,
16 spp, the variant ``mitsuba_btf`` chooses), then renders it twice with the image read back
inside the timing: the *cold* render (the process's first: tracing, and compiling or loading the
kernels from drjit's cache) and the *warm* one (the same scene again, its kernels compiled).
Children run interleaved, each round in a rotated order, and the figures are medians over the
rounds.  The load average of the machine before and after is printed: ratios from a loaded
machine are not comparable with a quiet one's.

The two figures answer different questions.  A user who renders one image per process (the
``mitsuba-btf render`` command, a scene file) pays the cold time; one who renders many frames of
a loaded scene (an animation, an optimization, ``scripts/bench_load.py --render``, which renders
every scene in one process after a first compiling render) pays the warm time.

Modes: ``diffuse + bitmap`` (the baseline), ``btf`` with ``eq8`` (the M nearest stored
settings blended, bilinear texels), ``btf`` stochastic (one image and one texel drawn by their
weights) and ``btf`` texel reads (one stored image, nearest texel: the floor of any lookup).
Targets: ``eq8`` ≤ 2.0× and stochastic ≤ 1.3× the baseline.  Each mode also counts the
processes, after its first, whose first render compiled a kernel (drjit's kernel cache missed):
a cold render that compiles costs seconds.

The BTF is ``scripts/bench_load.py``'s UBO-density one (81 × 81 = 6561 settings, packed), made
in ``--out`` if missing.

    .venv/bin/python scripts/bench_plugin.py [--out /tmp/bench_load] [--size 64] [--rounds 5]
        [--json docs/data/bench_plugin.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

CHILD = r"""
import json, sys, time
import numpy as np
import mitsuba_btf, mitsuba as mi
from bench_load import _sphere
from mitsuba_btf.io.btf import BTF
path, mode = sys.argv[1], sys.argv[2]
MODE_PARAMS = json.loads(sys.argv[3])
if mode == "diffuse + bitmap":
    img = np.asarray(BTF.open(path).image_at(0), np.float32)
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(img), "raw": True}}
else:
    bsdf = {"type": "btf", "filename": path, **MODE_PARAMS[mode]}
scene = mi.load_dict(_sphere(bsdf))
out = {"variant": mi.variant()}
import drjit as dr
for k, seed in (("cold_s", 1), ("warm_s", 2)):
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        t = time.perf_counter()
        np.array(mi.render(scene, seed=seed))
        out[k] = time.perf_counter() - t
        jit = [h for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT]
    if k == "cold_s":  # kernels compiled by this process's first render: the cache missed them
        out["compiled"] = sum(1 for h in jit if not h.get("cache_hit", False))
print(json.dumps(out))
"""
#: The ``btf`` parameters of each mode; ``diffuse + bitmap`` is the baseline, ``btf texel reads`` the
#: plugin's floor (one stored image, one texel: the lookup's cost without the blend).
MODE_PARAMS = {"btf eq8 + bilinear": {"interpolation": "eq8"},
               "btf stochastic": {"interpolation": "eq8", "stochastic": True},
               "btf texel reads": {"interpolation": "nearest", "filter": "nearest"}}
MODES = ("diffuse + bitmap", *MODE_PARAMS)
#: Render time ÷ diffuse + bitmap the plugin aims at, per mode.
TARGETS = {"btf eq8 + bilinear": 2.0, "btf stochastic": 1.3}


def child(path: Path, mode: str) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parent),
                                                        os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-c", CHILD, str(path), mode, json.dumps(MODE_PARAMS)], capture_output=True,
                       text=True, check=True,
                       env=env)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_load"))
    ap.add_argument("--size", type=int, default=64, help="texel side of the BTF's images (default 64)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.size < 8:
        print("bench_plugin: --rounds must be >= 1 and --size >= 8", file=sys.stderr)
        return 2
    import shutil

    from bench_load import make
    from mitsuba_btf.io.btf import BTF
    a.out.mkdir(parents=True, exist_ok=True)
    images, packed = a.out / f"ubo{a.size}.btf", a.out / f"ubo{a.size}_packed.btf"
    if not (packed / "texels.json").is_file():
        make(images, a.size)
        shutil.rmtree(packed, ignore_errors=True)
        shutil.copytree(images, packed)
        BTF.open(packed).pack(progress=True)
    load_before = os.getloadavg()
    runs = {m: [] for m in MODES}
    for r in range(a.rounds):
        for m in MODES[r % len(MODES):] + MODES[:r % len(MODES)]:
            runs[m].append(child(packed, m))
    load_after = os.getloadavg()
    res = {"rounds": a.rounds, "settings": len(BTF.open(packed)), "size": a.size,
           "variant": runs[MODES[0]][0]["variant"], "load_average": [round(load_before[0], 2), round(load_after[0], 2)],
           "modes": {}}
    for m, rs in runs.items():
        res["modes"][m] = {k: statistics.median(x[k] for x in rs) for k in ("cold_s", "warm_s")}
        # Processes whose first render compiled a kernel (after the first round filled drjit's cache).
        res["modes"][m]["compiling_processes"] = sum(1 for x in rs[1:] if x["compiled"] > 0)
    base = res["modes"]["diffuse + bitmap"]
    print(f"sphere 256², 16 spp, {res['variant']}, {res['settings']} settings of {a.size}², fresh process per "
          f"render pair, median of {a.rounds} interleaved rounds; load average {load_before[0]:.2f} -> "
          f"{load_after[0]:.2f} ({os.cpu_count()} cores)")
    for m, v in res["modes"].items():
        v["cold_ratio"], v["warm_ratio"] = v["cold_s"] / base["cold_s"], v["warm_s"] / base["warm_s"]
        goal = TARGETS.get(m)
        verdict = "" if goal is None else (f"; target <= {goal:.1f} x: cold {'PASS' if v['cold_ratio'] <= goal else 'FAIL'}, "
                                           f"warm {'PASS' if v['warm_ratio'] <= goal else 'FAIL'}")
        if goal is not None:
            v["target"] = goal
        print(f"  {m}: cold {v['cold_s']:.3f} s ({v['cold_ratio']:.2f} x), warm {v['warm_s']:.3f} s "
              f"({v['warm_ratio']:.2f} x diffuse + bitmap){verdict}; {v['compiling_processes']} of {a.rounds - 1} "
              f"later processes compiled a kernel")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
