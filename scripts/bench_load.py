#!/usr/bin/env python
"""Load time and memory of the ``btf`` plugin on a UBO-density BTF: per-image EXRs against the pack.

Makes (once, in ``--out``) a BTF of every view with every light of UBO2003's 81 directions
(6561 settings) with ``--size``² RGB half-float images of smooth noise, then loads it with
the plugin in fresh processes, interleaved: as images (6561 EXR decodes) and packed
(``mitsuba-btf pack``: one memory-mapped ``texels.npy``).  Prints the median load time, the
peak RSS of the loading process against the texel bytes, and their ratio (targets:
≤ 3 s at 128², peak ≤ 1.2 × texels + 100 MiB).

``--render`` then renders a sphere under a point light (256², 16 spp, llvm, interleaved, median
of ``--repeats``) with the packed BTF (deterministic ``eq8`` + bilinear, and ``stochastic``)
against ``diffuse`` with a bitmap of the same texel size (targets: ≤ 1.3× and ≤ 1.1×).
``--floor`` adds, in the same interleaved run, the plugin itself with its lookup replaced by
arithmetic on the directions (no search at all): ``stochastic`` on one setting (its hash and
one texel) and the deterministic path on four settings × bilinear (the 16 texels of ``eq8``
with M = 4): what the texel reads cost before any lookup.  And the plugin with ``diffuse`` +
bitmap in place of its BTF (the cost of the Python plugin interface itself).

    .venv/bin/python scripts/bench_load.py [--out /tmp/bench_load] [--size 64] [--repeats 3] [--render [--floor]]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

CHILD = r"""
import json, resource, sys, time
import mitsuba_btf, mitsuba as mi
t = time.perf_counter()
b = mi.load_dict({"type": "btf", "filename": sys.argv[1]})
dt = time.perf_counter() - t
print(json.dumps({"load_s": dt, "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                  "texel_bytes": int(b.texel_bytes), "table": b.lookup.describe()}))
"""


def make(path: Path, size: int) -> None:
    from bench_lookup import ubo_like
    from mitsuba_btf.io.btf import BTF
    from tqdm import tqdm
    S = ubo_like()
    b = BTF.create(path, S, (size, size, 3), {"material": "bench"}, resume=path.exists())
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.8, (size, size, 3)).astype(np.float32)
    todo = b.missing(verify=False)
    for i in tqdm(todo, desc="write", unit="img", disable=not todo):
        b.write(i, base * (0.5 + 0.5 * np.cos(np.radians(S[i, 2]))))


def load(path: Path) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_load"))
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--render", action="store_true", help="also time renders against diffuse + bitmap")
    ap.add_argument("--floor", action="store_true",
                    help="with --render: also time the texel reads alone, without any lookup (module doc)")
    a = ap.parse_args()
    import shutil
    from mitsuba_btf.io.btf import BTF
    a.out.mkdir(parents=True, exist_ok=True)
    images, packed = a.out / f"ubo{a.size}.btf", a.out / f"ubo{a.size}_packed.btf"
    make(images, a.size)
    if not (packed / "texels.json").is_file():
        shutil.rmtree(packed, ignore_errors=True)
        shutil.copytree(images, packed)
        BTF.open(packed).pack(progress=True)
    runs = {"images": [], "packed": []}
    for _ in range(a.repeats):
        for name, p in (("images", images), ("packed", packed)):
            runs[name].append(load(p))
    for name, rs in runs.items():
        t = statistics.median(r["load_s"] for r in rs)
        rss = statistics.median(r["peak_rss"] for r in rs)
        tex = rs[0]["texel_bytes"]
        print(f"{name}: load {t:.2f} s (median of {len(rs)}), peak RSS {rss / 2**20:.0f} MiB for "
              f"{tex / 2**20:.0f} MiB of texels ({rss / tex:.2f} x; target <= 1.2 x + 100 MiB = "
              f"{(1.2 * tex + 100 * 2**20) / 2**20:.0f} MiB); {rs[0]['table']}")
    ratio = statistics.median(r["load_s"] for r in runs["images"]) / statistics.median(r["load_s"] for r in runs["packed"])
    print(f"images / packed load time: {ratio:.1f}")
    if a.render:
        render_ratios(packed, a.size, max(a.repeats, 5), floor=a.floor)
    return 0


def _sphere(bsdf: dict) -> dict:
    import mitsuba as mi
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 3},
            "sensor": {"type": "perspective", "fov": 30, "film": {"type": "hdrfilm", "width": 256, "height": 256},
                       "sampler": {"type": "independent", "sample_count": 16},
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4.5, 1.5], target=[0, 0, 0], up=[0, 0, 1])},
            "light": {"type": "point", "position": [3, -3, 4], "intensity": {"type": "rgb", "value": 40.0}},
            "sphere": {"type": "sphere", "bsdf": bsdf}}


def _floor_bsdf(btf_path: Path) -> None:
    """Register ``bench_floor``: the ``btf`` plugin itself with its lookup replaced by arithmetic.

    ``mode``: ``"one"`` (the stochastic path on one setting: its hash and one texel),
    ``"sixteen"`` (the deterministic path on four settings with weight 1/4, bilinear) or
    ``"texture"`` (its ``reflectance`` texture as ``diffuse`` does, in place of the whole BTF
    lookup).  The settings are chosen by quantizing the light's and view's x components into
    UBO's 81 × 81 index range, so that, as with the real lookup, neighbouring shading points read
    the same few images.  Radiometry and sampling are the plugin's own.
    """
    import drjit as dr
    import mitsuba as mi
    from mitsuba_btf.io.btf import BTF
    from mitsuba_btf.plugin import btf_class
    n = len(BTF.open(btf_path))

    class BenchFloor(btf_class()):
        def __init__(self, props):
            self.mode = props["mode"]
            self.refl = props["reflectance"] if self.mode == "texture" else None
            super().__init__(props)

        def _neighbours(self, wv, wl, active):
            qa = mi.UInt32(dr.clip((wl.x + 1.0) * 40.0, 0.0, 79.0))
            qb = mi.UInt32(dr.clip((wv.x + 1.0) * 40.0, 0.0, 79.0))
            j = (qa * 81 + qb) % n
            if self.mode == "one":
                return [(j, 1.0, None)]
            return [((j + dj) % n, 0.25, None) for dj in (0, 1, 81, 82)]

        def _lookup(self, si, wv, wl, active=True):
            if self.mode == "texture":
                return self.refl.eval(si) * dr.inv_pi * dr.maximum(wl.z, 0.0)
            return super()._lookup(si, wv, wl, active)

    mi.register_bsdf("bench_floor", lambda props: BenchFloor(props))


def render_ratios(btf_path: Path, size: int, repeats: int, floor: bool = False) -> None:
    import time

    import mitsuba as mi
    from mitsuba_btf.io.btf import BTF
    img = np.asarray(BTF.open(btf_path).image_at(0), np.float32)

    def bitmap():
        return {"type": "bitmap", "bitmap": mi.Bitmap(img), "raw": True}
    bsdfs = {"diffuse + bitmap": {"type": "diffuse", "reflectance": bitmap()},
             "btf eq8 + bilinear": {"type": "btf", "filename": str(btf_path), "interpolation": "eq8"},
             "btf stochastic": {"type": "btf", "filename": str(btf_path), "stochastic": True}}
    if floor:
        _floor_bsdf(btf_path)
        f = {"type": "bench_floor", "filename": str(btf_path)}
        bsdfs.update({"floor: Python diffuse + bitmap": {**f, "mode": "texture", "reflectance": bitmap()},
                      "floor: stochastic, 1 setting, no lookup": {**f, "mode": "one", "stochastic": True},
                      "floor: 4 settings x bilinear, no lookup": {**f, "mode": "sixteen"}})
    scenes = {k: mi.load_dict(_sphere(b)) for k, b in bsdfs.items()}
    times = {k: [] for k in scenes}
    for k, s in scenes.items():
        mi.render(s, seed=0)  # compiles
    names = list(scenes)
    for r in range(repeats):
        for k in names[r % len(names):] + names[:r % len(names)]:  # each round starts elsewhere: no order bias
            s = scenes[k]
            t = time.perf_counter()
            np.array(mi.render(s, seed=r + 1))
            times[k].append(time.perf_counter() - t)
    base = statistics.median(times["diffuse + bitmap"])
    print(f"sphere 256², 16 spp, {mi.variant()}, {len(BTF.open(btf_path))} settings of {size}², median of {repeats}:")
    for k, v in times.items():
        print(f"  {k}: {statistics.median(v):.3f} s ({statistics.median(v) / base:.2f} x diffuse + bitmap)")


if __name__ == "__main__":
    raise SystemExit(main())
