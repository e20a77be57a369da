#!/usr/bin/env python
"""Benchmark of height-field synthesis: quality and speed.

Quality protocol, per material and trial t (3 trials by default):

* exemplar: a 200² crop (centre) of a fresh 512² ground-truth instance
  (seed A_t).  Cropped, so that, like a recovered height field, it does not
  wrap at its borders; taken from a 512² instance because the material
  generators' statistics depend slightly on the generated size, and the
  ground truth below is 512².
* ours: ``synthesize_height(exemplar, 512, seed=t)`` (default options).
* ground truth: three more fresh 512² instances (seeds B_t, C_t, D_t).

Crop statistics (histogram, GLCM, LBP, Gabor) are measured on the four
200² corner windows (side = exemplar side) of every image; distances are
ours-vs-each-GT-instance (same window), the reference is each pair of GT
instances (same window), so both sides see exactly the same ground truth and
crop sizes.  The autocorrelation peak (lags >= 24 px) is measured on the full
512² images with lags up to 200 px, so that an exemplar-period tiling would
show.  Reported: median(ours) / median(reference) per statistic, target
<= 1.5, and the verbatim 7×7-patch fraction against the exemplar.

Speed: median of 3 runs of 200² -> 512² (wall clock, default options).

``--embark`` also runs EmbarkStudios' texture-synthesis CLI (if on PATH or in
~/.cargo/bin) on the same 8-bit quantized exemplars, every trial (it takes
~17-30 s per 512² image here, with the load, so ``--embark`` adds 4-6 min).

Usage::

    .venv/bin/python scripts/bench_synth_height.py [--trials 3] [--materials a,b]
        [--opts '{"k": 3}'] [--embark] [--no-copy-table] [--first-trial 0] [--seams]

``--first-trial N`` runs trials N, N+1, ... instead, whose instances share
no seed with the reported trials 0..2: tune options there, report here.

``--seams`` adds a diagnosis of the LBP(16, 2) statistic on the first trial:
the total-variation distance of the output's code histogram to a GT
instance's, over the pixels grouped by their distance to the nearest seam of
the coordinate map, for the default output, the pure copies, and the
exemplar's own codes read at each pixel's source (what the output would show
if its seams were invisible); beside them, another GT instance over the same
pixels (the sampling noise of a group that size).  The wrap of a tileable
output (``--opts '{"tileable": true}'``) is not counted as a seam.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy import ndimage

from mitsuba_btf.heightsynth import seam_pixels, synthesize_height
from mitsuba_btf.materials import generate
from mitsuba_btf.metrics import (STATISTICS, autocorr_peak, describe, lbp_codes, lbp_histogram, texture_distances,
                                 verbatim_patch_fraction)

MATERIALS = ("roughplastic", "plaster", "pebbles", "terrycloth")
EX = 200          # exemplar side
OUT = 512         # output side
CROP = EX         # comparison crop side (= exemplar side)
SRC = OUT         # side of the instance the exemplar is cropped from (the generators depend on size)
TOL = 1.5
FULL_LAG = EX     # autocorrelation of the full images up to this lag: an exemplar-period tiling shows up


def crops(img: np.ndarray, side: int = CROP) -> list[np.ndarray]:
    """The four corner windows (non-overlapping for 512² and side 200)."""
    H, W = img.shape
    return [img[r:r + side, c:c + side] for r in (0, H - side) for c in (0, W - side)]


@functools.lru_cache(maxsize=64)
def gt_height(name: str, size: int, seed: int) -> np.ndarray:
    """Ground-truth heights (cached: some generators take seconds at 512²)."""
    h = generate(name, size, seed).height
    h.setflags(write=False)
    return h


def seeds(t: int) -> dict:
    return {"A": 1000 + t, "B": 2000 + t, "C": 3000 + t, "D": 4000 + t}


def exemplar_of(name: str, seed: int) -> np.ndarray:
    """The 200² exemplar: centre crop of a fresh instance."""
    o = (SRC - EX) // 2
    return np.array(gt_height(name, SRC, seed)[o:o + EX, o:o + EX])


def describe_image(img: np.ndarray) -> dict:
    return {"crops": [describe(c, autocorr=False) for c in crops(img)],
            "full": {"autocorr_peak": autocorr_peak(img, 24, FULL_LAG)}}


def gt_set(name: str, t: int) -> dict:
    s = seeds(t)
    return {k: describe_image(gt_height(name, OUT, s[k])) for k in ("B", "C", "D")}


def distances(desc: dict, gt: dict) -> tuple[list, list, list, list]:
    """(ours-vs-GT crop distances, GT-vs-GT crop distances, same for the full-image autocorr peak)."""
    keys = sorted(gt)
    pairs = [(a, b) for i, a in enumerate(keys) for b in keys[i + 1:]]
    ours_c = [texture_distances(oc, gc) for k in keys for oc, gc in zip(desc["crops"], gt[k]["crops"])]
    ref_c = [texture_distances(ac, bc) for a, b in pairs for ac, bc in zip(gt[a]["crops"], gt[b]["crops"])]
    ours_f = [abs(desc["full"]["autocorr_peak"] - gt[k]["full"]["autocorr_peak"]) for k in keys]
    ref_f = [abs(gt[a]["full"]["autocorr_peak"] - gt[b]["full"]["autocorr_peak"]) for a, b in pairs]
    return ours_c, ref_c, ours_f, ref_f


def summarize(ours_c, ref_c, ours_f, ref_f) -> tuple[dict, dict]:
    """Medians per statistic; ``autocorr`` from the full images."""
    o = {k: float(np.median([d[k] for d in ours_c])) for k in STATISTICS if k != "autocorr"}
    r = {k: float(np.median([d[k] for d in ref_c])) for k in STATISTICS if k != "autocorr"}
    o["autocorr"], r["autocorr"] = float(np.median(ours_f)), float(np.median(ref_f))
    return o, r


# ---------------------------------------------------------------------- Embark CLI
def find_embark() -> str | None:
    exe = shutil.which("texture-synthesis")
    cand = os.path.expanduser("~/.cargo/bin/texture-synthesis")
    return exe or (cand if os.path.exists(cand) else None)


def _dequant(q: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """8-bit codes back to height units (one formula for exemplar and output, so copies match)."""
    return (np.float32(lo) + q.astype(np.float32) * np.float32((hi - lo) / 255.0)).astype(np.float32)


def run_embark(exe: str, exemplar: np.ndarray, out: int, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Embark CLI on the 8-bit quantized exemplar; returns (output, quantized exemplar) in height units, seconds."""
    import imageio.v3 as iio

    lo, hi = float(exemplar.min()), float(exemplar.max())
    q = np.rint((exemplar - lo) / max(hi - lo, 1e-12) * 255).astype(np.uint8)
    with tempfile.TemporaryDirectory() as d:
        src, dst = os.path.join(d, "ex.png"), os.path.join(d, "out.png")
        iio.imwrite(src, q)
        t0 = time.perf_counter()
        subprocess.run([exe, "--out-size", str(out), "--seed", str(seed), "--no-progress", "-o", dst,
                        "generate", src], check=True, capture_output=True)
        el = time.perf_counter() - t0
        o = iio.imread(dst)
    o = o[..., 0] if o.ndim == 3 else o
    return _dequant(o, lo, hi), _dequant(q, lo, hi), el


