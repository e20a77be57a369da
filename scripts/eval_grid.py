#!/usr/bin/env python
"""The angular grid's own distance to the material: the true material at regular grids, by interpolation.

Per material, the capture simulator records the *true* material (its own relief, albedo and
BSDF, the samples' layout) at every setting of regular view × light grids
(:func:`mitsuba_btf.directions.regular_grid`): a BTF with no recovery and no synthesis in it.
Each is rendered through the ``btf`` plugin with each interpolation in the scenes of
``scripts/eval_scene.py`` and scored against that script's reference, the true relief as
displaced geometry, with its protocol: every render its own seed, the reference at
``REF_SPP_FACTOR`` × spp, the floor and each row over ``SEEDS`` seeds, PSNR and FLIP over the
object's pixels on the exposed sRGB image.

What it answers: how far from the material a perfect BTF on a given grid stays, and which
render-time interpolation of that grid comes closest (the plugin's ``auto`` default,
:func:`mitsuba_btf.directions.resolve_interpolation`).  The default was chosen on the
*tune* materials of ``scripts/eval_scene.py``; rows of other sets are report rows.

Usage::

    .venv/bin/python scripts/eval_grid.py [--out eval_grid_out] [--materials tune|seen|fresh|a,b]
        [--grids 3x8,5x12] [--modes eq8,quadrilinear] [--width 192] [--spp 32] [--json docs/data/grid.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import eval_scene as E  # noqa: E402  (selects the variant, registers the btf plugin)
from mitsuba_btf.directions import INTERPOLATIONS, parse_grid, regular_grid  # noqa: E402
from mitsuba_btf.errors import InputError  # noqa: E402
from mitsuba_btf.materials import Material  # noqa: E402
from mitsuba_btf.render.capture import load_truth  # noqa: E402


def grid_methods(out: Path, material: str, grids, modes, workers: int) -> dict:
    """``{method: spec}`` of one material: its true relief (the reference) and each grid × mode."""
    work = out / material
    work.mkdir(parents=True, exist_ok=True)
    p = E.run_chain(work, material, workers, until="samples")
    truth = load_truth(E.truth_folder(work, p))
    th = truth["height"]
    th = th[..., 0] if th.ndim == 3 else th
    ta = np.clip(truth["albedo"], 0, 1).astype(np.float32)
    bsdf, key = E.true_bsdf(material)
    files = E.write_maps(work / "truth", height=th, albedo=ta)
    methods = {"reference": {"kind": "displaced", "height": files["height"], "albedo": files["albedo"],
                             "bsdf": bsdf, "albedo_key": key, "id": "grid/reference"}}
    true_m = Material(material, th.astype(np.float32), ta, bsdf, key)
    for nt, nphi in grids:
        f = E.captured(work / f"true_{nt}x{nphi}.btf", true_m, regular_grid(nt, nphi), workers)
        for mode in modes:
            name = f"{nt}x{nphi} {mode}"
            methods[name] = {"kind": "btf", "filename": f, "interpolation": mode, "id": f"grid/{nt}x{nphi}_{mode}"}
    return methods


def evaluate(out: Path, material: str, grids, modes, width: int, spp: int, workers: int, masks: dict) -> dict:
    t0 = time.perf_counter()
    methods = grid_methods(out, material, grids, modes, workers)
    res = {"set": next((k for k, v in E.SETS.items() if material in v), "other"), "tables": {}}
    rows = []
    for sc in E.SCENES:
        imgs = E.render_table(out / material / "renders", sc, methods, width, spp)
        scores, shown = E.score_table(imgs, methods, masks[sc])
        res["tables"][sc] = scores
        rows.append([(shown["reference"], f"{material} {sc}: true material")]
                    + [(shown[m], f"{m} {E.mean_std(scores[m]['psnr'])[0]:.1f} dB") for m in methods if m != "reference"])
    E.figure(rows, out / f"figure_{material}.png")
    res["time_s"] = round(time.perf_counter() - t0, 1)
    return res


def format_table(doc: dict) -> str:
    """Markdown: one row per (material, scene), PSNR mean ± std over seeds / FLIP, the floor first."""
    lines = []
    for m, r in doc["materials"].items():
        for sc, s in r["tables"].items():
            if not lines:
                cols = list(s)
                lines += ["| material | set | scene | " + " | ".join(cols) + " |",
                          "| --- | --- | --- |" + " --- |" * len(cols)]
            cells = []
            for c in cols:
                mu, sd = E.mean_std(s[c]["psnr"])
                cells.append(f"{mu:.2f} ± {sd:.2f} / {E.mean_std(s[c]['flip'])[0]:.3f}")
            lines.append(f"| {m} | {r['set']} | {sc} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from mitsuba_btf.runtime import code_version
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="eval_grid_out")
    ap.add_argument("--materials", default="tune", help="all, tune, seen, fresh, or a comma-separated list")
    ap.add_argument("--grids", default="3x8,5x12", help="comma-separated NTxNP grids")
    ap.add_argument("--modes", default="eq8,quadrilinear", help="comma-separated plugin interpolations")
    E.add_run_arguments(ap, 192, 32, "docs/data/grid.json")
    a = ap.parse_args(argv)
    problems = E.run_argument_problems(a)
    if problems:
        print(f"eval_grid: {problems[0]}", file=sys.stderr)
        return 2
    mats = a.materials
    try:
        grids = [parse_grid(g) for g in a.grids.split(",")]
    except (InputError, ValueError) as e:
        print(f"eval_grid: --grids: {e}", file=sys.stderr)
        return 2
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    named = [m for m in INTERPOLATIONS if m != "auto"]  # a row names the lookup it measures
    if not modes or any(m not in named for m in modes):
        print(f"eval_grid: --modes: choose from {', '.join(named)}, got {a.modes!r}", file=sys.stderr)
        return 2
    version = code_version(extra=[__file__, Path(E.__file__)])
    out = Path(a.out) / version[:12]
    out.mkdir(parents=True, exist_ok=True)
    setup = {"width": a.width, "spp": a.spp, "seeds": E.SEEDS, "ref_spp": a.spp * E.REF_SPP_FACTOR,
             "grids": [f"{g[0]}x{g[1]}" for g in grids], "modes": modes}
    print(f"eval_grid: variant {E.mi.variant()}, {setup}, materials {', '.join(mats)}; results in {out}", flush=True)
    masks = {sc: E.object_mask(sc, a.width) for sc in E.SCENES}
    rj = out / "results.json"
    doc = json.loads(rj.read_text()) if rj.is_file() else {}
    if doc.get("setup") != setup:
        doc = {"code_version": version, "variant": E.mi.variant(), "setup": setup, "materials": {}}
    for m in mats:
        doc["materials"][m] = evaluate(out, m, grids, modes, a.width, a.spp, a.workers, masks)
        rj.write_text(json.dumps(doc, indent=1))
        print(f"  {m}: {doc['materials'][m]['time_s']:.0f} s", flush=True)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(doc, indent=1))
    print(format_table(doc))
    print(f"\nfigures: {out}/figure_*.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
