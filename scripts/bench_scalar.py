#!/usr/bin/env python
"""The ``btf`` BSDF in ``scalar_rgb`` against ``diffuse`` + bitmap, and against the least a Python BSDF costs there.

A scalar variant calls a BSDF once per shading point, so a BSDF written in Python pays the
C++ → Python call (Mitsuba's trampoline) on every ``sample``, ``eval`` and ``pdf``, whatever it
computes.  To separate that floor from the ``btf`` plugin's own work, three materials render the
same sphere (``scripts/bench_load.py``'s scene, ``--size``², ``--spp``) in ``scalar_rgb``, the ``btf``
one a 3 × 8 regular grid (576 settings, 32² texels, made in ``--out``):

- ``diffuse + bitmap``: Mitsuba's C++ plugins, one of the BTF's images as the texture;
- ``python lambert``: a Lambertian BSDF in Python (drjit scalar arithmetic, cosine sampling),
  the floor of any Python BSDF;
- ``btf``: the plugin, defaults (its Eq. 8 / quadrilinear lookup and bilinear texels).

Each round renders the three in a rotated order in one child process (scalar variants compile
no kernels); the figures are medians over ``--rounds``.  Printed: seconds, each ratio to
``diffuse + bitmap`` and ``btf`` ÷ ``python lambert``, and the load average.

    .venv/bin/python scripts/bench_scalar.py [--out /tmp/bench_scalar] [--size 64] [--spp 4] [--rounds 3] [--json F]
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
import mitsuba as mi
mi.set_variant("scalar_rgb")
import drjit as dr
import numpy as np
import mitsuba_btf
sys.path.insert(0, sys.argv[4])
from bench_load import _sphere
from mitsuba_btf.io.btf import BTF
path, size, spp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
order = json.loads(sys.argv[5])


class PythonLambert(mi.BSDF):
    def __init__(self, props):
        super().__init__(props)
        self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [self.m_flags]

    def sample(self, ctx, si, s1, s2, active=True):
        bs = mi.BSDFSample3f()
        bs.wo = mi.warp.square_to_cosine_hemisphere(s2)
        bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
        bs.eta, bs.sampled_type, bs.sampled_component = 1.0, +mi.BSDFFlags.DiffuseReflection, 0
        ok = (mi.Frame3f.cos_theta(si.wi) > 0) & (bs.pdf > 0)
        return bs, dr.select(ok, mi.Color3f(0.5), 0.0)

    def eval(self, ctx, si, wo, active=True):
        c = mi.Frame3f.cos_theta(wo)
        ok = (mi.Frame3f.cos_theta(si.wi) > 0) & (c > 0)
        return dr.select(ok, mi.Color3f(0.5 * dr.inv_pi) * c, 0.0)

    def pdf(self, ctx, si, wo, active=True):
        ok = mi.Frame3f.cos_theta(si.wi) > 0
        return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

    def to_string(self):
        return "PythonLambert[]"


mi.register_bsdf("bench_python_lambert", lambda props: PythonLambert(props))
img = np.asarray(BTF.open(path).image_at(0), np.float32)
bsdfs = {"diffuse + bitmap": {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(img), "raw": True}},
         "python lambert": {"type": "bench_python_lambert"},
         "btf": {"type": "btf", "filename": path}}
out = {}
for name in order:
    d = _sphere(bsdfs[name])
    d["sensor"]["film"].update(width=size, height=size)
    d["sensor"]["sampler"]["sample_count"] = spp
    scene = mi.load_dict(d)
    t = time.perf_counter()
    np.asarray(mi.render(scene, seed=1))
    out[name] = time.perf_counter() - t
print(json.dumps(out))
"""

MODES = ("diffuse + bitmap", "python lambert", "btf")


def load() -> str:
    return "load average %.1f %.1f %.1f on %d CPUs" % (*os.getloadavg(), os.cpu_count() or 0)


def ensure_btf(folder: Path) -> Path:
    """A 3 × 8 regular-grid BTF (576 settings) of 32² RGB images in ``folder`` (made once)."""
    import numpy as np
    from mitsuba_btf.directions import regular_grid
    from mitsuba_btf.io.btf import BTF
    path = folder / "scalar_grid3x8.btf"
    S = regular_grid(3, 8)
    b = BTF.create(path, S, (32, 32, 3), {"material": "bench"}, resume=path.exists())
    base = np.random.default_rng(0).uniform(0.2, 0.8, (32, 32, 3)).astype(np.float32)
    for i in b.missing(verify=False):
        b.write(i, base * np.float32(0.5 + 0.5 * np.cos(np.radians(S[i, 2]))))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="/tmp/bench_scalar")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    for name in ("size", "spp", "rounds"):
        if getattr(a, name) < 1:
            print(f"bench_scalar: --{name} must be at least 1, got {getattr(a, name)}", file=sys.stderr)
            return 2
    Path(a.out).mkdir(parents=True, exist_ok=True)
    path = ensure_btf(Path(a.out))
    print(f"== btf in scalar_rgb: sphere {a.size}², {a.spp} spp, {a.rounds} rounds, BTF {path} [{load()}] ==", flush=True)
    times = {m: [] for m in MODES}
    for r in range(a.rounds):
        order = list(MODES[r % 3:] + MODES[:r % 3])
        p = subprocess.run([sys.executable, "-c", CHILD, str(path), str(a.size), str(a.spp),
                            str(Path(__file__).resolve().parent), json.dumps(order)],
                           capture_output=True, text=True, check=False)
        if p.returncode != 0:
            print(f"bench_scalar: a child render failed:\n{p.stderr[-2000:]}", file=sys.stderr)
            return 1
        for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items():
            times[k].append(v)
    med = {m: statistics.median(v) for m, v in times.items()}
    base = med["diffuse + bitmap"]
    for m in MODES:
        print(f"  {m:18s} {med[m]:8.2f} s   {med[m] / base:7.1f} × diffuse + bitmap")
    floor = med["python lambert"] / base
    print(f"  btf ÷ python lambert: {med['btf'] / med['python lambert']:.1f} ×; the Python call alone costs "
          f"{floor:.1f} × diffuse + bitmap  [{load()}]")
    print(f"  target btf <= 20 × diffuse + bitmap: {'PASS' if med['btf'] <= 20 * base else 'FAIL'}"
          + ("" if floor <= 20 else " (out of reach of any Python BSDF: the Lambert floor alone is above it)"))
    if a.json:
        a.json.write_text(json.dumps({"size": a.size, "spp": a.spp, "rounds": a.rounds, "seconds": times,
                                      "median_s": med}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
