#!/usr/bin/env python
"""Real photographs: how well a BTF predicts the photos it was not given.

Protocol
--------
A photo set taken by a fixed frontal camera under known lights (the
``lights`` layout of ``mitsuba-btf import``: ``NAME.NN.png``, a light list,
a mask).  For each split, 4 of the lights are held out; the other photos are
the sample set:

1. ``import_light_list`` of the kept photos (the light list names the
   lights the photos present use);
2. ``recover_to_folder`` with the defaults of ``run`` (``images="auto"``);
3. ``synthesize_btf`` with its defaults on the recovered height and albedo
   (``recovered=`` the recovery folder): a BTF at the photos' own layout,
   whose images line up pixel for pixel with the held-out photos, at the
   held-out photos' settings.

Every prediction is scored against its held-out photo over the mask, on the
import's (linear) scale, after one least-squares gain per method and photo
(an unknown light intensity): PSNR (peak 1), SSIM (the mean of skimage's
SSIM map over the mask, data range 1) and the fine-detail correlation (the
Pearson correlation, over the mask, of image minus its 3 px Gaussian blur).
No held-out photo enters any method's inputs.

Baselines in the same run, fitted to the same kept photos
(:mod:`mitsuba_btf.relighting`): photometric stereo (Woodham), photometric
stereo with an ambient term, a polynomial texture map, the nearest photo
times the cosine ratio of the new light over its own (photometric stereo's
normals), and Lambertian relighting of the recovered normals and albedo.

Splits: the lights are dealt into disjoint sets of 4 spread over the set
(the first, lights 1/5/6/9, then 0/4/7/10 and 2/3/8/11 for a 12-light set);
the table gives each photo and the mean over all held-out photos, and the
spread (standard deviation) of the split means.

Writes ``OUT/results.json`` (keyed on the package's code version: a rerun
of other code never reuses it), ``OUT/OBJECT_sheet.png`` (per held-out photo
of the first split: photo | ours | the best baseline, sRGB) and prints the
tables.

Usage::

    .venv/bin/python scripts/eval_photos.py --out eval_photos_out --json docs/data/photos.json   # rock, gray, cat
    .venv/bin/python scripts/eval_photos.py --objects rock --splits 1 --out OUT   # one object, one split
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "psm"
#: Held-out lights of a 12-light set: disjoint, each spread over the set.
SPLITS_12 = ((1, 5, 6, 9), (0, 4, 7, 10), (2, 3, 8, 11))
BASELINES = ("woodham", "ambient", "ptm", "nearest_cosine", "recovered_lambertian")


def code_version() -> str:
    """The package's code version with this script's source: what the results are keyed on."""
    from mitsuba_btf.runtime import code_version as package_version
    return package_version(extra=[__file__])


def splits_for(n: int, k: int = 4) -> list[tuple[int, ...]]:
    """Disjoint held-out sets of ``k`` lights spread over ``n``: the fixed ones for 12, else strided."""
    if n == 12 and k == 4:
        return [tuple(s) for s in SPLITS_12]
    step = max(1, n // k)
    return [tuple(sorted({(o + j * step) % n for j in range(k)})) for o in range(step)]


def read_set(folder: Path):
    """The photos ``(K, H, W, 3)`` (linear values as imported), the lights ``(K, 3)``, the mask and the name."""
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.io.samples import LIGHT_LIST_MASK, LIGHT_LIST_NAME, read_light_list
    lights = folder / "lights.txt" if (folder / "lights.txt").is_file() else folder.parent / "lights.txt"
    L = read_light_list(lights)
    files = {}
    mask = None
    for f in sorted(folder.iterdir()):
        if LIGHT_LIST_MASK.match(f.name):
            mask = f
        elif (m := LIGHT_LIST_NAME.match(f.name)):
            files[int(m.group(2))] = f
    idx = sorted(files)
    P = np.stack([read_image(files[i]) for i in idx]).astype(np.float32)
    if P.ndim == 3:
        P = np.repeat(P[..., None], 3, axis=-1)
    mk = read_image(mask) if mask else np.ones(P.shape[1:3], np.float32)
    mk = (mk if mk.ndim == 2 else mk.max(axis=2)) > 0.5
    return P, L[idx], mk, files, lights


def detail(img: np.ndarray) -> np.ndarray:
    from scipy.ndimage import gaussian_filter
    g = np.asarray(img, np.float64).mean(axis=-1)
    return g - gaussian_filter(g, 3.0)


def score(pred: np.ndarray, photo: np.ndarray, mask: np.ndarray) -> dict:
    """PSNR (dB, peak 1), masked SSIM and fine-detail correlation of ``pred`` after its least-squares gain."""
    from skimage.metrics import structural_similarity

    from mitsuba_btf.metrics import psnr
    from mitsuba_btf.relighting import least_squares_gain
    p = np.asarray(pred, np.float64)
    t = np.asarray(photo, np.float64)
    p = p * least_squares_gain(p, t, mask)
    _, smap = structural_similarity(t, np.clip(p, 0, None), data_range=1.0, channel_axis=-1, full=True)
    a, b = detail(p)[mask], detail(t)[mask]
    corr = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else 0.0
    return {"psnr": min(psnr(t, p, 1.0, mask), 200.0), "ssim": float(smap.mean(axis=-1)[mask].mean()),
            "detail": corr, "_image": p}


def baselines(P, L, keep, light, rec: Path) -> dict:
    """Every baseline's prediction under ``light`` from the kept photos (and the recovery's maps)."""
    from mitsuba_btf import relighting as R
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.recovery.photometric_stereo import woodham
    Pk, Lk = P[keep], L[keep]
    out = {b: R.predict_light_model(R.fit_light_model(Pk, Lk, b), light, b) for b in ("woodham", "ambient", "ptm")}
    n_ps, _ = woodham(Pk.mean(axis=-1), Lk)
    out["nearest_cosine"] = R.nearest_cosine(Pk, Lk, light, n_ps)
    out["recovered_lambertian"] = R.lambertian(read_image(rec / "albedo.exr"), read_image(rec / "normals.exr"), light)
    return out


def run_split(obj: str, folder: Path, held: tuple, work: Path, workers: int) -> dict:
    """One split of one object: every method's scores per held-out photo, and their images."""
    from mitsuba_btf.directions import vector_to_angles
    from mitsuba_btf.io.samples import import_light_list
    from mitsuba_btf.recovery import recover_to_folder
    from mitsuba_btf.synthesis import synthesize_btf
    P, L, mask, files, lights = read_set(folder)
    ids = sorted(files)
    keep = [k for k, i in enumerate(ids) if i not in held]
    hk = [k for k, i in enumerate(ids) if i in held]
    photos = work / "photos"
    photos.mkdir(parents=True, exist_ok=True)
    for k in keep:
        dst = photos / files[ids[k]].name
        if not dst.exists():
            os.symlink(files[ids[k]].resolve(), dst)
    for f in folder.iterdir():
        if f.name.endswith((".mask.png", ".mask.tga", ".mask.tif")) and not (photos / f.name).exists():
            os.symlink(f.resolve(), photos / f.name)
    t0 = time.perf_counter()
    samples = import_light_list(photos, lights, work / "samples")
    rec = work / "recovered"
    recover_to_folder(samples, rec, images="auto")
    t1 = time.perf_counter()
    th, ph = vector_to_angles(L[hk])
    settings = np.stack([np.zeros(len(hk)), np.zeros(len(hk)), th, ph], axis=1)
    btf = synthesize_btf(samples, rec / "height.exr", work / "btf", albedo=rec / "albedo.exr", recovered=rec,
                         settings=settings, workers=workers, progress=False)
    t2 = time.perf_counter()
    rows = []
    for n, k in enumerate(hk):
        preds = {"ours": btf.image_at(n), **baselines(P, L, keep, L[k], rec)}
        rows.append({"light": int(ids[k]), **{m: score(v, P[k], mask) for m, v in preds.items()}})
    return {"object": obj, "held": list(held), "rows": rows,
            "template_relief": btf.meta["params"].get("template_relief"), "photos": {r["light"]: P[ids.index(r["light"])]
                                                                         for r in rows},
            "mask": mask, "time_s": {"recover": t1 - t0, "synthesize": t2 - t1}}


