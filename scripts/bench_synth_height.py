#!/usr/bin/env python
"""Benchmark of height-field synthesis (issue 5): quality and speed.

Quality protocol (per material, per trial t):

* exemplar: a 200² crop of a 256² ground-truth instance (seed A_t) — cropped
  so that, like a recovered height field, it does *not* wrap at its borders;
* ours: ``synthesize_height(exemplar, 512, seed=t)``;
* held-out: a fresh 512² instance (seed D_t);
* reference: two more fresh 512² instances (seeds B_t, C_t).

The same crop windows (side = exemplar side, 200 px, at the four corners of
the 512² images) are cut from every image; each statistic's distance is
measured ours-crop vs held-out-crop and B-crop vs C-crop, and the medians over
all crops and trials are compared: ratio = median(ours) / median(reference),
target ≤ 1.5.  The verbatim 7×7-patch fraction is reported for our output
against its exemplar (and, as a floor, a fresh instance against the same
exemplar).

Speed: median of 3 runs of 200² → 512² (same exemplar, different seeds).

Optionally compares with EmbarkStudios' ``texture-synthesis`` CLI (if it is on
PATH or in ~/.cargo/bin) on 8-bit quantized exemplars.

Usage::

    .venv/bin/python scripts/bench_synth_height.py [--trials 3] [--quick]
        [--materials pebbles,plaster] [--opts '{"k": 3}'] [--no-embark]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from mitsuba_btf.heightsynth import synthesize_height
from mitsuba_btf.materials import generate
from mitsuba_btf.metrics import STATISTICS, texture_distances, verbatim_patch_fraction

MATERIALS = ("roughplastic", "plaster", "pebbles", "terrycloth")
EX = 200          # exemplar side
OUT = 512         # output side
CROP = EX         # comparison crop side (= exemplar side)
SRC = 512         # side of the instance the exemplar is cropped from (= OUT: the generators depend on size)
TOL = 1.5


def crops(img: np.ndarray, side: int = CROP) -> list[np.ndarray]:
    """The four corner windows of an image (non-overlapping for 512² and side 200)."""
    H, W = img.shape
    return [img[r:r + side, c:c + side] for r in (0, H - side) for c in (0, W - side)]


def exemplar_of(name: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    m = generate(name, SRC, seed)
    o = (SRC - EX) // 2
    return m.height[o:o + EX, o:o + EX], m.albedo[o:o + EX, o:o + EX]


def seeds(t: int) -> dict:
    return {"A": 1000 + t, "B": 2000 + t, "C": 3000 + t, "D": 4000 + t}


def find_embark() -> str | None:
    exe = shutil.which("texture-synthesis")
    if exe is None:
        cand = os.path.expanduser("~/.cargo/bin/texture-synthesis")
        exe = cand if os.path.exists(cand) else None
    return exe


def run_embark(exe: str, exemplar: np.ndarray, out: int, seed: int) -> tuple[np.ndarray, float, tuple]:
    """Run the Embark CLI on an 8-bit quantization of ``exemplar``; returns heights, seconds, (lo, hi)."""
    import imageio.v3 as iio

    lo, hi = float(exemplar.min()), float(exemplar.max())
    q = np.rint((exemplar - lo) / max(hi - lo, 1e-12) * 255).astype(np.uint8)
    with tempfile.TemporaryDirectory() as d:
        src, dst = os.path.join(d, "ex.png"), os.path.join(d, "out.png")
        iio.imwrite(src, np.repeat(q[..., None], 3, axis=2))
        t0 = time.perf_counter()
        subprocess.run([exe, "--out-size", str(out), "--seed", str(seed), "-o", dst,
                        "generate", src], check=True, capture_output=True)
        el = time.perf_counter() - t0
        o = iio.imread(dst)
    o = o[..., 0] if o.ndim == 3 else o
    return lo + o.astype(np.float32) / 255.0 * (hi - lo), el, (lo, hi)


def evaluate(names, trials: int, opts: dict, embark: str | None):
    rows = {}
    for name in names:
        d_ours, d_ref, d_emb = [], [], []
        verb, verb_floor, verb_emb, times, emb_times = [], [], [], [], []
        for t in range(trials):
            s = seeds(t)
            ex, _ = exemplar_of(name, s["A"])
            res = synthesize_height(ex, OUT, seed=t, **opts)
            times.append(res.info["timings"]["total"])
            held = generate(name, OUT, s["D"]).height
            b, c = generate(name, OUT, s["B"]).height, generate(name, OUT, s["C"]).height
            for oc, hc, bc, cc in zip(crops(res.height), crops(held), crops(b), crops(c)):
                d_ours.append(texture_distances(oc, hc))
                d_ref.append(texture_distances(bc, cc))
            verb.append(verbatim_patch_fraction(res.height, ex, 7))
            verb_floor.append(verbatim_patch_fraction(held, ex, 7))
            if embark is not None:
                eo, el, _ = run_embark(embark, ex, OUT, t)
                emb_times.append(el)
                for oc, hc in zip(crops(eo), crops(held)):
                    d_emb.append(texture_distances(oc, hc))
                # Embark's pixels are 8-bit re-quantized values: compare against
                # the exemplar quantized the same way, else nothing matches.
                lo, hi = float(ex.min()), float(ex.max())
                exq = lo + np.rint((ex - lo) / max(hi - lo, 1e-12) * 255).astype(np.float32) / 255.0 * (hi - lo)
                verb_emb.append(verbatim_patch_fraction(eo, exq.astype(np.float32), 7))
        med = lambda ds, k: float(np.median([d[k] for d in ds]))  # noqa: E731
        rows[name] = {
            "ours": {k: med(d_ours, k) for k in STATISTICS},
            "ref": {k: med(d_ref, k) for k in STATISTICS},
            "embark": {k: med(d_emb, k) for k in STATISTICS} if d_emb else None,
            "verbatim": float(np.median(verb)),
            "verbatim_floor": float(np.median(verb_floor)),
            "verbatim_embark": float(np.median(verb_emb)) if verb_emb else None,
            "time": float(np.median(times)),
            "time_embark": float(np.median(emb_times)) if emb_times else None,
            "n": len(d_ours),
        }
    return rows


def print_table(rows) -> bool:
    ok_all = True
    print(f"\nQuality: median distance to a held-out fresh instance, {CROP}² crops "
          f"(ratio = ours / reference(B vs C); pass if <= {TOL})")
    head = f"{'material':13s} {'statistic':10s} {'ours':>10s} {'ref':>10s} {'ratio':>7s}  ok"
    print(head)
    print("-" * len(head))
    for name, r in rows.items():
        for k in STATISTICS:
            o, f = r["ours"][k], r["ref"][k]
            ratio = o / f if f > 0 else (1.0 if o == 0 else float("inf"))
            ok = ratio <= TOL
            ok_all &= ok
            print(f"{name:13s} {k:10s} {o:10.4g} {f:10.4g} {ratio:7.2f}  {'yes' if ok else 'NO'}")
    print("\nVerbatim 7x7 patches copied from the exemplar (median over trials):")
    for name, r in rows.items():
        print(f"  {name:13s} ours {r['verbatim']:.3f}   (fresh instance vs exemplar: {r['verbatim_floor']:.3f})")
    return ok_all


def speed(opts: dict, name: str = "pebbles", runs: int = 3) -> list[float]:
    ex, _ = exemplar_of(name, 1000)
    synthesize_height(ex, 64, seed=0, **opts)  # warm-up: imports, faiss/BLAS initialization
    out = []
    for r in range(runs):
        t0 = time.perf_counter()
        synthesize_height(ex, OUT, seed=r, **opts)
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--materials", default=",".join(MATERIALS))
    ap.add_argument("--opts", default="{}", help="JSON dict of synthesize_height options")
    ap.add_argument("--quick", action="store_true", help="1 trial, no speed runs, no Embark")
    ap.add_argument("--no-embark", action="store_true")
    args = ap.parse_args(argv)
    opts = json.loads(args.opts)
    names = [n for n in args.materials.split(",") if n]
    trials = 1 if args.quick else args.trials
    embark = None if (args.quick or args.no_embark) else find_embark()
    t_all = time.perf_counter()
    print(f"height synthesis benchmark: exemplar {EX}² (crop of a {SRC}² instance, non-periodic) -> {OUT}², "
          f"{trials} trial(s) x 4 crops per material; options {opts or 'default'}")
    if not args.quick:
        ts = speed(opts)
        med = float(np.median(ts))
        print(f"\nSpeed {EX}² -> {OUT}² (pebbles): runs {', '.join(f'{t:.3f}' for t in ts)} s; "
              f"median {med:.3f} s ({'<=' if med <= 1.5 else '>'} 1.5 s target: {'yes' if med <= 1.5 else 'NO'}); "
              f"cores: {os.cpu_count()}")
    rows = evaluate(names, trials, opts, embark)
    ok = print_table(rows)
    print("\nSynthesis time in the quality runs (median per material): "
          + ", ".join(f"{n} {r['time']:.3f} s" for n, r in rows.items()))
    if embark is None:
        print("\nEmbark texture-synthesis CLI: skipped ("
              + ("--quick/--no-embark" if (args.quick or args.no_embark)
                 else "not installed; `cargo install --locked texture-synthesis-cli` to enable") + ")")
    else:
        print("\nEmbark texture-synthesis CLI (8-bit quantized exemplar), same protocol:")
        print(f"{'material':13s} {'statistic':10s} {'embark':>10s} {'ref':>10s} {'ratio':>7s} {'ours':>10s}")
        for name, r in rows.items():
            for k in STATISTICS:
                e, f = r["embark"][k], r["ref"][k]
                print(f"{name:13s} {k:10s} {e:10.4g} {f:10.4g} {e / f if f > 0 else float('inf'):7.2f} "
                      f"{r['ours'][k]:10.4g}")
            print(f"{name:13s} time embark {r['time_embark']:.3f} s vs ours {r['time']:.3f} s "
                  f"(embark/ours = {r['time_embark'] / r['time']:.1f}x); verbatim 7x7 embark "
                  f"{r['verbatim_embark']:.3f} vs ours {r['verbatim']:.3f}")
    print(f"\nall quality ratios <= {TOL}: {'yes' if ok else 'NO'}; benchmark wall time "
          f"{time.perf_counter() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
