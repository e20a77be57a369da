#!/usr/bin/env python
"""Seconds per 256² template (16 spp, 256² height field) over >= 20 settings.

Prints the first (compile) call and the median of the repeated calls
separately, the number of kernel compilations after the first call, and as a
baseline measured in the same run, Mitsuba's own ``path`` integrator through
``mi.render`` with an orthographic sensor on the same scene (rebuilt per
setting by ``params.update()``, which is how a plain Mitsuba user would do it).
Target: <= 0.25 s per template here, i.e. a 3600-setting grid in <= 15 min.

    .venv/bin/python scripts/bench_templates.py [--size 256] [--spp 16] [--settings 24] [--material pebbles]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import mitsuba_btf
import mitsuba as mi
from mitsuba_btf.directions import angles_to_vector, regular_grid
from mitsuba_btf.materials import generate
from mitsuba_btf.render import HeightFieldRenderer


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--settings", type=int, default=24)
    ap.add_argument("--material", default="pebbles")
    ap.add_argument("--baseline-settings", type=int, default=6)
    a = ap.parse_args()
    print(f"variant {mi.variant()}, {a.size}² {a.material} height field, {a.spp} spp, gray templates")
    m = generate(a.material, a.size, 0)
    t = time.perf_counter()
    r = HeightFieldRenderer(m.height, None, {"type": "diffuse"}, spp=a.spp)  # templates: constant albedo
    print(f"scene build: {time.perf_counter() - t:.2f} s (border {r.border} texels)")
    grid = regular_grid(5, 12)
    rng = np.random.default_rng(0)
    settings = grid[rng.choice(len(grid), a.settings, replace=False)]
    times = []
    for i, s in enumerate(settings):
        t = time.perf_counter()
        r.render(s, channels="gray", seed=i)
        times.append(time.perf_counter() - t)
        if i == 0:
            compiled_after_first = r.kernel_stats["compiled"]
    rep = statistics.median(times[1:])
    print(f"first call (compile): {times[0]:.3f} s")
    print(f"repeated: median {rep:.3f} s per template over {len(times) - 1} settings "
          f"(min {min(times[1:]):.3f}, max {max(times[1:]):.3f})")
    print(f"kernel compilations after the first call: {r.kernel_stats['compiled'] - compiled_after_first}")
    print(f"3600-setting grid estimate: {rep * 3600 / 60:.1f} min  (target <= 15 min; per template <= 0.25 s: "
          f"{'PASS' if rep <= 0.25 else 'FAIL'})")

    # Baseline: Mitsuba's path integrator via mi.render on an equivalent sensor.
    scene = mi.load_dict({
        "type": "scene", "hf": r.mesh, "integrator": {"type": "path", "max_depth": 3},
        "light": {"type": "directional", "direction": [0, 0, -1], "irradiance": 1.0},
        "sensor": {"type": "orthographic", "near_clip": 1e-4, "far_clip": 1e7,
                   "to_world": r._sensor_to_world(0, 0, "surface"),
                   "film": {"type": "hdrfilm", "width": a.size, "height": a.size, "pixel_format": "luminance",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": a.spp}}})
    params = mi.traverse(scene)
    bt = []
    for i, s in enumerate(settings[: a.baseline_settings + 1]):
        t = time.perf_counter()
        params["sensor.to_world"] = r._sensor_to_world(s[0], s[1], "surface")
        L = angles_to_vector(s[2], s[3])
        params["light.to_world"] = mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=(-L).tolist(), up=[0, 0, 1])
        params.update()
        np.array(mi.render(scene, seed=i))
        bt.append(time.perf_counter() - t)
    base = statistics.median(bt[1:])
    print(f"baseline mi.render(path, max_depth=3): median {base:.3f} s per template; "
          f"ours / baseline = {rep / base:.2f}")


if __name__ == "__main__":
    main()