METHODS = ("ours",) + BASELINES


def sphere_normals(mask: np.ndarray) -> np.ndarray:
    """Normals ``(H, W, 3)`` of a sphere seen from the front, from its circular mask (centroid, area radius)."""
    ys, xs = np.nonzero(mask)
    cy, cx, r = ys.mean(), xs.mean(), np.sqrt(mask.sum() / np.pi)
    y, x = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    nx, ny = (x - cx) / r, -(y - cy) / r  # image rows go down; the material frame's y goes up
    nz = np.sqrt(np.clip(1 - nx * nx - ny * ny, 0, 1))
    return np.stack([nx, ny, nz], axis=-1)


def encoding_check(folder: Path) -> dict:
    """Photometric stereo's mean normal error (degrees) on a sphere's photos, decoded as linear and as sRGB.

    The encoding under which a Lambertian sphere's photos fit photometric
    stereo better is the one to import with; pixels within 10 % of the rim
    (grazing, where the mask's edge dominates) are left out.
    """
    from mitsuba_btf.io.images import srgb_to_linear
    from mitsuba_btf.recovery.photometric_stereo import woodham
    P, L, mask, _, _ = read_set(folder)
    n_true = sphere_normals(mask)
    inner = mask & (n_true[..., 2] > 0.45)
    out = {}
    for enc, imgs in (("linear", P), ("srgb", srgb_to_linear(P))):
        n, _ = woodham(imgs.mean(axis=-1), L)
        out[enc] = float(np.degrees(np.arccos(np.clip(np.sum(n * n_true, -1), -1, 1)))[inner].mean())
    return out


