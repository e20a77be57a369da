#!/usr/bin/env python
"""Speed of BTF synthesis and the Fig. 5 / Fig. 8 figures at full size.

1. Per image: block copy + hole filling of one 256² image from one reference
   with its template given (the paper's 5 s on a Pentium III), median wall
   and CPU time over ``--settings`` (≥ 50) settings of the 5×12×5×12 grid;
   reported beside it, per image: the reference warp + index build and the
   template rendering.  Target: ≤ 0.1 s.  Beside it, the templates' noise
   against 256 spp and their time, at the default sampling and at others.
2. Profile: where one image's time goes with ``--refs`` references (``run``'s
   default 3): templates, reference warp + k-d trees, block copy, blend, the rest.
3. Grid: ``synthesize_btf`` (templates included, one reference) on a random
   sample of ``--grid-sample`` settings of the 3600-setting grid with
   ``--workers`` processes; the steady rate between the first and the last
   image plus the measured start-up extrapolates the full grid.  ``--full``
   runs all 3600 instead, ``--refs`` references an image.  Target: ≤ 4 min with 2 workers.
4. Figures: Fig. 5 (stages of one block copy) and Fig. 8 (one view under 12
   lights) written to ``--out``.

The machine is shared: the load average is printed with the figures, and
CPU times (``time.process_time``) are given beside wall times.

Usage::

    .venv/bin/python scripts/bench_btf.py [--out bench_btf_out] [--size 256] [--settings 50]
        [--grid-sample 60] [--workers 2] [--full] [--material pebbles] [--refs 3]
        [--only image,profile,grid,figures] [--json docs/data/bench_btf.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import mitsuba_btf  # noqa: F401  (selects the variant)
from mitsuba_btf.directions import curet_conditions, regular_grid
from mitsuba_btf.io.samples import load_sample_set
from mitsuba_btf.render.capture import capture, load_truth
from mitsuba_btf.synthesis import synthesize_btf
from mitsuba_btf.synthesis.blockcopy import ReferenceIndex, block_copy
from mitsuba_btf.report.plates import lights_plate, stages_figure
from mitsuba_btf.synthesis.config import SynthesisConfig
from mitsuba_btf.synthesis.synthesizer import Synthesizer
from mitsuba_btf.synthesis.reference import warp_reference

SEED = 2001
#: The full 5×12×5×12 grid at 256² on 2 workers, minutes.
TARGET_MIN = 4


def load() -> str:
    return "load average %.1f %.1f %.1f on %d CPUs" % (*os.getloadavg(), os.cpu_count() or 0)


def per_image(samples, truth, settings, out: Path) -> dict:
    cfg = SynthesisConfig(samples=str(samples.root), height=truth["height"], albedo=None, settings=settings,
                          periodic=True, refs=1, calibration=0.0)
    syn = Synthesizer(cfg, samples)
    syn.template(0)  # compile the kernel outside the timings
    t_tpl, t_ref, t_bc, c_bc = [], [], [], []
    for i in range(len(settings)):
        t = time.perf_counter()
        tpl = syn.template(i)
        t_tpl.append(time.perf_counter() - t)
        ch = syn.choices(i)[0]
        t = time.perf_counter()
        w = warp_reference(samples.image(ch.index), samples.settings[ch.index], settings[i], ch, periodic=True)
        ri = ReferenceIndex(w.image, w.valid, cfg.block, periodic=True)
        t_ref.append(time.perf_counter() - t)
        rng = np.random.default_rng([SEED, i])
        t, c = time.perf_counter(), time.process_time()
        res = block_copy(tpl, ri, cfg.block, rng, trace=i == 0)
        t_bc.append(time.perf_counter() - t)
        c_bc.append(time.process_time() - c)
        if i == 0:
            stages_figure(tpl, w.image, res, out / "fig5_stages.png")
    med = statistics.median
    r = {"block_copy_wall": med(t_bc), "block_copy_cpu": med(c_bc), "reference_prep_wall": med(t_ref),
         "template_wall": med(t_tpl), "n": len(settings)}
    print(f"  block copy + hole fill, one 256² image, 1 reference, template given: median {r['block_copy_wall']:.3f} s "
          f"wall, {r['block_copy_cpu']:.3f} s CPU over {r['n']} settings "
          f"(target <= 0.1 s: {'PASS' if r['block_copy_wall'] <= 0.1 else 'FAIL'} wall, "
          f"{'PASS' if r['block_copy_cpu'] <= 0.1 else 'FAIL'} CPU)")
    print(f"    min {min(t_bc):.3f} s, max {max(t_bc):.3f} s; per image also: reference warp + index "
          f"{r['reference_prep_wall']:.3f} s, template ({cfg.template_spp} spp) {r['template_wall']:.3f} s  [{load()}]")
    return r


def grid_run(samples, truth, out: Path, n: int, workers: int, full: bool, refs: int = 3) -> dict:
    grid = regular_grid(5, 12)
    rng = np.random.default_rng(SEED)
    sets = grid if full else grid[np.sort(rng.choice(len(grid), n, replace=False))]
    path = out / "work" / ("grid_full.btf" if full else f"grid_sample_{n}.btf")
    if path.exists():
        import shutil
        shutil.rmtree(path)
    stamps = []
    cpu0 = _cpu()
    t0 = time.perf_counter()
    synthesize_btf(samples, truth["height"], path, settings=sets, refs=refs, workers=workers, progress=full,
                   periodic=True, callback=lambda i: stamps.append(time.perf_counter()))
    total = time.perf_counter() - t0
    cpu = _cpu() - cpu0  # parent + reaped workers, start-up (imports, kernel compile) included
    startup = stamps[0] - t0
    rate = (len(stamps) - 1) / max(stamps[-1] - stamps[0], 1e-9)
    est = startup + len(grid) / rate
    cores = os.cpu_count() or 1
    est_cpu = startup + len(grid) * cpu / len(sets) / min(workers, cores)
    print(f"  grid: {len(sets)} settings with --workers {workers} in {total:.1f} s (first image after {startup:.1f} s, "
          f"then {rate:.2f} images/s); {cpu / len(sets):.3f} CPU-s per image (start-up included)  [{load()}]")
    if full:
        print(f"  full 3600-setting grid measured: {total / 60:.1f} min (target <= {TARGET_MIN} min: "
              f"{'PASS' if total <= 60 * TARGET_MIN else 'FAIL'})")
    else:
        print(f"  3600-setting grid extrapolated from the measured rate: {startup:.0f} s + 3600 / {rate:.2f} = "
              f"{est / 60:.1f} min (target <= {TARGET_MIN} min: {'PASS' if est <= 60 * TARGET_MIN else 'FAIL'}; a sample of {len(sets)}, "
              f"not the full run, on the shared machine)")
        print(f"  ... from the CPU time, with {min(workers, cores)} otherwise idle cores: {est_cpu / 60:.1f} min "
              f"(target <= {TARGET_MIN} min: {'PASS' if est_cpu <= 60 * TARGET_MIN else 'FAIL'})")
    return {"settings": len(sets), "total_s": total, "startup_s": startup, "rate": rate, "estimate_s": est,
            "cpu_per_image": cpu / len(sets), "estimate_idle_s": est_cpu}


#: Template sampling compared by :func:`template_noise`: (spp, every n-th sample carries the interreflection).
TEMPLATE_SAMPLING = ((4, 2), (8, 4), (16, 4))


def template_noise(truth, settings) -> dict:
    """Relative RMS noise and render time of templates at each :data:`TEMPLATE_SAMPLING`.

    The reference is the same template at 256 spp, every sample carrying the
    interreflection, with its own seed.  The first row is the synthesis'
    default (``SynthesisOptions.template_spp`` and ``TemplateRenderer``'s
    ``indirect_every``).
    """
    from mitsuba_btf.synthesis.template import TemplateRenderer
    h, a = truth["height"], truth["albedo"]
    ref = TemplateRenderer(h, a, True, 256, indirect_every=1)
    want = [ref.render(s, seed=SEED) for s in settings]
    rows = {}
    for spp, every in TEMPLATE_SAMPLING:
        r = TemplateRenderer(h, a, True, spp, indirect_every=every)
        r.render(settings[0], seed=1)  # compile outside the timing
        t = time.perf_counter()
        got = [r.render(s, seed=SEED + 1 + i) for i, s in enumerate(settings)]
        dt = (time.perf_counter() - t) / len(settings)
        err = statistics.median(float(np.sqrt(np.mean((g - w) ** 2)) / np.mean(w)) for g, w in zip(got, want))
        rows[f"{spp}/{every}"] = {"noise": err, "seconds": dt}
    base = rows["8/4"]
    print(f"  templates, median relative RMS noise against 256 spp over {len(settings)} settings  [{load()}]")
    for k, v in rows.items():
        print(f"    {k:>5s} spp/indirect every: noise {v['noise']:.3f} ({v['noise'] / base['noise']:.2f}× 8/4), "
              f"{1e3 * v['seconds']:.0f} ms ({v['seconds'] / base['seconds']:.2f}× 8/4)")
    return rows


#: The stages of one image in :func:`profile_split`: a function of the synthesis, and its label.
STAGES = (("template.py", "render", "templates (target and relighting)"),
          ("driver.py", "reference", "references: warp + k-d trees"),
          ("blockcopy.py", "block_copy", "block copy + hole filling"),
          ("blend.py", "blend", "Eq. 8 blend"))


def profile_split(samples, truth, settings, refs: int) -> dict:
    """Where one image's time goes: ``synthesize_btf``'s own per-image work, profiled in this process.

    The synthesizer is built and its first image made outside the profile (start-up: kernel
    compilation, the relighting templates of the samples it meets first), then ``settings`` are
    synthesized with ``refs`` references each, as ``run`` does.  Returns seconds per image by stage.
    """
    import cProfile
    import pstats
    cfg = SynthesisConfig(samples=str(samples.root), height=truth["height"], albedo=truth["albedo"],
                          settings=settings, periodic=True, refs=refs, template_albedo=True)
    syn = Synthesizer(cfg, samples)
    syn.image(0)
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    for i in range(1, len(settings)):
        syn.image(i)
    prof.disable()
    n = len(settings) - 1
    per = {"total": (time.perf_counter() - t) / n}
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}
    for file, name, label in STAGES:
        per[label] = sum(v[3] for k, v in stats.items() if k[0].endswith(file) and k[2] == name) / n
    per["other"] = per["total"] - sum(per[label] for _, _, label in STAGES)
    print(f"  per image, {refs} references, profiled over {n} settings of the 5×12×5×12 grid: "
          f"{per['total']:.3f} s  [{load()}]")
    for k, v in per.items():
        if k != "total":
            print(f"    {k:38s} {v:.3f} s  {100 * v / per['total']:4.0f} %")
    return per


def _cpu() -> float:
    """CPU seconds of this process and of its reaped children (the pool's workers)."""
    import resource
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def fig8(samples, truth, out: Path) -> None:
    sets = np.array([[45.0, 0.0, 45.0, float(p)] for p in range(0, 360, 30)])
    path = out / "work" / "fig8.btf"
    btf = synthesize_btf(samples, truth["height"], path, albedo=truth["albedo"], settings=sets, refs=1,
                         template_albedo=True, resume=True, progress=False, periodic=True)
    lights_plate([btf.image_at(i) for i in range(len(sets))], sets, out / "fig8_one_view_12_lights.png")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench_btf_out")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--settings", type=int, default=50)
    ap.add_argument("--grid-sample", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--material", default="pebbles")
    ap.add_argument("--refs", type=int, default=3, help="references per image of the profile and the grid (run's default: 3)")
    ap.add_argument("--only", default="image,profile,grid,figures")
    ap.add_argument("--json", type=Path, help="also write the figures here (e.g. docs/data/bench_btf.json)")
    a = ap.parse_args()
    out = Path(a.out)
    (out / "work").mkdir(parents=True, exist_ok=True)
    cap = out / "work" / f"capture_{a.material}_{a.size}"
    if not (cap / "samples.json").is_file():
        t = time.perf_counter()
        capture(a.material, cap, curet_conditions(), size=a.size, seed=1, spp=16, progress=False)
        print(f"  capture of the 205 CUReT conditions at {a.size}²: {time.perf_counter() - t:.0f} s")
    samples = load_sample_set(cap)
    truth = load_truth(cap)
    print(f"== BTF synthesis speed: {a.material}, {a.size}², sample set = 205 CUReT conditions [{load()}] ==")
    only = set(a.only.split(","))
    res = {"material": a.material, "size": a.size, "cpus": os.cpu_count(), "load_average_before": os.getloadavg()[0]}
    if "image" in only:
        grid = regular_grid(5, 12)
        sets = grid[np.random.default_rng(SEED + 1).choice(len(grid), a.settings, replace=False)]
        res["image"] = per_image(samples, truth, sets, out)
        res["templates"] = template_noise(truth, sets[:8])
    if "profile" in only:
        grid = regular_grid(5, 12)
        sets = grid[np.random.default_rng(SEED + 2).choice(len(grid), a.settings + 1, replace=False)]
        res["profile"] = profile_split(samples, truth, sets, a.refs)
    if "grid" in only:
        res["grid"] = {**grid_run(samples, truth, out, a.grid_sample, a.workers, a.full, a.refs),
                       "full": bool(a.full), "workers": a.workers, "refs": a.refs, "target_min": TARGET_MIN}
    if "figures" in only:
        fig8(samples, truth, out)
    res["load_average_after"] = os.getloadavg()[0]
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    print(f"figures in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
