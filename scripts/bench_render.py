#!/usr/bin/env python
"""Render time of the Fig. 10 still life with BTF materials vs the same scene with diffuse +
bitmap materials (llvm, 256², 64 spp, median of 5, same run), and the memory of the loaded BTFs.

Target: BTF / diffuse time ratio <= 1.5.  Assets (meshes, textures, ground-truth BTFs) are made
in ASSETS (default /tmp/mitsuba_btf_bench_assets) unless present; ``--btf-size`` sets their texels.

The BTF scene is rendered twice, interleaved: with the plugin's exact lookup (the default:
the query's own M nearest settings, :mod:`mitsuba_btf.plugin.candidates`) and with the former
approximate one (``--approximate``: the M settings nearest each 4-D cell's centre, 4 gathers).

    .venv/bin/python scripts/bench_render.py [--assets DIR] [--res 256] [--spp 64] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

import mitsuba_btf
import mitsuba as mi
from mitsuba_btf.scene_assets import prepare_assets, scenes_dir


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--assets", default="/tmp/mitsuba_btf_bench_assets")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--btf-size", type=int, default=64)
    ap.add_argument("--no-approximate", dest="approximate", action="store_false",
                    help="skip the render with the approximate lookup")
    a = ap.parse_args()
    prepare_assets(a.assets, size=a.btf_size, progress=False)
    print(f"variant {mi.variant()}, {a.res}x{a.res}, {a.spp} spp, median of {a.repeats}")
    defs = {"assets": a.assets, "width": str(a.res), "height": str(a.res), "spp": str(a.spp)}
    scenes, loaded = {}, {}
    names = ["fig10_diffuse", "fig10_still_life"] + (["fig10_still_life approximate"] if a.approximate else [])
    for name in names:
        before = rss_bytes()
        with _approximate_lookup(name.endswith("approximate")):
            scenes[name] = mi.load_file(str(scenes_dir() / f"{name.split()[0]}.xml"), **defs)
        loaded[name] = rss_bytes() - before
        t = time.perf_counter()
        np.array(mi.render(scenes[name], seed=0))  # compiles
        print(f"{name}: first render (with compilation) {time.perf_counter() - t:.2f} s; "
              f"RSS growth on load {loaded[name] / 2**20:.1f} MiB")
    # Interleaved A/B renders, so that load from other processes hits both alike.
    times = {k: [] for k in scenes}
    for k in range(a.repeats):
        for name, scene in scenes.items():
            t = time.perf_counter()
            np.array(mi.render(scene, seed=k + 1))
            times[name].append(time.perf_counter() - t)
    results = {k: (statistics.median(v),) for k, v in times.items()}
    for name, v in times.items():
        print(f"{name}: median {results[name][0]:.2f} s over {len(v)} renders ({', '.join(f'{x:.2f}' for x in v)})")
    seen, texel_total = set(), 0
    for shape in scenes["fig10_still_life"].shapes():
        b = shape.bsdf()
        if hasattr(b, "texel_bytes") and id(b) not in seen:
            seen.add(id(b))
            texel_total += b.texel_bytes
            print(f"  {b.btf.path.name}: {b.N} images {b.Wt}x{b.Ht}x{b.C}, texels {b.texel_bytes / 2**20:.2f} MiB "
                  f"(half), lookup table {b.table_bytes() / 2**20:.2f} MiB")
    # Both scenes share meshes and textures except the materials: the difference of their
    # load-time RSS growth is what the loaded BTFs occupy.
    btf_rss = loaded["fig10_still_life"] - loaded["fig10_diffuse"]
    print(f"loaded BTFs: resident {btf_rss / 2**20:.1f} MiB for {texel_total / 2**20:.1f} MiB of texels "
          f"= {btf_rss / texel_total:.2f} x (target <= 1.1)")
    ratio = results["fig10_still_life"][0] / results["fig10_diffuse"][0]
    print(f"BTF / diffuse render time: {ratio:.2f}  (target <= 1.5: {'PASS' if ratio <= 1.5 else 'FAIL'})")
    if a.approximate:
        r = results["fig10_still_life approximate"][0] / results["fig10_diffuse"][0]
        print(f"approximate lookup / diffuse: {r:.2f}; exact / approximate: {ratio / r:.2f}")


class _approximate_lookup:
    """While active, BTF plugins built get the former approximate 4-D table (no product tables)."""

    def __init__(self, on: bool):
        self.on = on

    def __enter__(self):
        from mitsuba_btf.plugin import interpolation, lookup
        self._saved = interpolation.build_neighbour_table
        if self.on:
            def approximate(*args, **kw):
                return lookup.build_neighbour_table(*args, **{**kw, "product": False, "exact": False})
            interpolation.build_neighbour_table = approximate

    def __exit__(self, *exc):
        from mitsuba_btf.plugin import interpolation
        interpolation.build_neighbour_table = self._saved


if __name__ == "__main__":
    main()