def summarize(splits: list) -> dict:
    """Per method: the mean of each score over every held-out photo, and the spread of the split means."""
    out = {}
    for m in METHODS:
        per = {k: [r[m][k] for s in splits for r in s["rows"]] for k in ("psnr", "ssim", "detail")}
        means = [np.mean([r[m]["psnr"] for r in s["rows"]]) for s in splits]
        out[m] = {**{k: float(np.mean(v)) for k, v in per.items()}, "psnr_split_std": float(np.std(means))}
    return out


def table_lines(obj: str, splits: list, summary: dict) -> list[str]:
    """The object's Markdown table (every held-out photo, then the means) and its verdict line.

    ``splits`` are the stored form (``results.json``): each with ``rows`` of
    ``{"light": L, METHOD: {"psnr", "ssim", "detail"}}``.
    """
    lines = [f"### {obj}: held-out photos, PSNR (dB) / SSIM / fine-detail correlation", "",
             "| split | light | " + " | ".join(METHODS) + " |",
             "| --- | --- | " + " | ".join("---" for _ in METHODS) + " |"]
    for n, s in enumerate(splits):
        for r in s["rows"]:
            lines.append(f"| {n} | {r['light']} | " + " | ".join(
                f"{r[m]['psnr']:.2f} / {r[m]['ssim']:.3f} / {r[m]['detail']:.2f}" for m in METHODS) + " |")
    lines.append("| mean | all | " + " | ".join(
        f"**{summary[m]['psnr']:.2f}** ± {summary[m]['psnr_split_std']:.2f} / {summary[m]['ssim']:.3f} / "
        f"{summary[m]['detail']:.2f}" for m in METHODS) + " |")
    best = max(BASELINES, key=lambda m: summary[m]["psnr"])
    d = summary["ours"]["psnr"] - summary[best]["psnr"]
    ok = d >= 1.0 and summary["ours"]["ssim"] >= 0.97
    reliefs = sorted({s.get("template_relief") for s in splits if s.get("template_relief") is not None})
    lines += ["", f"Best baseline: {best} ({summary[best]['psnr']:.2f} dB); ours {d:+.2f} dB, SSIM "
                  f"{summary['ours']['ssim']:.3f}: target (>= +1 dB and SSIM >= 0.97) {'met' if ok else 'NOT met'}."
              + (f" Relief scale chosen by the samples' leave-one-out: {', '.join(f'{r:g}' for r in reliefs)}."
                 if reliefs else "")]
    return lines


