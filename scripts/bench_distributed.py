#!/usr/bin/env python
"""BTF synthesis on a Dask cluster (:mod:`mitsuba_btf.execution`): speed-up, overhead, projection.

Measured in one run, on a real ``distributed.LocalCluster`` of this machine:

1. the paper's 5 × 12 × 5 × 12 = 3600-setting job (block copy, the pebbles' capture as samples
   and its height field and albedo as geometry), synthesized by 1 and then 2 local Dask workers
   (one thread each) and, for reference, by this process alone (drjit on every core) and by the
   local process pool; the speed-up is the 1-worker time over the 2-worker time;
2. the scheduler's overhead per task: empty tasks through the same ``Executor.map`` on the
   2-worker cluster (wall time per task), beside the local pool's;
3. the client's cost per image (``BTF.write`` of one image at the projection's size), which
   is serial: the caller alone writes;
4. a projection for a UBO2014-sized grid (151 × 151 = 22,801 settings at 512²) on 8, 32 and
   128 workers, from the measured per-image time (scaled by pixels from two sizes) and the
   overhead and write costs above, with its assumptions printed.

    .venv/bin/python scripts/bench_distributed.py                 # 64², 3600 settings (~10 min here)
    .venv/bin/python scripts/bench_distributed.py --size 256      # the issue's size (~40 min here)
    .venv/bin/python scripts/bench_distributed.py --limit 400     # the first 400 settings only (quick)
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


class _Empty:
    """Factory of the empty task (the overhead measurement)."""

    def __call__(self):
        return lambda t: None


def _job(samples: Path, out: Path, size: int, limit: int | None, grid: str, **where) -> dict:
    """Synthesize (the first ``limit`` settings of) the grid into ``out``.

    Returns the wall seconds, the images made, and the steady-state seconds per image: the
    time from the first tenth of the images to the last over the images in between (start-up
    excluded; cluster tasks of several settings return their images together).
    """
    from mitsuba_btf.render.capture import load_truth
    from mitsuba_btf.synthesis import synthesize_btf
    t = load_truth(samples)
    shutil.rmtree(out, ignore_errors=True)  # a kept work folder's earlier run
    stamps = []
    start = time.perf_counter()
    synthesize_btf(samples, t["height"], out, albedo=t["albedo"], settings=f"grid:{grid}", size=size,
                   progress=False, limit=limit, callback=lambda i: stamps.append(time.perf_counter()), **where)
    wall = time.perf_counter() - start
    k = len(stamps) // 10
    steady = (stamps[-1] - stamps[k]) / (len(stamps) - 1 - k) if len(stamps) - 1 > k else float("nan")
    return {"wall": wall, "images": len(stamps), "steady": steady}


def _per_task(ex, n: int, chunk: int | None = None) -> float:
    """Median wall seconds per empty task over 3 rounds of ``n`` through ``ex.map``."""
    times = []
    for _ in range(3):
        t = time.perf_counter()
        for _ in ex.map(_Empty(), range(n), chunk=chunk):
            pass
        times.append((time.perf_counter() - t) / n)
    return statistics.median(times)


def _write_cost(size: int, folder: Path) -> float:
    """Median seconds of one ``BTF.write`` of a size² RGB half image (what the client does per image)."""
    from mitsuba_btf.io.btf import BTF
    rng = np.random.default_rng(0)
    shutil.rmtree(folder / "w.btf", ignore_errors=True)
    b = BTF.create(folder / "w.btf", np.zeros((9, 4)), (size, size, 3), {})
    img = rng.random((size, size, 3), dtype=np.float32)
    times = []
    for i in range(9):
        t = time.perf_counter()
        b.write(i, img)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _speedup(args, samples: Path, work: Path) -> None:
    """Part 1: the grid by this process, the local pool, and 1 and 2 Dask workers."""
    from distributed import LocalCluster
    runs = {}
    if not args.skip_reference:
        runs["this process (drjit on every core)"] = _job(samples, work / "here.btf", args.size, args.limit,
                                                         args.grid)
        runs["local pool, 2 processes"] = _job(samples, work / "pool.btf", args.size, args.limit, args.grid,
                                               workers=2)
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None) as c:
            runs[f"Dask LocalCluster, {n} worker(s)"] = _job(samples, work / f"dask{n}.btf", args.size,
                                                             args.limit, args.grid, scheduler=c.scheduler_address)
    images = {v["images"] for v in runs.values()}
    print(f"\n1. synthesis, grid {args.grid}, {args.size}x{args.size}, images per run {sorted(images)}"
          + (" (limited)" if args.limit else ""))
    for name, r in runs.items():
        print(f"   {name:40s} {r['wall']:8.1f} s  {r['wall'] / r['images'] * 1000:7.1f} ms/image overall, "
              f"{r['steady'] * 1000:7.1f} ms between images in steady state")
    d1, d2 = runs["Dask LocalCluster, 1 worker(s)"], runs["Dask LocalCluster, 2 worker(s)"]
    print(f"   speed-up 1 -> 2 Dask workers: {d1['wall'] / d2['wall']:.2f}x wall (target >= 1.8x), "
          f"{d1['steady'] / d2['steady']:.2f}x steady state")
    same = {p.name: {q.name: q.read_bytes() for q in (p / "images").glob("*.exr")}
            for p in (work / "dask1.btf", work / "dask2.btf", *(() if args.skip_reference else
                                                                (work / "here.btf", work / "pool.btf")))}
    ref = same["dask1.btf"]
    print("   images bit-identical across runs: " + ", ".join(f"{k} {v == ref}" for k, v in same.items()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64, help="BTF side in pixels (default 64)")
    ap.add_argument("--grid", default="5x12", help="NTxNP per hemisphere (default 5x12: 3600 settings)")
    ap.add_argument("--limit", type=int, default=None, help="synthesize only this many settings per run")
    ap.add_argument("--scale-sizes", type=lambda v: [int(x) for x in v.split(",")], default=[128, 256],
                    help="two sides the per-image time is measured at for the projection (default 128,256)")
    ap.add_argument("--scale-limit", type=int, default=60, help="settings per scaling run (default 60)")
    ap.add_argument("--skip-reference", action="store_true", help="no in-process and local-pool runs")
    ap.add_argument("--no-speedup", action="store_true", help="skip part 1 (the 3600-setting runs)")
    ap.add_argument("--keep", help="work in this folder and keep it (default: a temporary one)")
    args = ap.parse_args(argv)

    from distributed import LocalCluster
    import mitsuba_btf
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.execution import MAX_AUTO_CHUNK, Executor
    from mitsuba_btf.render.capture import capture

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_distributed."))
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(f"variant {mitsuba_btf.info()['variant']}, {mitsuba_btf.execution.default_workers()} cores")
        samples = work / "samples"
        if not (samples / "samples.json").is_file():
            capture("pebbles", samples, curet_conditions(), size=args.size, seed=0, spp=8, progress=False,
                    workers=2)
        if not args.no_speedup:
            _speedup(args, samples, work)

        print("\n2. overhead per task (2000 empty tasks, wall time / task, median of 3 rounds)")
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
            with Executor(scheduler=c.scheduler_address) as ex:
                list(ex.map(_Empty(), range(20)))  # worker start-up is not per task
                o_one = _per_task(ex, 2000, chunk=1)
                o_dask = _per_task(ex, 2000)
        with Executor(workers=2) as ex:
            o_pool = _per_task(ex, 2000)
        print(f"   Dask, 2 workers, one setting per cluster task: {o_one * 1e3:.2f} ms/task; with the default "
              f"chunks (up to {MAX_AUTO_CHUNK} settings): {o_dask * 1e3:.2f} ms/task")
        print(f"   local pool, 2 processes: {o_pool * 1e3:.3f} ms/task")

        print("\n3. client cost per image (BTF.write, half RGB, median of 9)")
        w512 = _write_cost(512, work)
        print(f"   512x512: {w512 * 1e3:.1f} ms")

        # Per-image compute time at 512², scaled from two measured sizes (the same first settings,
        # one worker, steady state): t = a * pixels^b.
        per = {}
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as c:
            for side in args.scale_sizes:
                src = work / f"samples{side}"
                if not (src / "samples.json").is_file():
                    capture("pebbles", src, curet_conditions(), size=side, seed=0, spp=8, progress=False, workers=2)
                per[side] = _job(src, work / f"scale{side}.btf", side, args.scale_limit, args.grid,
                                 scheduler=c.scheduler_address)["steady"]
        (s0, t0), (s1, t1) = sorted(per.items())
        b = float(np.log(t1 / t0) / np.log((s1 / s0) ** 2))
        t512 = t1 * ((512 / s1) ** 2) ** max(b, 1.0)
        n_ubo = 151 * 151
        print(f"\n4. projection: UBO2014-sized grid, {n_ubo} settings at 512x512")
        print(f"   measured per image (1 worker, 1 thread, steady state, first {args.scale_limit} settings): "
              f"{s0}^2 {t0 * 1e3:.0f} ms, {s1}^2 {t1 * 1e3:.0f} ms -> pixels^{b:.2f} "
              f"-> 512^2 {t512:.2f} s (exponent taken as max({b:.2f}, 1))")
        serial = o_dask + w512 + 512 * 512 * 3 * 4 / 1e9  # scheduler + write + 1 GB/s transfer of a float image
        for w in (8, 32, 128):
            compute = n_ubo * t512 / w
            client = n_ubo * serial
            total = max(compute, client)
            print(f"   {w:4d} workers: {total / 3600:7.2f} h  (compute {compute / 3600:.2f} h, client-serial "
                  f"{client / 3600:.2f} h: {'compute' if compute >= client else 'client'}-bound)")
        print("   assumptions: workers as fast as this machine's cores, one thread each; per-image time scaled "
              "from the larger measured size by the pixel exponent measured between the two (at least 1: the "
              "fixed per-image costs of small sizes do not shrink the large ones); the caller's writes, "
              "the scheduler's per-task cost and a 1 GB/s transfer of each float32 image are serial; no "
              "stragglers or failures; the samples and geometry travel once per worker (not counted).")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