# ---------------------------------------------------------------------- runs
def _crop_medians(ds: list) -> dict:
    """Median per statistic of crop distances (``nan`` for autocorr, which needs full images)."""
    return {k: float(np.median([d[k] for d in ds])) if ds and k != "autocorr" else float("nan")
            for k in STATISTICS}


def evaluate(names, trials: int, opts: dict, embark: str | None, copy_table: bool, first: int = 0):
    rows = {}
    for name in names:
        acc, acc_copy, acc_e = ([], [], [], []), ([], [], [], []), ([], [], [], [])
        verb, verb_copy, verb_floor, verb_emb, times, emb_times = [], [], [], [], [], []
        ex_d, exq_d = [], []
        for t in range(first, first + trials):
            s = seeds(t)
            ex = exemplar_of(name, s["A"])
            res = synthesize_height(ex, OUT, seed=t, **opts)
            times.append(res.info["timings"]["total"])
            copies = ex[res.coords[..., 0], res.coords[..., 1]]
            gt = gt_set(name, t)
            # Floor of the protocol: the exemplar itself (a real 200² sample) vs the GT crops.
            exd = describe(ex, autocorr=False)
            ex_d.extend(texture_distances(exd, gc) for k in sorted(gt) for gc in gt[k]["crops"])
            for a, b in zip(acc, distances(describe_image(res.height), gt)):
                a.extend(b)
            if copy_table:
                for a, b in zip(acc_copy, distances(describe_image(copies), gt)):
                    a.extend(b)
            verb.append(verbatim_patch_fraction(res.height, ex, 7))
            verb_copy.append(verbatim_patch_fraction(copies, ex, 7))
            verb_floor.append(verbatim_patch_fraction(gt_height(name, OUT, s["D"]), ex, 7))
            if embark is not None:
                eo, exq, el = run_embark(embark, ex, OUT, t)
                emb_times.append(el)
                for a, b in zip(acc_e, distances(describe_image(eo), gt)):
                    a.extend(b)
                verb_emb.append(verbatim_patch_fraction(eo, exq, 7))
                exqd = describe(exq, autocorr=False)
                exq_d.extend(texture_distances(exqd, gc) for k in sorted(gt) for gc in gt[k]["crops"])
        ours, ref = summarize(*acc)
        rows[name] = {
            "ours": ours, "ref": ref, "exemplar": _crop_medians(ex_d), "exemplar8": _crop_medians(exq_d),
            "copy": summarize(*acc_copy)[0] if acc_copy[0] else None,
            "embark": summarize(*acc_e)[0] if acc_e[0] else None,
            "verbatim": float(np.median(verb)), "verbatim_copy": float(np.median(verb_copy)),
            "verbatim_floor": float(np.median(verb_floor)),
            "verbatim_embark": float(np.median(verb_emb)) if verb_emb else None,
            "time": float(np.median(times)),
            "time_embark": float(np.median(emb_times)) if emb_times else None,
        }
    return rows