def result_lines(results: dict) -> list[str]:
    """Every object's table of a results.json, then the encoding check (Markdown lines)."""
    out = []
    for obj, r in results["objects"].items():
        out += table_lines(obj, r["splits"], r["summary"]) + [""]
    enc = results.get("encoding_check_gray_deg")
    if enc:
        out += [f"Encoding check on the gray ball (photometric stereo's mean normal error): linear "
                f"{enc['linear']:.2f}°, sRGB {enc['srgb']:.2f}°.", ""]
    return out


def write_doc(results: dict, path: Path, command: str) -> None:
    """The Markdown page of a results.json: every object's table, the encoding check, the command and version."""
    out = ["# Real photographs: predicting held-out photos", "",
           f"Generated by `{command}` from its `results.json` (code version `{results['code_version'][:12]}`); "
           "the protocol is the docstring of `scripts/eval_photos.py`. Columns: ours = the BTF's image at the "
           "held-out setting (all defaults), then the baselines fitted to the same kept photos.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out + result_lines(results)))


def contact_sheet(obj: str, split: dict, summary: dict, path: Path) -> None:
    """Rows of held-out photos: photo | ours | the best baseline, sRGB, one gain each."""
    import imageio.v3 as iio

    from mitsuba_btf.io.images import linear_to_srgb
    best = max(BASELINES, key=lambda m: summary[m]["psnr"])
    rows = [np.concatenate([split["photos"][r["light"]], r["ours"]["_image"], r[best]["_image"]], axis=1)
            for r in split["rows"]]
    img = linear_to_srgb(np.clip(np.concatenate(rows, axis=0), 0.0, 1.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, (img * 255 + 0.5).astype(np.uint8))
    print(f"wrote {path}: per row light {', '.join(str(r['light']) for r in split['rows'])}; "
          f"columns photo | ours | {best}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of photo sets (default ../shared/data/psm)")
    ap.add_argument("--objects", default="rock,gray,cat", help="comma-separated set names under --data")
    ap.add_argument("--splits", type=int, default=3, help="how many held-out splits (at least 1)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--doc", type=Path, help="also write the tables as this Markdown page (a page of its own; docs/evaluation.md is written from --json)")
    ap.add_argument("--json", type=Path, help="also write the results here (e.g. docs/data/photos.json)")
    args = ap.parse_args(argv)
    if args.splits < 1:
        print("eval_photos: --splits must be at least 1", file=sys.stderr)
        return 2
    import mitsuba_btf  # noqa: F401  (variant and plugins)
    version = code_version()
    results = {"code_version": version, "objects": {}}
    for obj in [o for o in args.objects.split(",") if o]:
        folder = args.data / obj
        if not folder.is_dir():
            print(f"eval_photos: {folder}: no such photo set", file=sys.stderr)
            return 2
        n = len(read_set(folder)[3])
        splits = []
        for si, held in enumerate(splits_for(n)[:args.splits]):
            work = args.out / version[:12] / obj / f"split{si}"
            print(f"{obj} split {si}: holding out lights {held}", flush=True)
            splits.append(run_split(obj, folder, held, work, args.workers))
        summary = summarize(splits)
        print("\n" + "\n".join(table_lines(obj, splits, summary)))
        contact_sheet(obj, splits[0], summary, args.out / f"{obj}_sheet.png")
        results["objects"][obj] = {
            "summary": summary,
            "splits": [{"held": s["held"], "time_s": s["time_s"], "template_relief": s["template_relief"],
                        "rows": [{"light": r["light"], **{m: {k: v for k, v in r[m].items() if k != "_image"}
                                                          for m in METHODS}} for r in s["rows"]]}
                       for s in splits]}
    if (args.data / "gray").is_dir():
        enc = encoding_check(args.data / "gray")
        results["encoding_check_gray_deg"] = enc
        print(f"\nencoding check (gray ball, photometric stereo's mean normal error): linear {enc['linear']:.2f}°, "
              f"sRGB {enc['srgb']:.2f}° -> import default 'linear' "
              f"{'supported' if enc['linear'] <= enc['srgb'] else 'NOT supported'}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out / 'results.json'} (code version {version[:12]})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    if args.doc:
        write_doc(results, args.doc, "scripts/eval_photos.py " + " ".join(argv if argv is not None else sys.argv[1:]))
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
