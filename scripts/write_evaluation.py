#!/usr/bin/env python
"""Write ``docs/evaluation.md`` from the evaluations' JSON: nothing in it is pasted by hand.

Sources (each written by the command named in the page):

=========================  ===================================================
``docs/data/scene.json``   ``scripts/eval_scene.py --json docs/data/scene.json``
``docs/data/grid.json``    ``scripts/eval_grid.py --json docs/data/grid.json``
``docs/data/photos.json``  ``scripts/eval_photos.py --out OUT --json docs/data/photos.json``
``docs/data/bench_btf.json``  ``scripts/bench_btf.py --only image,grid --full --json docs/data/bench_btf.json``
``docs/data/bench_plugin.json``  ``scripts/bench_plugin.py --json docs/data/bench_plugin.json``
``docs/data/mutation.json``  the newest figure of each mutation scope
                           (``scripts/mutation.sh``; the record is ``docs/mutation.md``)
=========================  ===================================================

A missing source is named in the page rather than skipped silently.
``tests/test_evaluation_doc.py`` checks that the committed page is what this
script writes from the committed JSON.

Usage::

    .venv/bin/python scripts/write_evaluation.py [--data docs/data] [--out docs/evaluation.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def scene_section(doc: dict) -> list[str]:
    from eval_scene import TABLE_TITLES, format_tables, mean_std, targets
    s = doc["setup"]
    mats = doc["materials"]
    met = {t: [sum(v for v in targets(t, row).values()) for r in mats.values() for row in r["tables"].get(t, {}).values()]
           for t in ("a", "b")}
    out = ["## Scenes, against the true material", "",
           f"Command: `.venv/bin/python scripts/eval_scene.py --width {s['width']} --spp {s['spp']} "
           "--json docs/data/scene.json` "
           f"(code version `{doc['code_version'][:12]}`, variant `{doc['variant']}`, {s['width']} px wide, "
           f"{s['spp']} spp per method and seed, the reference at {s['ref_spp']} spp, {s['seeds']} seeds). "
           "The protocol is the docstring of `scripts/eval_scene.py`: the reference is the material's own relief "
           "as displaced geometry with its true BSDF and albedo; every render has its own seed; `floor` is the "
           "reference object rendered again, what noise alone costs. Sets: *tune* (defaults were chosen on "
           "them), *seen* (reported before, looked at since), *fresh* (written with this evaluation, scored with "
           "the defaults fixed).", ""]
    for t in ("a", "b"):
        n = sum(len(r["tables"].get(t, {})) for r in mats.values())
        k = len(targets(t, next(iter(next(iter(mats.values()))["tables"][t].values())))) if n else 0
        full = sum(1 for v in met[t] if v == k)
        out.append(f"- {TABLE_TITLES[t]}: every target met on {full} of {n} (material, scene) rows.")
    rows = [(m, sc, r["tables"]["a"][sc]) for m, r in mats.items() for sc in r["tables"].get("a", {})]
    if rows:
        share = []
        for m, sc, row in rows:
            f, o = mean_std(row["floor"]["psnr"])[0], mean_std(row["ours"]["psnr"])[0]
            g, tr = mean_std(row["true_grid"]["psnr"])[0], mean_std(row["ours_true_relief"]["psnr"])[0]
            share.append(f"{m} {sc}: floor {f:.1f}, ours {o:.1f}, ours from the true relief {tr:.1f}, "
                         f"the true material on the BTF's grid {g:.1f}")
        out += ["", "Where layout (a)'s error comes from (PSNR dB): the recovery's share is the step from *ours* to "
                "*ours from the true relief*; the angular grid's is the step from the *true material on the BTF's grid* "
                "to the floor.", ""] + [f"- {x}" for x in share]
    out += [format_tables(mats), ""]
    return out


def grid_section(doc: dict) -> list[str]:
    from eval_grid import format_table
    s = doc["setup"]
    return ["## The angular grid: the true material at regular grids, by interpolation", "",
            f"Command: `.venv/bin/python scripts/eval_grid.py --grids {','.join(s['grids'])} --modes "
            f"{','.join(s['modes'])} --width {s['width']} --spp {s['spp']} --json docs/data/grid.json` "
            f"(code version `{doc['code_version'][:12]}`, variant `{doc['variant']}`, the reference at "
            f"{s['ref_spp']} spp, {s['seeds']} seeds). The true material (relief, albedo, BSDF) captured at every "
            "setting of each grid and rendered through the `btf` plugin, in the scenes and with the protocol of "
            "`scripts/eval_scene.py`: what a perfect BTF on that grid loses to the material. The plugin's "
            "`auto` interpolation (quadrilinear on a full regular grid) was chosen on the *tune* rows. "
            "Cells: PSNR dB mean ± std over seeds / mean FLIP.", "", format_table(doc), ""]


def photos_section(doc: dict) -> list[str]:
    from eval_photos import result_lines
    return ["## Real photographs: predicting held-out photos", "",
            "Command: `.venv/bin/python scripts/eval_photos.py --out eval_photos_out --json docs/data/photos.json` "
            f"(code version `{doc['code_version'][:12]}`; needs the photo sets of `../shared/data/psm`). The protocol "
            "is the docstring of `scripts/eval_photos.py`. Columns: ours = the BTF's image at the held-out setting "
            "(all defaults), then the baselines fitted to the same kept photos.", ""] + result_lines(doc)


def mutation_section(doc: dict) -> list[str]:
    cols = ["scope", "tests", "mutants", "killed", "target", "verdict"]
    out = ["## Mutation testing", "", "Each scope's newest figure (`scripts/mutation.sh SCOPE`; how each run was made "
           "is in `docs/mutation.md`).", "", "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    out += ["| " + " | ".join(r[c] for c in cols) + " |" for r in doc["scopes"]]
    return out + [""]


def _verdict(value: float, target: float, unit: str) -> str:
    return f"target <= {target:g} {unit}: {'met' if value <= target else 'MISSED'}"


def bench_btf_section(doc: dict) -> list[str]:
    n = f" --settings {doc['image']['n']}" if doc.get("image") else ""
    out = ["## Speed: BTF synthesis", "",
           f"Command: `.venv/bin/python scripts/bench_btf.py --only image,grid --full{n} --json docs/data/bench_btf.json` "
           f"({doc['material']}, {doc['size']}², the 205 CUReT conditions as samples, {doc['cpus']} CPUs, load average "
           f"{doc['load_average_before']:.1f} before and {doc['load_average_after']:.1f} after).", ""]
    im = doc.get("image")
    if im:
        out += [f"- One image, block copy and hole filling from one reference, template given: median "
                f"{im['block_copy_wall']:.3f} s wall, {im['block_copy_cpu']:.3f} s CPU over {im['n']} settings "
                f"({_verdict(im['block_copy_wall'], 0.1, 's')}); per image also the reference's warp and index "
                f"{im['reference_prep_wall']:.3f} s and the template {im['template_wall']:.3f} s."]
    tp = doc.get("templates")
    if tp:
        base = tp["8/4"]
        out += ["- Templates, median relative RMS noise against 256 spp and render time (spp / every n-th sample "
                "carries the interreflection; the first is the default): " + "; ".join(
                    f"{k}: {v['noise']:.3f} ({v['noise'] / base['noise']:.2f}×), {1e3 * v['seconds']:.0f} ms "
                    f"({v['seconds'] / base['seconds']:.2f}×)" for k, v in tp.items()) + "."]
    g = doc.get("grid")
    if g:
        what = ("the full grid measured" if g["full"] else
                f"extrapolated from {g['settings']} settings (not a full run)")
        minutes = (g["total_s"] if g["full"] else g["estimate_s"]) / 60
        out += [f"- The 5×12×5×12 grid (3600 settings) at {doc['size']}², {g['refs']} references an image, "
                f"{g['workers']} workers: {minutes:.1f} min, {what} ({_verdict(minutes, g['target_min'], 'min')}); "
                f"{g['cpu_per_image']:.3f} CPU-s an image, start-up included."]
    return out + [""]


def bench_plugin_section(doc: dict) -> list[str]:
    base = doc["modes"]["diffuse + bitmap"]
    out = ["## Speed: the plugin in fresh processes", "",
           f"Command: `.venv/bin/python scripts/bench_plugin.py --json docs/data/bench_plugin.json` (a sphere, 256², "
           f"16 spp, `{doc['variant']}`, a {doc['settings']}-setting BTF of {doc['size']}², each render pair in a "
           f"fresh process, medians of {doc['rounds']} interleaved rounds, load average {doc['load_average'][0]:.2f} "
           f"before and {doc['load_average'][1]:.2f} after). *Cold*: the process's first render (what "
           "`mitsuba-btf render` pays); *warm*: the same scene again.", "",
           "| mode | cold s | cold ÷ diffuse | warm s | warm ÷ diffuse | later processes that compiled | target |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for m, v in doc["modes"].items():
        cr, wr = v["cold_s"] / base["cold_s"], v["warm_s"] / base["warm_s"]
        goal = v.get("target")
        verdict = "" if goal is None else (f"<= {goal:g}: cold {'met' if cr <= goal else 'MISSED'}, "
                                           f"warm {'met' if wr <= goal else 'MISSED'}")
        out.append(f"| {m} | {v['cold_s']:.3f} | {cr:.2f} | {v['warm_s']:.3f} | {wr:.2f} | "
                   f"{v['compiling_processes']} of {doc['rounds'] - 1} | {verdict} |")
    return out + [""]


SECTIONS = (("scene.json", scene_section), ("grid.json", grid_section), ("photos.json", photos_section),
            ("bench_btf.json", bench_btf_section), ("bench_plugin.json", bench_plugin_section),
            ("mutation.json", mutation_section))


def render_page(data: Path) -> str:
    """The whole page from the JSON files in ``data``."""
    out = ["# Evaluation", "", "Generated by `.venv/bin/python scripts/write_evaluation.py` from the JSON in "
           "`docs/data/`; each section names the command that wrote its JSON.", ""]
    for name, section in SECTIONS:
        f = data / name
        if f.is_file():
            out += section(json.loads(f.read_text()))
        else:
            out += [f"*(no `{f.relative_to(data.parent) if f.is_relative_to(data.parent) else f}`: "
                    "run its command to fill this section)*", ""]
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT / "docs" / "data")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "evaluation.md")
    a = ap.parse_args(argv)
    if not a.data.is_dir():
        print(f"write_evaluation: --data {a.data}: no such folder", file=sys.stderr)
        return 2
    try:
        page = render_page(a.data)
    except (ValueError, KeyError) as e:
        print(f"write_evaluation: {a.data}: unreadable results ({type(e).__name__}: {e})", file=sys.stderr)
        return 2
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(f".{a.out.name}.tmp")
    tmp.write_text(page)
    tmp.replace(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