def _ratio(o: float, f: float) -> float:
    return o / f if f > 0 else (1.0 if o == 0 else float("inf"))


def print_table(rows, key: str, title: str) -> tuple[int, int]:
    print(f"\n{title}")
    head = (f"{'material':13s} {'statistic':10s} {'ours':>10s} {'reference':>10s} {'ratio':>7s}  <= {TOL}"
            f"   {'exemplar/ref':>12s}")
    print(head)
    print("-" * len(head))
    n_ok = n = 0
    for name, r in rows.items():
        for k in STATISTICS:
            o, f = r[key][k], r["ref"][k]
            ratio = _ratio(o, f)
            ok = ratio <= TOL
            n_ok += ok
            n += 1
            e = r["exemplar"][k]
            es = f"{_ratio(e, f):12.2f}" if np.isfinite(e) else f"{'-':>12s}"
            print(f"{name:13s} {k:10s} {o:10.4g} {f:10.4g} {ratio:7.2f}  {'yes' if ok else 'NO ':4s} {es}")
    print(f"{n_ok}/{n} ratios <= {TOL}")
    return n_ok, n


#: Pixel groups of the seam diagnosis, by Euclidean distance (px) to the nearest seam pixel.
SEAM_BANDS = ((0.0, 0.5, "on a seam"), (0.5, 1.5, "1 px away"), (1.5, 3.5, "2-3 px"), (3.5, np.inf, ">= 4 px"))


def _tv(a: np.ndarray, b: np.ndarray) -> float:
    return float(0.5 * np.abs(a - b).sum())


def seam_diagnosis(names, t: int, opts: dict) -> None:
    """Print where the LBP(16, 2) distance of the output comes from (see the module docstring)."""
    print(f"\nLBP(16, 2) by distance to the nearest seam (trial {t}, full {OUT}² images): total variation "
          "to GT instance B over the group's pixels")
    print(f"{'material':13s} {'pixels':10s} {'share':>6s} {'default':>8s} {'copies':>8s} {'sources':>8s} "
          f"{'GT C':>8s}")
    for name in names:
        s = seeds(t)
        ex = exemplar_of(name, s["A"])
        res = synthesize_height(ex, OUT, seed=t, **opts)
        r, c = res.coords[..., 0], res.coords[..., 1]
        gt_b = lbp_histogram(lbp_codes(gt_height(name, OUT, s["B"]), 16, 2), 16)
        # Exemplar codes at every source; the 2-px exemplar border repeats its neighbour's code.
        ex_codes = np.pad(lbp_codes(ex, 16, 2), 2, mode="edge")
        codes = {"default": lbp_codes(res.height, 16, 2), "copies": lbp_codes(ex[r, c], 16, 2),
                 "sources": ex_codes[r, c][2:-2, 2:-2], "GT C": lbp_codes(gt_height(name, OUT, s["C"]), 16, 2)}
        dist = ndimage.distance_transform_edt(~seam_pixels(res.coords))[2:-2, 2:-2]
        groups = [("all", np.ones(dist.shape, dtype=bool))] + [(lbl, (dist >= lo) & (dist < hi))
                                                               for lo, hi, lbl in SEAM_BANDS]
        for lbl, m in groups:
            tvs = " ".join(f"{_tv(lbp_histogram(v[m], 16), gt_b):8.4f}" for v in codes.values())
            print(f"{name:13s} {lbl:10s} {m.mean():6.3f} {tvs}")


