"""The figures of a pipeline run (the paper's Fig. 3, 5, 7, 8, 9, 10) and its report page.

Reads only what the stages wrote into ``OUT`` (see :mod:`mitsuba_btf.pipeline`)
and writes PNGs into ``OUT/figures`` and the page ``OUT/index.html``.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..io.btf import BTF
from ..io.images import read_image, write_png
from ..io.samples import load_sample_set
from ..render.capture import contact_sheet, setting_label
from ..surface import shaded_relief


def _gray01(a: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(a, [1, 99])
    return np.clip((a - lo) / max(hi - lo, 1e-9), 0, 1)


def fig3(out: Path, figs: Path, detrend: int) -> list:
    """Inputs used for recovery, recovered height/albedo, synthesized height."""
    s = load_sample_set(out / "samples")
    rec = json.loads((out / "recovered" / "recover.json").read_text())
    used = rec.get("images", [])[:4]
    ims = [s.image(i) for i in used]
    exp = 0.9 / max(float(np.percentile(np.concatenate([i.ravel() for i in ims]), 99)), 1e-9)
    write_png(figs / "fig3a_inputs.png", contact_sheet(ims, [setting_label(s.settings[i]) for i in used], cols=4,
                                                       exposure=exp))
    h = read_image(out / "recovered" / "height.exr")
    hs = read_image(out / "heightsynth" / "height.exr")
    write_png(figs / "fig3c_recovered_relief.png", shaded_relief(h), linear=False)
    write_png(figs / "fig3c_recovered_height.png", _gray01(h), linear=False)
    write_png(figs / "fig3_albedo.png", read_image(out / "recovered" / "albedo.exr"))
    write_png(figs / "fig3d_synthesized_relief.png", shaded_relief(hs), linear=False)
    images = [{"path": "figures/fig3a_inputs.png", "caption": "(a) the 4 automatically chosen input images"},
              {"path": "figures/fig3c_recovered_relief.png", "caption": f"(c) recovered height, shaded ({h.shape[1]}²)"},
              {"path": "figures/fig3c_recovered_height.png", "caption": "(c) recovered height as gray levels"},
              {"path": "figures/fig3_albedo.png", "caption": "recovered albedo"},
              {"path": "figures/fig3d_synthesized_relief.png", "caption": f"(d) synthesized height, shaded ({hs.shape[1]}²)"}]
    exemplar = out / "heightsynth" / "exemplar.exr"
    if exemplar.is_file():  # a run folder whose height synthesis kept no exemplar has none
        write_png(figs / "fig3d_exemplar_relief.png", shaded_relief(read_image(exemplar)), linear=False)
        images.insert(4, {"path": "figures/fig3d_exemplar_relief.png",
                          "caption": f"(d) synthesized from: the recovered height minus its degree-{detrend} "
                                     "polynomial trend, shaded"})
    truth = out / "samples" / "truth" / "height.exr"
    if truth.is_file():
        write_png(figs / "fig3_truth_relief.png", shaded_relief(read_image(truth)), linear=False)
        images.append({"path": "figures/fig3_truth_relief.png", "caption": "ground-truth height of the capture, shaded"})
    weights = sorted((out / "recovered").glob("weights_*.png"))
    images += [{"path": f"recovered/{w.name}", "caption": f"outlier weights {w.stem[8:]} (dark = shadow/highlight)"}
               for w in weights[:4]]
    return images


def fig5(args: dict, figs: Path, btf: BTF, s) -> list:
    """Block-copy stages of one setting (Fig. 5), replayed with the configuration stored in the BTF.

    ``args`` are the ``synthesize_btf`` arguments the run's BTF stage used
    (:meth:`mitsuba_btf.pipeline.Pipeline.btf_arguments`): the same inputs, read the same way.
    """
    from ..surface import load_height
    from ..synthesis import SynthesisConfig, Synthesizer
    from .plates import stages_figure
    params = btf.meta.get("params")
    if params is None or params.get("method") != "blockcopy" or params.get("layout_copy"):
        return []  # captured, coherent or on the samples' layout: no block-copy stages
    height = load_height(args["height"])
    albedo = read_image(args["albedo"])
    coords = None
    if params.get("coords_sha1") is not None:
        from ..synthesis.config import _source_map
        coords = _source_map(args["coords"], args.get("recovered"), s, height.shape)
    try:
        cfg = SynthesisConfig.from_description(params, args["samples"], height, albedo, btf.settings, coords)
    except ValueError as e:  # the run's inputs changed since the BTF was made: its stages cannot be replayed
        warnings.warn(f"{btf.path}: Fig. 5 left out: {e}")
        return []
    syn = Synthesizer(cfg, s)
    # A setting with long shadows shows the stages best.
    i = int(np.argmax(btf.settings[:, 2] - 0.3 * btf.settings[:, 0]))
    res, tpl, ch = syn.image(i, trace=True)
    ref = syn.reference(ch[0], btf.settings[i])
    stages_figure(tpl, ref.colour, res.parts[0], figs / "fig5_stages.png")
    return [{"path": "figures/fig5_stages.png",
             "caption": f"block-copy stages at {setting_label(btf.settings[i])}: template, warped reference, "
                        "priority blocks, before hole filling, hole filling, final"}]


def fig7(figs: Path, btf: BTF, s) -> list:
    """Real samples beside the synthesized BTF image of the nearest stored setting (Fig. 7)."""
    pick = np.linspace(0, len(s) - 1, 3).astype(int)
    pairs, labels = [], []
    for k in pick:
        v, l = s.settings[k, :2], s.settings[k, 2:]
        j = btf.nearest(v, l, isotropic=False)
        pairs += [s.image(int(k)), btf.image_at(j)]
        labels += [f"real {setting_label(s.settings[k])}", f"synth {setting_label(btf.settings[j])}"]
    write_png(figs / "fig7_real_vs_synth.png", contact_sheet(pairs, labels, cols=2))
    return [{"path": "figures/fig7_real_vs_synth.png",
             "caption": "real sample images (left) and synthesized BTF images of the nearest stored setting (right), "
                        "on a synthesized height field: different surface, same material"}]


def fig8(figs: Path, btf: BTF) -> list:
    """One view under many lights."""
    from .plates import lights_plate
    s = btf.settings
    views = np.unique(np.round(s[:, :2], 4), axis=0)
    v = views[np.argmin(np.abs(views[:, 0] - 30) + 0.01 * np.abs(views[:, 1]))]
    sel = [i for i in range(len(s)) if np.allclose(s[i, :2], v, atol=1e-3)]
    sel = sorted(sel, key=lambda i: (s[i, 2], s[i, 3]))[:16]
    lights_plate([btf.image_at(i) for i in sel], s[sel], figs / "fig8_plate.png")
    return [{"path": "figures/fig8_plate.png",
             "caption": f"one view (θ={v[0]:.0f}°, φ={v[1]:.0f}°) under {len(sel)} lights"}]


def build_report(p) -> dict:
    """Write the figures and ``OUT/index.html`` of a finished pipeline ``p``."""
    from .html import write_report
    out = p.out
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    btf = BTF.open(p.btf_path)
    st = p.state["stages"]
    rows = [[k, st[k].get("time_s"), json.dumps(st[k].get("figures", {}))] for k in st]
    text = ("Built-in material '%s' captured under the 205 CUReT settings." % p.cfg.material
            if p.cfg.demo else f"Sample set {p.source}.")
    text += "".join(f" Warning, {w}." for w in p.summary()["warnings"])
    sections = [{"title": "Run", "text": text,
                 "table": {"columns": ["stage", "seconds", "figures"], "rows": rows}}]
    sections.append({"title": "Fig. 3 — inputs, recovered and synthesized height fields",
                     "images": fig3(out, figs, p.cfg.detrend)})
    s = load_sample_set(out / "samples")
    f5, f7 = fig5(p.btf_arguments(), figs, btf, s), fig7(figs, btf, s)
    sections.append({"title": "Fig. 5 — block copy stages", "images": f5})
    sections.append({"title": "Fig. 7 — synthesized vs real", "images": f7})
    sections.append({"title": "Fig. 8 — a plate over lighting directions", "images": fig8(figs, btf)})
    sc = out / "scenes"
    sections.append({"title": "Fig. 9 — bump mapping (left) vs BTF mapping (right)",
                     "images": [{"path": "scenes/fig9.png", "caption": "cylinder under a point light from the right"}]})
    sections.append({"title": "Fig. 10 — still life",
                     "images": [{"path": "scenes/fig10.png", "caption": "BTF-mapped torus, vase and cylinder"},
                                {"path": "scenes/preview.png", "caption": "material preview"}]})
    write_report(out, sections, btf_path=p.btf_path, title="mitsuba-btf report")
    return {"figures": {"pages": 1, "scene_images": len(list(sc.glob("*.png")))}}
