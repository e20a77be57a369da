#!/usr/bin/env python
"""Compressed BTFs: file size and PSNR for several K, plugin memory, and the Fig. 10 render time
from the compressed vs the uncompressed BTF (interleaved, same run) with the PSNR between the renders.

Targets (issue): a 3600 x 256² RGB BTF from the synthesis stage compresses to <= 150 MB at mean
PSNR >= 36 dB; loaded plugin <= 250 MB; render time <= 1.5 x uncompressed.

The render comparison uses the smallest K that reaches 36 dB (else the largest), or
``--render-components``.  PSNR peak: the largest 99.9th percentile of 20 source images.

    .venv/bin/python scripts/bench_compress.py BTF [--components 16,32,64,128] [--render-components K] [--per-view]
        [--assets DIR] [--spp 16] [--res 256] [--repeats 5]

The 3600 x 256² BTFs of the README (coherent, relit: about 8 minutes here with
``--workers 2``; add ``--no-relight`` for the exactly low-rank variant, 1 minute)::

    B=.venv/bin/mitsuba-btf; T=/tmp/b
    $B capture pebbles $T/samples --conditions curet --size 256 --spp 16
    $B recover $T/samples $T/rec
    $B synth-height $T/rec/height.exr $T/h.exr --size 256 --tileable --coords-out $T/c.exr
    $B synthesize $T/samples --height $T/h.exr --method coherent --coords $T/c.exr --recovered $T/rec \
        $T/cohr.btf --grid 5x12 --refs 4 --workers 2
    .venv/bin/python scripts/bench_compress.py $T/cohr.btf --per-view --components 8,16,18
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import mitsuba_btf
import mitsuba as mi
from mitsuba_btf.compress import compress_btf
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.metrics import psnr
from mitsuba_btf.scene_assets import prepare_assets, scenes_dir


def folder_mb(p: Path) -> float:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) / 1e6


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("btf")
    ap.add_argument("--components", default="16,32,64,128")
    ap.add_argument("--render-components", type=int, help="K of the render comparison")
    ap.add_argument("--per-view", action="store_true", help="per-view factorization (compress --per-view)")
    ap.add_argument("--assets", default="/tmp/mitsuba_btf_bench_assets")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    src = BTF.open(a.btf)
    peak = max(float(np.percentile(src.image_at(i), 99.9)) for i in range(0, len(src), max(1, len(src) // 20)))
    print(f"{src.path.name}: {len(src)} settings, {src.shape}, {folder_mb(src.path):.1f} MB on disk")
    work = Path(tempfile.mkdtemp(prefix="bench_compress."))
    ks = [int(x) for x in a.components.split(",")]
    if a.render_components and a.render_components not in ks:
        ks.append(a.render_components)
    ref = src.load_all(np.float16)  # read once: 3600 x 256² RGB is 1.4 GB as half floats
    results = []
    for k in ks:
        t = time.perf_counter()
        c = compress_btf(src, work / f"k{k}.btf", k, per_view=a.per_view)
        dt = time.perf_counter() - t
        ps = [psnr(c.image_at(i), ref[i].astype(np.float32), peak) for i in range(len(src))]
        results.append((k, c, float(np.mean(ps))))
        print(f"K={k:3d}: {folder_mb(c.path):8.1f} MB, mean PSNR {np.mean(ps):.2f} dB (min {np.min(ps):.2f}), "
              f"variance kept {c.meta['compression']['variance_kept']:.4f}, {dt:.1f} s", flush=True)
    del ref
    if a.render_components:
        best = next(c for k, c, _ in results if k == a.render_components)
    else:
        ok = [r for r in results if r[2] >= 36.0]
        best = min(ok, key=lambda r: r[0])[1] if ok else max(results, key=lambda r: r[0])[1]
    prepare_assets(a.assets, progress=False, materials=())
    defs = {"assets": a.assets, "width": str(a.res), "height": str(a.res), "spp": str(a.spp)}
    scenes = {}
    for name, path in (("uncompressed", src.path), (f"compressed K={best.header['meta']['compression']['components']}", best.path)):
        p = str(Path(path).resolve())
        scenes[name] = mi.load_file(str(scenes_dir() / "fig10_still_life.xml"), torus_btf=p, vase_btf=p, cylinder_btf=p, **defs)
        bs = [s.bsdf() for s in scenes[name].shapes() if hasattr(s.bsdf(), "texel_bytes")]
        print(f"{name}: loaded plugin data {bs[0].texel_bytes / 2**20:.1f} MiB per BTF")
        np.array(mi.render(scenes[name]))  # compile
    times = {k: [] for k in scenes}
    imgs = {}
    for r in range(a.repeats):
        for name, sc in scenes.items():
            t = time.perf_counter()
            imgs[name] = np.array(mi.render(sc, seed=r))
            times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    (u, cname) = list(med)
    print(f"render: uncompressed {med[u]:.2f} s, {cname} {med[cname]:.2f} s, ratio {med[cname] / med[u]:.2f} "
          f"(target <= 1.5); PSNR between the renders {psnr(imgs[cname], imgs[u], float(np.percentile(imgs[u], 99.9))):.2f} dB")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
