#!/usr/bin/env python
"""Quality of BTF synthesis (paper Sec. 6): fidelity, consistency, statistics, figures.

Protocols (all images rectified to the surface plane, linear; sizes in pixels)
-----------------------------------------------------------------------------
**Fidelity, recovered height field.**  Per material: the capture simulator
renders one instance under the 205 CUReT conditions (the sample set) and under
``--held`` settings drawn from the paper's 5×12×5×12 grid (held out: never in
the sample set, ground truth only).  The height field and albedo are
recovered from 4 sample images (``mitsuba_btf.recovery.from_samples``, method
``hfs``); the held-out settings are synthesized and compared with the
simulator's ground truth: PSNR (peak = the ground truth's maximum, the same
for every method) and SSIM (gray, data range = the ground truth's range).
Baselines in the same run: (a) the warped nearest sample alone, (b) the Eq. 8
blend of the ``M`` warped nearest samples, (c) the template alone (Mitsuba
render of the recovered height and albedo, Lambertian, RGB).

*What makes it fair.*  The ground truth is the very surface instance the
samples show, on the same (rectified) pixel grid, so pixelwise scores reward
*registration* as much as appearance.  (i) Baselines (a)/(b) are therefore
run twice: with the default Eq. 7 warp (rotated/mirrored samples: not
registered with the ground truth, so they lose pixelwise for a reason that
is not appearance) and with Eq. 6 (unrotated, pixel-registered — the strong
baseline).  The target (≥ 2 dB over (b)) is checked against the *stronger*
of the two.  (ii) Our block copy takes blocks from anywhere in the
reference; it is registered with the ground truth only through the template
(rendered from a height field recovered from these very samples).  The
``registered`` variant also uses the position correspondence that the
recovered height field has with the samples (the paper's Sec. 6.1 closing
remark).  (iii) No held-out image is ever used as a sample or for recovery.
(iv) The same runs with the capture's *true* height field and albedo show
what the method gives when the geometry is right (an upper bound that
separates Sec. 6 from recovery errors).

**Consistency (Fig. 4).**  A height field (and albedo, carried through the
same coordinate map) is synthesized from the capture's exemplar; one view
and ≥ 6 lights of a BTF on it are synthesized; Woodham photometric stereo on
those images gives normals, compared with the synthesized height field's
own (mean angle).  Reference: the same on the capture simulator's renders
of that height field and albedo with the material's BSDF.  Fig. 4 baseline:
each image synthesized independently by plain 2-D texture synthesis from
its (warped) reference, with no template (image quilting).  Two estimates
that know nothing of the geometry are printed beside it — flat normals and
the true normals shuffled over the pixels — as the ceiling of how far any
baseline can fall behind the reference.

**Statistics.**  For the synthesized height field: texture-statistic
distances (``mitsuba_btf.metrics.texture_distances``, gray) between each BTF
image and a ground-truth render of a *fresh* instance of the material at the
same setting, against the distance between two fresh ground-truth instances;
ratio per statistic = mean over settings; target ≤ 1.5.  The "simulator
(ceiling)" row measures the simulator's own renders of the same synthesized
height field and albedo: what any BTF on this geometry can reach, i.e. the
part of a failure that belongs to geometry synthesis.

Usage::

    .venv/bin/python scripts/eval_btf.py [--out eval_btf_out] [--size 128]
        [--materials pebbles,plaster,terrycloth] [--held 16] [--refs 4] [--quick]
        [--only fidelity,consistency,statistics,figures] [--block JSON] [--no-relight] [--seed 2001]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

import mitsuba_btf  # noqa: F401  (selects the variant)
from mitsuba_btf.directions import angles_to_vector, curet_conditions, regular_grid
from mitsuba_btf.io.images import to_gray
from mitsuba_btf.io.samples import SampleSet, load_sample_set, write_sample_set
from mitsuba_btf.render import HeightFieldRenderer
from mitsuba_btf.render.capture import capture, load_truth, material_with
from mitsuba_btf.surface import angular_error_deg, normals_from_height
from mitsuba_btf.synthesis import synthesize_btf
from mitsuba_btf.synthesis.baselines import nearest_sample, quilt, sample_blend
from mitsuba_btf.report.plates import lights_plate, stages_figure
from mitsuba_btf.synthesis.blockcopy import BlockCopyParams
from mitsuba_btf.synthesis.config import SynthesisConfig
from mitsuba_btf.synthesis.synthesizer import Synthesizer

#: Block-copy tuning of every run (``--block``); the defaults when empty.
BLOCK: dict = {}
#: Relighting of the references (``--no-relight``: the paper's pure copies).
RELIGHT: dict = {"relight": True}

SEED = 2001
#: Added to every capture's instance seed: ``--seed`` draws new material instances too.
SEED_OFFSET = 0


def capture_seed(base: int) -> int:
    """Instance seed of one capture: ``base`` for the default draw, shifted (and kept >= 0) for others."""
    return (base + SEED_OFFSET) % 2 ** 31


def have(module: str) -> bool:
    try:
        __import__(module)
        return True
    except Exception as e:  # noqa: BLE001  (a module being written may fail in any way)
        print(f"  [skip] {module} unavailable: {type(e).__name__}: {e}")
        return False


# ----------------------------------------------------------------------------- data
def make_capture(work: Path, material: str, size: int, held: int) -> tuple[SampleSet, SampleSet, np.ndarray]:
    """Capture CUReT 205 + held-out grid settings once; return (samples, full set, held indices)."""
    folder = work / f"capture_{material}_{size}"
    rng = np.random.default_rng(SEED)
    grid = regular_grid(5, 12)
    targets = grid[rng.choice(len(grid), held, replace=False)]
    cur = curet_conditions()
    if not (folder / "samples.json").is_file():
        capture(material, folder, np.concatenate([cur, targets]), size=size, seed=capture_seed(1), spp=32,
                progress=False)
    full = load_sample_set(folder)
    n = len(cur)
    sub = work / f"samples_{material}_{size}"
    if not (sub / "samples.json").is_file():  # a real folder: workers and recovery load it by path
        write_sample_set(sub, [full.image(i) for i in range(n)], full.settings[:n], material=material,
                         extra={"capture": full.meta.get("capture", {})})
    return load_sample_set(sub), full, np.arange(n, n + held)


def recovered(work: Path, samples: SampleSet, material: str):
    cache = work / f"recovered_{material}.npz"
    if cache.is_file():
        z = np.load(cache)
        return z["height"], z["albedo"], json.loads(str(z["info"]))
    from mitsuba_btf.recovery import recover
    t = time.perf_counter()
    r = recover(samples, images="auto", method="hfs")
    info = {"images": [int(i) for i in r.info["images"]], "time_s": time.perf_counter() - t}
    np.savez(cache, height=r.height, albedo=r.albedo, info=json.dumps(info))
    return r.height, r.albedo, info


# ----------------------------------------------------------------------------- metrics
def scores(gts, imgs):
    from mitsuba_btf.metrics import psnr, ssim
    p = [psnr(g, x, float(g.max())) for g, x in zip(gts, imgs)]
    s = []
    for g, x in zip(gts, imgs):
        gg, xx = to_gray(g), to_gray(x)
        s.append(ssim(gg, xx, float(gg.max() - gg.min())))
    return float(np.mean(p)), float(np.mean(s))


def synth_images(samples, height, albedo, settings, refs, **kw):
    kw.setdefault("block", BlockCopyParams(**BLOCK))
    for k, v in {"calibration": 0.0, **RELIGHT}.items():  # per-image figures: the brightness ratio alone
        kw.setdefault(k, v)
    cfg = SynthesisConfig(samples=str(samples.root), height=height, albedo=albedo, settings=settings,
                          refs=refs, periodic=True, template_albedo=albedo is not None, **kw)
    syn = Synthesizer(cfg, samples)
    return [syn.image(i)[0].image for i in range(len(settings))], syn


def template_alone(height, albedo, settings):
    a = albedo if albedo.ndim == 3 else np.repeat(albedo[..., None], 3, 2)
    r = HeightFieldRenderer(height, np.clip(a, 0, 1), {"type": "diffuse"}, spp=32)
    return [r.render(c, seed=k) for k, c in enumerate(settings)]


# ----------------------------------------------------------------------------- sections
def fidelity(work: Path, materials, size, held, refs, out: Path) -> dict:
    print(f"\n== Fidelity: {len(materials)} materials, {size}², 205 CUReT samples, {held} held-out grid settings, "
          f"M = {refs} ==")
    rows = {}
    for m in materials:
        samples, full, hidx = make_capture(work, m, size, held)
        tset = full.settings[hidx]
        gts = [full.image(int(i)) for i in hidx]
        truth = load_truth(full.root)
        row = {}
        for iso in (True, False):
            tag = "eq7" if iso else "eq6"
            row[f"(a) nearest {tag}"] = scores(gts, [nearest_sample(samples, c, isotropic=iso, periodic=True) for c in tset])
            row[f"(b) eq8 blend {tag}"] = scores(gts, [sample_blend(samples, c, refs, isotropic=iso, periodic=True)
                                                     for c in tset])
        geoms = []
        if have("mitsuba_btf.recovery"):
            h, a, info = recovered(work, samples, m)
            print(f"  {m}: recovered from images {info['images']} in {info['time_s']:.0f} s; "
                  f"normal error vs truth {angular_error_deg(normals_from_height(h, periodic=False), truth['normals']):.1f}°")
            geoms.append(("recovered", h, a))
        geoms.append(("true", truth["height"], truth["albedo"]))
        for gname, h, a in geoms:
            row[f"(c) template alone [{gname}]"] = scores(gts, template_alone(h, a, tset))
            t = time.perf_counter()
            row[f"ours [{gname}]"] = scores(gts, synth_images(samples, h, a, tset, refs)[0])
            row[f"ours registered [{gname}]"] = scores(gts, synth_images(samples, h, a, tset, refs, isotropic=False,
                                                                         registered=True)[0])
            ident = np.stack(np.mgrid[0:h.shape[0], 0:h.shape[1]], -1)  # this geometry is on the sample grid
            row[f"coherent [{gname}]"] = scores(gts, synth_images(samples, h, a, tset, refs, isotropic=False,
                                                                  method="coherent", coords=ident)[0])
            print(f"  {m} [{gname}] synthesized in {time.perf_counter() - t:.0f} s")
        rows[m] = row
        for k, (p, s) in row.items():
            print(f"  {m:12s} {k:34s} PSNR {p:6.2f} dB  SSIM {s:.3f}")
    print("\n  mean over materials:")
    keys = list(next(iter(rows.values())).keys())
    mean = {k: (float(np.mean([rows[m][k][0] for m in rows if k in rows[m]])),
                float(np.mean([rows[m][k][1] for m in rows if k in rows[m]]))) for k in keys}
    for k, (p, s) in mean.items():
        print(f"  {'':12s} {k:34s} PSNR {p:6.2f} dB  SSIM {s:.3f}")
    for gname in ("recovered", "true"):
        if f"ours [{gname}]" not in mean:
            continue
        best_b = max(mean["(b) eq8 blend eq7"][0], mean["(b) eq8 blend eq6"][0])
        for v in ("ours", "ours registered", "coherent"):
            gain = mean[f"{v} [{gname}]"][0] - best_b
            gain7 = mean[f"{v} [{gname}]"][0] - mean["(b) eq8 blend eq7"][0]
            print(f"  {v} [{gname}]: {gain:+.2f} dB over the stronger (b); {gain7:+.2f} dB over (b) with the Eq. 7 "
                  f"warp  (target >= +2 dB: {'PASS' if gain >= 2 else 'FAIL'} / {'PASS' if gain7 >= 2 else 'FAIL'})")
    (out / "fidelity.json").write_text(json.dumps({"rows": rows, "mean": mean}, indent=1))
    return mean


def synthesized_geometry(work: Path, material: str, size: int):
    from mitsuba_btf.heightsynth import synthesize_height
    truth = load_truth(work / f"capture_{material}_{size}")
    r = synthesize_height(truth["height"], size, seed=SEED, tileable=True, extra=[truth["albedo"]])
    return r.height, r.extra[0], r.coords  # coords: on the sample grid (the capture's own height field)


def woodham_error(images, settings, normals) -> float:
    from mitsuba_btf.recovery.photometric_stereo import woodham
    L = angles_to_vector(settings[:, 2], settings[:, 3])
    n, _ = woodham(np.stack([to_gray(i) for i in images]), L)
    return angular_error_deg(n, normals)


def consistency(work: Path, materials, size, refs, out: Path) -> dict:
    print(f"\n== Consistency (Fig. 4): one view, 8 lights, synthesized height field, {size}², M = {refs} ==")
    if not (have("mitsuba_btf.heightsynth") and have("mitsuba_btf.recovery.photometric_stereo")):
        return {}
    view = (0.0, 0.0)
    lights = [(45.0, float(p)) for p in range(0, 360, 45)]
    sets = np.array([[*view, *l] for l in lights])
    res = {}
    for m in materials:
        samples, _, _ = make_capture(work, m, size, 16)
        h, a, coords = synthesized_geometry(work, m, size)
        nrm = normals_from_height(h)
        # One cached BTF per configuration: resuming one with other parameters is refused.
        tag = ("relit" if RELIGHT["relight"] else "norelight") + (
            "_" + hashlib.sha1(json.dumps(BLOCK, sort_keys=True).encode()).hexdigest()[:8] if BLOCK else "")
        btf = synthesize_btf(samples, h, work / f"consistency_{m}_{tag}.btf", albedo=a, settings=sets, refs=refs,
                             block=BLOCK, template_albedo=True, resume=True, progress=False, pixel_type="float",
                             periodic=True, **RELIGHT)
        ours = [btf.image_at(i) for i in range(len(sets))]
        ref_dir = work / f"consistency_truth_{m}"
        if not (ref_dir / "samples.json").is_file():
            capture(material_with(m, h, a, seed=capture_seed(3)), ref_dir, sets, size=size, seed=capture_seed(3), spp=32,
                    progress=False)
        gt = load_sample_set(ref_dir)
        truth_imgs = [gt.image(i) for i in range(len(sets))]
        indep = [quilt(nearest_sample(samples, c, isotropic=True, periodic=True), (size, size),
                       block=max(8, size // 6), overlap=max(2, size // 24), rng=np.random.default_rng([SEED, k]))
                 for k, c in enumerate(sets)]
        coh, _ = synth_images(samples, h, a, sets, refs, method="coherent", coords=coords, isotropic=False)
        e = {"reference (simulator renders)": woodham_error(truth_imgs, sets, nrm),
             "ours (template-guided)": woodham_error(ours, sets, nrm),
             "ours, coherent method": woodham_error(coh, sets, nrm),
             "Fig. 4 baseline (independent quilting)": woodham_error(indep, sets, nrm)}
        ref = e["reference (simulator renders)"]
        # Ceilings for the baseline: estimates that know nothing of the geometry.
        flat = np.zeros_like(nrm)
        flat[..., 2] = 1.0
        shuffled = nrm.reshape(-1, 3)[np.random.default_rng(SEED).permutation(nrm.shape[0] * nrm.shape[1])]
        e["no information: flat normals"] = angular_error_deg(flat, nrm)
        e["no information: shuffled normals"] = angular_error_deg(shuffled.reshape(nrm.shape), nrm)
        for k, v in e.items():
            print(f"  {m:12s} {k:40s} {v:5.1f}°  ({v / ref:.2f}x reference)")
        print(f"  {m:12s} ours <= 1.5x: {'PASS' if e['ours (template-guided)'] <= 1.5 * ref else 'FAIL'};  "
              f"baseline >= 3x: {'PASS' if e['Fig. 4 baseline (independent quilting)'] >= 3 * ref else 'FAIL'}")
        res[m] = e
        lights_plate(ours, sets, out / f"fig8_{m}_ours.png")
        lights_plate(truth_imgs, sets, out / f"fig8_{m}_simulator.png")
        lights_plate(indep, sets, out / f"fig4_{m}_independent.png")
    (out / "consistency.json").write_text(json.dumps(res, indent=1))
    return res


def statistics(work: Path, materials, size, refs, out: Path) -> dict:
    print(f"\n== Statistics: BTF on a synthesized height field vs fresh instances, {size}² ==")
    if not (have("mitsuba_btf.heightsynth") and have("mitsuba_btf.metrics")):
        return {}
    from mitsuba_btf.metrics import STATISTICS, texture_distances
    rng = np.random.default_rng(SEED + 1)
    grid, cur = regular_grid(5, 12), curet_conditions()
    # Two kinds of settings: sample (CUReT) settings, where the reference is the
    # exact-setting sample and only the synthesis is measured, and grid settings
    # between samples, where the interpolation of Sec. 6.2/6.3 adds its error.
    # Grazing settings (> 70°) of a small patch are mostly parallax and are left out.
    kinds = {}
    for name, pool in (("sample settings", cur), ("grid settings", grid)):
        cand = pool[rng.permutation(len(pool))]
        kinds[name] = cand[(cand[:, 0] < 70) & (cand[:, 2] < 70)][:10]
    res = {}
    for m in materials:
        samples, _, _ = make_capture(work, m, size, 16)
        h, a, coords = synthesized_geometry(work, m, size)
        res[m] = {}
        for kind, sets in kinds.items():
            fresh = []
            for seed in (capture_seed(101), capture_seed(202)):
                d = work / f"fresh_{m}_{kind.split()[0]}_{seed}"
                if not (d / "samples.json").is_file():
                    capture(m, d, sets, size=size, seed=seed, spp=32, progress=False)
                fresh.append(load_sample_set(d))
            # The ceiling of any BTF on this geometry: the simulator's own renders of the synthesized
            # height field and albedo (what geometry synthesis alone leaves of the statistics).
            sim_dir = work / f"simulator_{m}_{kind.split()[0]}"
            if not (sim_dir / "samples.json").is_file():
                capture(material_with(m, h, a, seed=capture_seed(7)), sim_dir, sets, size=size, seed=capture_seed(7),
                        spp=32, progress=False)
            sim = load_sample_set(sim_dir)
            runs = [("simulator", 0)] + [(meth, M) for meth in ("blockcopy", "coherent") for M in sorted({1, refs})]
            for method, M in runs:
                if method == "simulator":
                    imgs = [sim.image(i) for i in range(len(sets))]
                else:
                    kw = {} if method == "blockcopy" else {"method": method, "coords": coords, "isotropic": False}
                    imgs, _ = synth_images(samples, h, a, sets, M, **kw)
                ours_d = {k: [] for k in STATISTICS}
                ref_d = {k: [] for k in STATISTICS}
                for i in range(len(sets)):
                    A = to_gray(fresh[0].image(i))
                    o = texture_distances(to_gray(imgs[i]), A)
                    r = texture_distances(to_gray(fresh[1].image(i)), A)
                    for k in STATISTICS:
                        ours_d[k].append(o[k])
                        ref_d[k].append(r[k])
                ratio = {k: float(np.mean(ours_d[k]) / max(np.mean(ref_d[k]), 1e-12)) for k in STATISTICS}
                label = (f"{kind}, simulator (ceiling)" if method == "simulator" else
                         f"{kind}, M={M}" + ("" if method == "blockcopy" else ", coherent"))
                res[m][label] = ratio
                bad = [k for k, v in ratio.items() if v > 1.5]
                print(f"  {m:12s} {label:36s} " + "  ".join(f"{k} {v:.2f}x" for k, v in ratio.items())
                      + f"  -> {'PASS' if not bad else 'FAIL (' + ', '.join(bad) + ')'}")
    (out / "statistics.json").write_text(json.dumps(res, indent=1))
    return res


def fig5(work: Path, material: str, size: int, out: Path) -> None:
    samples, full, hidx = make_capture(work, material, size, 16)
    truth = load_truth(full.root)
    t = full.settings[hidx[:1]]
    cfg = SynthesisConfig(samples=str(samples.root), height=truth["height"], albedo=truth["albedo"], settings=t,
                          periodic=True, template_albedo=True, refs=1, calibration=0.0)
    syn = Synthesizer(cfg, samples)
    res, tpl, ch = syn.image(0, trace=True)
    ref = syn.reference(ch[0], t[0]).colour
    stages_figure(tpl, ref, res.parts[0], out / f"fig5_{material}.png")
    print(f"\n  Fig. 5 stages: {out / f'fig5_{material}.png'}  (stats {res.parts[0].stats})")


def set_seed(seed: int) -> None:
    global SEED, SEED_OFFSET
    SEED, SEED_OFFSET = int(seed), int(seed) - 2001


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="eval_btf_out")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--materials", default="pebbles,plaster,terrycloth")
    ap.add_argument("--held", type=int, default=16)
    ap.add_argument("--refs", type=int, default=4)
    ap.add_argument("--quick", action="store_true", help="64², 2 materials, 8 held-out settings")
    ap.add_argument("--only", default="fidelity,consistency,statistics,figures")
    ap.add_argument("--block", default="{}", help="block-copy tuning as JSON, e.g. '{\"prefer_large\": 0.2}' "
                    "(fields of mitsuba_btf.synthesis.blockcopy.BlockCopyParams)")
    ap.add_argument("--no-relight", action="store_true", help="synthesize without the references' relighting")
    ap.add_argument("--seed", type=int, default=SEED, help="another draw of the material instances, held-out "
                    "settings, synthesized geometry and baselines (the synthesis keeps its own seed 0); its figures "
                    "go to OUT/seedN/ (checks that a figure is not one draw's luck)")
    a = ap.parse_args()
    if a.seed < 0:
        ap.error(f"--seed must be >= 0, got {a.seed}")
    set_seed(a.seed)
    RELIGHT.update(relight=not a.no_relight)
    BLOCK.update(json.loads(a.block))
    BlockCopyParams(**BLOCK)  # unknown or invalid fields fail here, before any work
    if a.quick:
        a.size, a.held, a.materials = 64, 8, "pebbles,plaster"
    out = Path(a.out) if SEED == 2001 else Path(a.out) / f"seed{SEED}"  # captures and figures depend on the seed
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    mats = a.materials.split(",")
    only = set(a.only.split(","))
    t0 = time.perf_counter()
    if "fidelity" in only:
        fidelity(work, mats, a.size, a.held, a.refs, out)
    if "consistency" in only:
        consistency(work, mats, a.size, a.refs, out)
    if "statistics" in only:
        statistics(work, mats, a.size, a.refs, out)
    if "figures" in only:
        fig5(work, mats[0], a.size, out)
    print(f"\nfigures and JSON in {out}/  ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