def speed(opts: dict, name: str = "pebbles", runs: int = 3) -> list[float]:
    ex = exemplar_of(name, 1000)
    synthesize_height(ex, 64, seed=0, **opts)  # warm-up: imports, faiss/BLAS initialization
    out = []
    for r in range(runs):
        t0 = time.perf_counter()
        synthesize_height(ex, OUT, seed=r, **opts)
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Height-field synthesis benchmark (quality and speed).")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--first-trial", type=int, default=0,
                    help="first trial index (its instance seeds); tune on trials other than the reported 0..2")
    ap.add_argument("--materials", default=",".join(MATERIALS))
    ap.add_argument("--opts", default="{}", help="JSON dict of synthesize_height options")
    ap.add_argument("--embark", action="store_true", help="also run the Embark texture-synthesis CLI")
    ap.add_argument("--no-copy-table", action="store_true", help="skip the seam_blend=0 (pure copies) table")
    ap.add_argument("--seams", action="store_true", help="diagnose the LBP(16, 2) distance by distance to seams")
    args = ap.parse_args(argv)
    opts = json.loads(args.opts)
    names = [n for n in args.materials.split(",") if n]
    embark = find_embark() if args.embark else None
    t_all = time.perf_counter()
    print(f"height synthesis benchmark: exemplar {EX}² (centre crop of a {SRC}² instance, not periodic) "
          f"-> {OUT}²; {args.trials} trial(s) per material; options {opts or 'default'}")
    ts = speed(opts)
    med = float(np.median(ts))
    print(f"\nSpeed {EX}² -> {OUT}² (pebbles exemplar), wall clock: runs {', '.join(f'{t:.3f}' for t in ts)} s; "
          f"median {med:.3f} s; target <= 1.5 s: {'yes' if med <= 1.5 else 'NO'}  "
          f"({os.cpu_count()} cores, machine shared: see load) load avg {os.getloadavg()[0]:.1f}")
    rows = evaluate(names, args.trials, opts, embark, not args.no_copy_table, args.first_trial)
    n_ok, n = print_table(rows, "ours", f"Quality (default output): median distance to fresh GT instances, "
                                        f"{CROP}² crops (autocorr: full {OUT}² images), ratio = ours / GT-vs-GT")
    if not args.no_copy_table:
        print_table(rows, "copy", "Same coordinate maps, heights as pure copies (seam_blend=0):")
    print("\nVerbatim 7x7 patches of the exemplar in the output (median over trials):")
    for name, r in rows.items():
        print(f"  {name:13s} output {r['verbatim']:.3f}   pure copies {r['verbatim_copy']:.3f}   "
              f"(a fresh GT instance: {r['verbatim_floor']:.3f})")
    if args.seams:
        seam_diagnosis(names, args.first_trial, opts)
    print("\nSynthesis time in the quality runs (median per material): "
          + ", ".join(f"{n_} {r['time']:.3f} s" for n_, r in rows.items()))
    if embark is None:
        why = ("not requested (--embark)" if not args.embark else
               "texture-synthesis not found; `cargo install --locked texture-synthesis-cli`")
        print(f"\nEmbark texture-synthesis CLI: skipped ({why})")
    else:
        print("\nEmbark texture-synthesis CLI on the 8-bit quantized exemplar (the same exemplars and "
              "trials), same protocol.  'ex8/ref': the 8-bit exemplar itself vs GT, i.e. what the quantization "
              "alone costs:")
        print(f"{'material':13s} {'statistic':10s} {'embark':>10s} {'reference':>10s} {'ratio':>7s} "
              f"{'ours':>10s} {'ratio':>7s} {'ex8/ref':>8s}")
        n_e_ok = 0
        for name, r in rows.items():
            for k in STATISTICS:
                e, f, o, q = r["embark"][k], r["ref"][k], r["ours"][k], r["exemplar8"][k]
                n_e_ok += _ratio(e, f) <= TOL
                qs = f"{_ratio(q, f):8.2f}" if np.isfinite(q) else f"{'-':>8s}"
                print(f"{name:13s} {k:10s} {e:10.4g} {f:10.4g} {_ratio(e, f):7.2f} {o:10.4g} {_ratio(o, f):7.2f} {qs}")
            print(f"{name:13s} time: embark {r['time_embark']:.2f} s, ours {r['time']:.3f} s "
                  f"(embark / ours = {r['time_embark'] / r['time']:.0f}x); verbatim 7x7: embark "
                  f"{r['verbatim_embark']:.3f}, ours {r['verbatim']:.3f}")
    emb = "" if embark is None else (f"; Embark {n_e_ok}/{n}, median time "
                                     f"{np.median([r['time_embark'] for r in rows.values()]):.1f} s")
    print(f"\nsummary: speed median {med:.3f} s (target 1.5 s); {n_ok}/{n} quality ratios <= {TOL}{emb}; "
          f"benchmark wall time {time.perf_counter() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
