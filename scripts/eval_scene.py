#!/usr/bin/env python
"""Scene fidelity: a synthesized BTF rendered in scenes, against a ground-truth BTF and a bump map.

Protocol, per material
----------------------
1. **The chain as a user runs it.**  Built-in materials go through
   ``mitsuba-btf demo`` (:class:`mitsuba_btf.pipeline.Pipeline`, demo mode,
   all defaults); held-out materials (``scripts/heldout_materials.py``) are
   captured by the simulator under CUReT's 205 conditions and go through
   ``mitsuba-btf run`` with its defaults.  Stages: samples → recovery →
   height synthesis → BTF (``material.btf`` on the default 3 × 8 grid).
2. **Ground truth.**  The capture simulator renders the *synthesized* height
   field with the albedo carried along with it (scaled per channel to the
   true albedo's mean: :func:`albedo_level`) and the material's true BSDF
   at the BTF's own settings (:func:`mitsuba_btf.render.capture.capture_btf`),
   twice, with two seeds: the second one's score is the noise floor.
   :func:`level_check` compares the ground truth's and the default BTF's
   brightness with the true material's at 24 of the settings drawn at random
   and at up to 24 grazing near-mirror ones (:func:`grazing_mirror_settings`).
3. **Scenes** (object only, so every object pixel is scored):
   ``cylinder``, a cylinder under a point light; ``sphere``, a sphere under
   an area light and a sky; ``plane``, a tiled plane seen at a grazing angle
   (view θ ≈ 72° at its centre) under a low point light.
4. **Renders.**  Each scene with: ground truth (capture seed 1: the
   reference; capture seed 2: the floor), the produced BTF with the ``btf`` plugin's defaults,
   the bump-map baseline (Mitsuba ``bumpmap`` of the synthesized height,
   ``diffuse`` with the carried albedo) and the strongest baseline without a
   BTF: ``bumpmap`` around a ``principled`` BSDF whose base-colour and
   roughness maps and specular value are fitted to the same samples by
   Mitsuba's differentiable evaluation (``scripts/fit_svbrdf.py``), carried
   onto the synthesized height field by its coordinate map.  A diagnostic row, ``material``
   (:func:`material_copy`): the true material captured at every setting of the BTF and placed
   through the same coordinate map, the best a copy of real pixels can do; its distance to the
   ground truth is what the recovered and synthesized relief changes, not the BTF synthesis.
   Optional variants (``--variant``) are BTFs synthesized from the same run with some options
   changed.
5. **Scores**, over the object's pixels, on what a user sees: the renders
   are exposed so the reference's 99th percentile is 0.8, encoded to sRGB
   and clipped to [0, 1].  PSNR (peak 1) and mean FLIP (``flip-evaluator``,
   LDR, 67 ppd).
6. **Targets**, per material and scene: PSNR ≥ bump + 3 dB and
   ≥ 32 dB; FLIP below the bump map's.

Tuning and report data
----------------------
The package's defaults (Eq. 7 references, templates with the albedo,
colour-aware matching, a specular lobe in the templates where the samples
show gloss, brightness calibration κ = 0.75 against the templates' median
level, no texel rotation in the plugin) were chosen on ``pebbles``, ``plaster`` and ``roughplastic`` (the
*tuning* materials).  ``terrycloth`` and the held-out ``glazed_tiles``,
``woven_ribbon`` and ``lacquered_cobbles`` are *report* materials: no default
was tuned on them.  The held-out ones were written for this evaluation.
``glazed_tiles`` has been looked at since: its failures were diagnosed on it
(first mirror settings 20-27x too bright, then a fitted coat 17.6x a clear
one), and each fix was a principled bound checked on ``roughplastic``, not a
value tuned on the tiles.  ``woven_ribbon`` was first scored with the
previous defaults fixed; ``lacquered_cobbles`` was written after the last
change of defaults (the coat's bound) and first scored with them.  The table
says which row is which.

Every render has its own sampler seed (:func:`render_seed`, one per scene
and method), so no two compared renders share Monte Carlo paths: the
plugin's sampling is the same whatever its texels hold, and a shared seed
would cancel the noise of a method against the reference's.  The floor is
the second ground truth rendered with its own seed.  Renders are reused only
while their key (:func:`render_key`: the scene, the BSDF, the files it
reads and the package's code version) is unchanged.

Usage::

    .venv/bin/python scripts/eval_scene.py [--out eval_scene_out] [--materials all|tune|report|a,b]
        [--width 256] [--spp 128] [--variant LABEL=JSON ...] [--workers 2] [--prepare]

``--variant 'aniso={"isotropic": false}'`` adds a BTF synthesized with those
:func:`mitsuba_btf.synthesis.synthesize_btf` arguments (a ``"plugin"`` key
holds ``btf`` plugin properties instead).  Everything is cached under
``--out``: a rerun only renders and scores what is missing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import mitsuba_btf  # noqa: E402,F401  (selects the variant, registers the btf plugin)
import mitsuba as mi  # noqa: E402

from fit_svbrdf import fit_principled, principled_bsdf  # noqa: E402
from heldout_materials import HELDOUT, generate_heldout  # noqa: E402
from mitsuba_btf.directions import curet_conditions  # noqa: E402
from mitsuba_btf.errors import InputError  # noqa: E402
from mitsuba_btf.io.samples import load_sample_set  # noqa: E402
from mitsuba_btf.io.images import linear_to_srgb, read_image, write_image, write_png  # noqa: E402
from mitsuba_btf.materials import MATERIALS, Material, generate  # noqa: E402
from mitsuba_btf.pipeline import Pipeline, PipelineConfig  # noqa: E402
from mitsuba_btf.io.btf import BTF  # noqa: E402
from mitsuba_btf.render.capture import capture, capture_btf, load_truth  # noqa: E402
from mitsuba_btf.scenes import bump_height  # noqa: E402
from mitsuba_btf.synthesis import synthesize_btf  # noqa: E402

TUNE = ("pebbles", "plaster", "roughplastic")
REPORT = ("terrycloth",) + HELDOUT
SCENES = ("cylinder", "sphere", "plane")
#: uv tiles of each scene's object, and the world width of one tile (the bump map's scale).
TILES = {"cylinder": (5, 2, 2 * np.pi * 0.8 / 5), "sphere": (6, 3, np.pi / 3), "plane": (8, 8, 0.5)}
GT_SEEDS = (1, 2)
GT_SPP = 16
#: Settings at which :func:`level_check` compares brightness with the true material.
LEVEL_SETTINGS = 24


# ----------------------------------------------------------------------------- scenes
def scene_dict(name: str, bsdf: dict, width: int, spp: int, integrator: dict | None = None) -> dict:
    """One evaluation scene with ``bsdf`` on its object (the object is the only shape)."""
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": width, "height": width * 3 // 4, "rfilter": {"type": "gaussian"}}
    sampler = {"type": "independent", "sample_count": spp}
    d = {"type": "scene", "integrator": integrator or {"type": "path", "max_depth": 4}}
    if name == "cylinder":
        d["sensor"] = {"type": "perspective", "fov": 34, "film": film, "sampler": sampler,
                       "to_world": T().look_at(origin=[0, -6.5, 0.6], target=[0, 0, 0], up=[0, 0, 1])}
        d["light"] = {"type": "point", "position": [4, -7, 1.5], "intensity": {"type": "rgb", "value": 120}}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.03}}
        d["object"] = {"type": "cylinder", "p0": [0, 0, -1], "p1": [0, 0, 1], "radius": 0.8, "bsdf": bsdf}
    elif name == "sphere":
        d["sensor"] = {"type": "perspective", "fov": 28, "film": film, "sampler": sampler,
                       "to_world": T().look_at(origin=[0, -5, 1.6], target=[0, 0, 0], up=[0, 0, 1])}
        d["light"] = {"type": "rectangle", "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 6}},
                      "to_world": T().look_at(origin=[-3, -2, 3.5], target=[0, 0, 0], up=[0, 0, 1]).scale(0.8)}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.12}}
        d["object"] = {"type": "sphere", "radius": 1.0, "bsdf": bsdf}
    elif name == "plane":
        d["sensor"] = {"type": "perspective", "fov": 40, "film": film, "sampler": sampler,
                       "to_world": T().look_at(origin=[0, -5, 1.6], target=[0, 0, 0], up=[0, 0, 1])}
        d["light"] = {"type": "point", "position": [-3, 3, 2.0], "intensity": {"type": "rgb", "value": 40}}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.03}}
        d["object"] = {"type": "rectangle", "to_world": T().scale(2.0), "bsdf": bsdf}
    else:
        raise ValueError(f"unknown scene {name!r}")
    return d


def btf_bsdf(path: Path, scene: str, plugin: dict | None = None) -> dict:
    tu, tv, _ = TILES[scene]
    return {"type": "btf", "filename": str(path), "to_uv": mi.ScalarTransform4f().scale([tu, tv, 1]),
            **(plugin or {})}


def bump_bsdf(height_exr: Path, albedo_exr: Path, scene: str) -> dict:
    tu, tv, world = TILES[scene]
    uv = mi.ScalarTransform4f().scale([tu, tv, 1])
    return {"type": "bumpmap", "scale": float(world),
            "arbitrary": {"type": "bitmap", "filename": str(height_exr), "raw": True, "to_uv": uv},
            "bsdf": {"type": "diffuse",
                     "reflectance": {"type": "bitmap", "filename": str(albedo_exr), "raw": True, "to_uv": uv}}}


def render_seed(scene: str, label: str) -> int:
    """The sampler seed of the render of method ``label`` in ``scene``: its own, from a hash of both.

    A method added to a table does not move the others' seeds.
    """
    return int.from_bytes(hashlib.sha1(f"{scene}/{label}".encode()).digest()[:4], "little")


def render_key(bsdf: dict, scene: str, width: int, spp: int, seed: int) -> str:
    """Checksum of what one render shows: the scene, the BSDF, the contents of the files it reads and the code.

    A render is reused only while this is unchanged, so a ground truth, BTF or map made again,
    or any change of the package's code, is never scored through an older picture of it.
    """
    from mitsuba_btf.runtime import code_version
    h = hashlib.sha1(json.dumps([scene, width, spp, seed, code_version()], sort_keys=True).encode())

    def walk(v):
        if isinstance(v, dict):
            for k in sorted(v):
                h.update(k.encode())
                walk(v[k])
        elif isinstance(v, str) and Path(v).is_dir():  # a BTF folder: its header and image log
            for name in ("btf.json", "index.jsonl"):
                h.update((Path(v) / name).read_bytes())
        elif isinstance(v, str) and Path(v).is_file():
            h.update(Path(v).read_bytes())
        else:
            h.update(str(v).encode())
    walk(bsdf)
    return h.hexdigest()


def check_seeds(scene: str, labels: list) -> None:
    """Refuse a table in which two methods would share a sampler seed."""
    seeds = [render_seed(scene, k) for k in labels]
    if len(set(seeds)) != len(seeds):
        raise RuntimeError(f"{scene}: methods share a render seed: {dict(zip(labels, seeds))}")


def render(d: dict, seed: int = 0) -> np.ndarray:
    scene = mi.load_dict(d)
    return np.array(mi.render(scene, seed=seed), dtype=np.float32)[..., :3]


def object_mask(name: str, width: int) -> np.ndarray:
    """Pixels fully covered by the object (unit shading normal after pixel filtering)."""
    d = scene_dict(name, {"type": "diffuse"}, width, 16, integrator={"type": "aov", "aovs": "n:sh_normal"})
    n = render(d)
    return np.linalg.norm(n, axis=2) > 0.98


# ----------------------------------------------------------------------------- chain
#: Side of the held-out materials' captures (pixels).
HELDOUT_SIZE = 128


def heldout_material(material: str) -> Material:
    """The held-out material the evaluation captures (and checks the ground truth's level against)."""
    return generate_heldout(material, HELDOUT_SIZE, seed=0)


def run_chain(work: Path, material: str, workers: int, until: str = "btf") -> Pipeline:
    """The chain as demo (built-in materials) or run (held-out ones) does it, up to the BTF."""
    if material in MATERIALS:
        cfg = PipelineConfig(material=material, demo=True, workers=workers)
        p = Pipeline(work / "run", cfg, progress=False)
    else:
        src = work / "capture"
        if not (src / "samples.json").is_file():
            capture(heldout_material(material), src, curet_conditions(), size=HELDOUT_SIZE, seed=0, spp=16,
                    progress=False)
        p = Pipeline(work / "run", PipelineConfig(workers=workers), source=src, progress=False)
    p.run(until=until)
    return p


def true_bsdf(material: str) -> tuple[dict, str]:
    m = generate(material, 8, 0) if material in MATERIALS else generate_heldout(material, 16, 0)
    return dict(m.bsdf), m.albedo_key


def true_albedo(work: Path, p: Pipeline) -> np.ndarray:
    """The albedo map the simulator captured the samples with (``truth/albedo.exr`` of the capture)."""
    for folder in (p.out / "samples", work / "capture"):
        if (folder / "truth").is_dir():
            return load_truth(folder)["albedo"]
    raise RuntimeError(f"{work}: no truth/ folder beside the samples")


def albedo_level(work: Path, p: Pipeline) -> np.ndarray:
    """Per channel: the true albedo's mean over the carried (recovered, synthesized) albedo's mean.

    The carried albedo is the recovery's *effective* Lambertian reflectance.  On a matte material
    it is the BSDF's own parameter (ratio ≈ 1); under a coat (``roughplastic`` and the glossy
    held-out materials) the coat's Fresnel transmission sits between the two, and a ground truth
    rendered with the effective value as the diffuse parameter is darker than the material
    (rough plastic: 8 % at the BTF's settings).  The ratio puts the true level back, keeping the
    carried map's pattern; :func:`level_check` measures what is left.
    """
    a = read_image(p.out / "heightsynth" / "albedo.exr").reshape(-1, 3).mean(0)
    return true_albedo(work, p).reshape(-1, 3).mean(0) / np.maximum(a, 1e-6)


def made_again(out: Path, make, why: str):
    """``make()``, which resumes ``out``; where ``out`` was begun from other inputs or options
    (the writer refuses to resume it), ``out`` is removed and made again, so that every figure
    shows what today's code gives (renders of it are redone through their :func:`render_key`)."""
    try:
        return make()
    except InputError as e:
        if "cannot resume" not in str(e):
            raise
        print(f"  {out.name}: {why}, redone ({e})")
        shutil.rmtree(out)
        return make()


def capture_again(m: Material, out: Path, settings, **kw) -> BTF:
    """``capture_btf`` resumed, or made again where ``out`` holds a capture of other inputs."""
    return made_again(out, lambda: capture_btf(m, out, settings, resume=True, **kw), "captured from other inputs")


def ground_truth(work: Path, p: Pipeline, material: str, seed: int) -> Path:
    from mitsuba_btf.io.settings import resolve_settings
    out = work / f"gt_seed{seed}.btf"
    settings = resolve_settings(p.btf_arguments()["settings"])  # the BTF's own settings
    h = read_image(p.out / "heightsynth" / "height.exr")
    a = read_image(p.out / "heightsynth" / "albedo.exr") * albedo_level(work, p)
    bsdf, key = true_bsdf(material)
    m = Material(material, h[..., 0] if h.ndim == 3 else h, np.clip(a, 0, 1), bsdf, key)
    btf = capture_again(m, out, settings, seed=seed, spp=GT_SPP)
    if btf.missing():
        raise RuntimeError(f"{out}: ground truth incomplete")
    return out


def true_material(work: Path, p: Pipeline, material: str) -> Material:
    """The material the samples were captured from (its own height field and albedo)."""
    if material in MATERIALS:
        cfg = p.cfg
        return generate(material, cfg.capture_size, cfg.seed)
    return heldout_material(material)


def grazing_mirror_settings(settings: np.ndarray, n: int = LEVEL_SETTINGS) -> np.ndarray:
    """Indices of up to ``n`` settings seen at view θ ≥ 60° with the light within 20° of the view's mirror.

    These settings make the grazing plane's lit wedge and the sphere's rim: on a glossy material
    their brightness is the relief's flat facets reflecting the light, which a recovered or
    synthesized relief need not have as often as the material's own relief.
    """
    from mitsuba_btf.directions import angles_to_vector
    S = np.asarray(settings, np.float64)
    v = angles_to_vector(S[:, 0], S[:, 1])
    lt = angles_to_vector(S[:, 2], S[:, 3])
    mirror = v * np.array([-1.0, -1.0, 1.0])
    off = np.degrees(np.arccos(np.clip(np.sum(mirror * lt, axis=-1), -1.0, 1.0)))
    idx = np.flatnonzero((S[:, 0] >= 60.0) & (off < 20.0))
    if len(idx) > n:
        idx = np.sort(np.random.default_rng(0).choice(idx, n, replace=False))
    return idx


def level_check(work: Path, p: Pipeline, material: str, gt: Path, n: int = LEVEL_SETTINGS) -> dict:
    """Median brightness ratios, per setting, of the ground truth and of the produced BTF to the true material.

    The true material (its own relief and albedo) is captured at ``n`` of the BTF's settings
    drawn at random, and at up to ``n`` grazing near-mirror ones (:func:`grazing_mirror_settings`);
    a ground truth of the same material on the synthesized relief must match its level (a
    statistically equal relief has the same mean shading), and so should a faithful BTF.
    """
    gtb = BTF.open(gt)
    ours = BTF.open(p.btf_path)
    material_ = true_material(work, p, material)
    draws = {"": np.sort(np.random.default_rng(0).choice(len(gtb.settings), min(n, len(gtb.settings)), replace=False)),
             "_grazing_mirror": grazing_mirror_settings(gtb.settings, n)}
    res = {"settings": int(len(draws[""])), "albedo_level": [round(float(v), 4) for v in albedo_level(work, p)]}
    for suffix, idx in draws.items():
        if not len(idx):
            res.update({f"gt{suffix}": None, f"default{suffix}": None})
            continue
        name = f"true_level{n}.btf" if not suffix else f"true{suffix}{n}.btf"
        truth = capture_again(material_, work / name, gtb.settings[idx], spp=GT_SPP)

        def ratio(b: BTF) -> float:
            r = [float(np.mean(b.image_at(int(i)))) / max(float(np.mean(truth.image_at(j))), 1e-9)
                 for j, i in enumerate(idx)]
            return round(float(np.median(r)), 4)
        res.update({f"gt{suffix}": ratio(gtb), f"default{suffix}": ratio(ours)})
    res["settings_grazing_mirror"] = int(len(draws["_grazing_mirror"]))
    return res


def material_copy(work: Path, p: Pipeline, material: str, gt: Path) -> Path:
    """The true material's own images at the BTF's settings, placed through the height synthesis' map.

    The capture simulator renders the material the samples were captured from (its own relief and
    albedo) at every setting of the BTF, as the samples were rendered; each synthesized texel then
    copies the pixel its coordinate map points at (:func:`mitsuba_btf.synthesis.coherent.gather`).
    This is what a copy of real pixels gives at best, with a sample at every setting and every
    block placed where the height synthesis put it.  Its distance to the ground truth (the true
    BSDF on the *synthesized* relief) is the part of a BTF's error that lies between the material's
    relief and the recovered and synthesized one, which no synthesis from the samples removes.
    """
    from mitsuba_btf.synthesis.coherent import gather
    from mitsuba_btf.synthesis.driver import _source_map
    gtb = BTF.open(gt)
    full = capture_again(true_material(work, p, material), work / "true_all.btf", gtb.settings, spp=GT_SPP)
    samples = load_sample_set(p.out / "samples")
    box = p.state["stages"]["samples"].get("crop")  # x, y, w, h of the captured images, pixels
    hs = p.out / "heightsynth"
    h = read_image(hs / "height.exr")
    src = _source_map(hs / "coords.exr", p.out / "recovered", samples, h.shape[:2])
    out = work / "material_copy.btf"
    meta = {"material": material, "source": "the true material's capture, placed by the coordinate map",
            "capture_sha1": full.header["meta"]["capture_sha1"], "isotropic": False,
            "coords_sha1": hashlib.sha1((hs / "coords.exr").read_bytes()).hexdigest()}

    x, y, w, hh = (int(v) for v in box) if box is not None else (0, 0, *full.shape[1::-1])

    def make() -> BTF:
        b = BTF.create(out, gtb.settings, src.shape[:2] + (3,), meta, resume=True,
                       must_match=("capture_sha1", "coords_sha1"))
        for i in b.missing():
            b.write(i, gather(full.image_at(i)[y:y + hh, x:x + w], src))
        return b
    made_again(out, make, "placed from another capture")
    return out


def fitted_principled(work: Path, p: Pipeline) -> dict:
    """The fitted ``principled`` baseline's maps, carried onto the synthesized height field (cached EXRs)."""
    out = work / "principled"
    files = {k: out / f"{k}.exr" for k in ("base_color", "roughness")}
    meta = out / "fit.json"
    if not meta.is_file():
        rec = p.out / "recovered"
        h = read_image(rec / "height.exr")
        maps = fit_principled(load_sample_set(p.out / "samples"), h[..., 0] if h.ndim == 3 else h,
                              read_image(rec / "albedo.exr"))
        # The height synthesis' coordinate map says which recovered texel each synthesized one copies:
        # the fitted maps travel with it, as the albedo does.
        c = np.rint(read_image(p.out / "heightsynth" / "coords.exr")[..., :2]).astype(int)
        out.mkdir(exist_ok=True)
        for k, f in files.items():
            m = maps[k]
            write_image(f, m[c[..., 0] % m.shape[0], c[..., 1] % m.shape[1]])
        meta.write_text(json.dumps({"specular": maps["specular"], "loss": maps["loss"]}))
    return {**files, **json.loads(meta.read_text())}


def variant_btf(work: Path, p: Pipeline, label: str, options: dict) -> Path:
    """The BTF of ``p``'s run with ``options`` changed (``{}`` and label "default": the run's own)."""
    out = p.btf_path if label == "default" else work / "variants" / f"{label}.btf"
    args = p.btf_arguments()
    args.update({k: v for k, v in options.items() if k != "plugin"})
    if args.get("method") == "coherent":
        args["coords"] = p.out / "heightsynth" / "coords.exr"
        args["recovered"] = p.out / "recovered"
    args["progress"] = False
    out.parent.mkdir(parents=True, exist_ok=True)
    made_again(out, lambda: synthesize_btf(out=out, **args), "made with other options")
    return out


# ----------------------------------------------------------------------------- scores
def reference_exposure(ref: np.ndarray, mask: np.ndarray) -> float:
    """The exposure that puts the reference render's 99th percentile over the object at 0.8."""
    return 0.8 / max(float(np.percentile(ref[mask].mean(-1), 99)), 1e-6)


def display(img: np.ndarray, exposure: float) -> np.ndarray:
    return np.clip(linear_to_srgb(np.clip(img * exposure, 0, 1)), 0, 1).astype(np.float32)


def psnr_masked(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> float:
    mse = float(np.mean((ref[mask] - img[mask]) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def flip_masked(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> float:
    import flip_evaluator as flip
    err, _, _ = flip.evaluate(np.ascontiguousarray(ref), np.ascontiguousarray(img), "LDR", applyMagma=False)
    err = np.asarray(err)
    err = err[..., 0] if err.ndim == 3 else err
    return float(err[mask].mean())


def scores_against(imgs: dict, ref: str, mask: np.ndarray) -> dict:
    """PSNR and FLIP of every render but ``ref`` against ``imgs[ref]``, on what a user sees.

    The renders are exposed by :func:`reference_exposure` of the reference.
    """
    exposure = reference_exposure(imgs[ref], mask)
    disp = {k: display(v, exposure) for k, v in imgs.items()}
    return {k: {"psnr": round(psnr_masked(disp[ref], v, mask), 2), "flip": round(flip_masked(disp[ref], v, mask), 4)}
            for k, v in disp.items() if k != ref}


# ----------------------------------------------------------------------------- figure
def label_image(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw
    im = Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8))
    dr = ImageDraw.Draw(im)
    dr.rectangle([0, 0, 7 * len(text) + 6, 14], fill=(0, 0, 0))
    dr.text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(im).astype(np.float32) / 255


def figure(rows: list[list[tuple[np.ndarray, str]]], path: Path) -> None:
    """A grid of labelled sRGB images (rows of equal-height tiles) as one PNG."""
    tiles = [np.concatenate([label_image(im, t) for im, t in r], 1) for r in rows]
    w = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 2), (0, w - t.shape[1]), (0, 0))) for t in tiles]
    write_png(path, np.concatenate(tiles, 0), linear=False)


# ----------------------------------------------------------------------------- main
def evaluate_material(out: Path, material: str, variants: dict, width: int, spp: int, workers: int,
                      masks: dict, prepare: bool = False) -> dict:
    work = out / material
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    p = run_chain(work, material, workers, until="heightsynth")
    t_chain = time.perf_counter() - t0
    gts = [ground_truth(work, p, material, s) for s in GT_SEEDS]
    t_gt = time.perf_counter() - t0 - t_chain
    if prepare:
        return {"chain_s": round(t_chain, 1), "gt_s": round(t_gt, 1), "scenes": {}}
    t0 = time.perf_counter()
    made_again(p.btf_path, lambda: p.run(until="btf"), "begun with other options")
    t_chain += time.perf_counter() - t0
    hs = p.out / "heightsynth"
    bump_h = work / "bump_height.exr"
    if not bump_h.is_file():
        write_image(bump_h, bump_height(read_image(hs / "height.exr")))
    fit = fitted_principled(work, p)
    copy = material_copy(work, p, material, gts[0])
    btfs = {"default": (variant_btf(work, p, "default", {}), {})}
    for label, opts in variants.items():
        btfs[label] = (variant_btf(work, p, label, opts), opts.get("plugin", {}))
    renders = work / "renders"
    renders.mkdir(exist_ok=True)
    res = {"chain_s": round(t_chain, 1), "gt_s": round(t_gt, 1), "scenes": {},
           "level": level_check(work, p, material, gts[0])}
    lv = res["level"]
    print(f"  {material}: brightness / true material's (median of {lv['settings']} settings): ground truth "
          f"{lv['gt']:.3f}, default {lv['default']:.3f} (ground-truth albedo x {lv['albedo_level']})", flush=True)
    if lv["gt_grazing_mirror"] is not None:
        print(f"  {material}: the same at {lv['settings_grazing_mirror']} grazing near-mirror settings: ground truth "
              f"{lv['gt_grazing_mirror']:.3f}, default {lv['default_grazing_mirror']:.3f}", flush=True)
    fig_rows = []
    for sc in SCENES:
        tu, tv, world = TILES[sc]
        bs = {"gt": btf_bsdf(gts[0], sc), "floor": btf_bsdf(gts[1], sc),
              "bump": bump_bsdf(bump_h, hs / "albedo.exr", sc),
              "principled": principled_bsdf(fit["base_color"], fit["roughness"], fit["specular"], bump_h,
                                            tu, tv, world)}
        bs["material"] = btf_bsdf(copy, sc)
        bs.update({k: btf_bsdf(path, sc, plug) for k, (path, plug) in btfs.items()})
        imgs = {}
        check_seeds(sc, list(bs))
        for k, b in bs.items():
            f = renders / f"{sc}_{k}.exr"
            seed = render_seed(sc, k)
            key = render_key(b, sc, width, spp, seed)
            stamp = f.with_suffix(".key")
            if not (f.is_file() and stamp.is_file() and stamp.read_text() == key):
                write_image(f, render(scene_dict(sc, b, width, spp), seed=seed))
                stamp.write_text(key)
            imgs[k] = read_image(f)
        mask = masks[sc]
        exposure = reference_exposure(imgs["gt"], mask)
        disp = {k: display(v, exposure) for k, v in imgs.items()}
        for k, v in disp.items():
            write_png(renders / f"{sc}_{k}.png", v, linear=False)
        scores = scores_against(imgs, "gt", mask)
        res["scenes"][sc] = scores
        res.setdefault("scenes_vs_material", {})[sc] = scores_against(imgs, "material", mask)
        fig_rows.append([(disp["gt"], f"{material} {sc}: ground truth"),
                         (disp["bump"], f"bump {scores['bump']['psnr']:.1f} dB"),
                         (disp["principled"], f"principled {scores['principled']['psnr']:.1f} dB"),
                         (disp["material"], f"material copy {scores['material']['psnr']:.1f} dB"),
                         *[(disp[k], f"{k} {scores[k]['psnr']:.1f} dB") for k in btfs]])
    figure(fig_rows, out / f"figure_{material}.png")
    return res


def targets_met(s: dict, label: str = "default") -> bool:
    o, b = s[label], s["bump"]
    return o["psnr"] >= b["psnr"] + 3.0 and o["psnr"] >= 32.0 and o["flip"] < b["flip"]


def print_table(results: dict, labels: list[str]) -> None:
    cols = ["floor", "bump", "principled", "material"] + labels
    print("\n| material | set | scene | " + " | ".join(f"{c} PSNR / FLIP" for c in cols) + " | targets (default) |")
    print("|" + " --- |" * (len(cols) + 4))
    for mat, r in results.items():
        for sc, s in r["scenes"].items():
            cells = " | ".join(f"{s[c]['psnr']:.2f} / {s[c]['flip']:.3f}" for c in cols)
            print(f"| {mat} | {'tune' if mat in TUNE else 'report'} | {sc} | {cells} | "
                  f"{'met' if targets_met(s) else 'MISSED'} |")


def print_material_table(results: dict, labels: list[str]) -> None:
    """The same renders scored against the material copy (:func:`material_copy`) instead of the ground truth."""
    cols = ["gt", "floor", "bump", "principled"] + labels
    print("\nAgainst the material copy (the true material's own images placed by the coordinate map):")
    print("| material | set | scene | " + " | ".join(f"{c} PSNR / FLIP" for c in cols) + " |")
    print("|" + " --- |" * (len(cols) + 3))
    for mat, r in results.items():
        for sc, s in r.get("scenes_vs_material", {}).items():
            cells = " | ".join(f"{s[c]['psnr']:.2f} / {s[c]['flip']:.3f}" for c in cols)
            print(f"| {mat} | {'tune' if mat in TUNE else 'report'} | {sc} | {cells} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="eval_scene_out")
    ap.add_argument("--materials", default="all", help="all, tune, report, or a comma-separated list")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variant", action="append", default=[], metavar="LABEL=JSON")
    ap.add_argument("--prepare", action="store_true",
                    help="only run the chain up to height synthesis and capture the ground truths (cached)")
    a = ap.parse_args(argv)
    known = tuple(MATERIALS) + HELDOUT
    mats = {"all": TUNE + REPORT, "tune": TUNE, "report": REPORT}.get(a.materials)
    if mats is None:
        mats = tuple(m.strip() for m in a.materials.split(",") if m.strip())
        bad = [m for m in mats if m not in known]
        if bad:
            print(f"eval_scene: --materials: unknown {', '.join(bad)} (choose from {', '.join(known)})",
                  file=sys.stderr)
            return 2
    variants = {}
    for v in a.variant:
        label, _, js = v.partition("=")
        try:
            variants[label] = json.loads(js)
        except ValueError as e:
            print(f"eval_scene: --variant {v!r}: not LABEL=JSON ({e})", file=sys.stderr)
            return 2
        if not label or label in ("default", "gt", "floor", "bump", "principled", "material") or not isinstance(variants[label], dict):
            print(f"eval_scene: --variant {v!r}: needs a new label and a JSON object", file=sys.stderr)
            return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"eval_scene: variant {mi.variant()}, {a.width} px wide, {a.spp} spp, materials {', '.join(mats)}")
    masks = {sc: object_mask(sc, a.width) for sc in SCENES}
    results = {}
    for m in mats:
        t = time.perf_counter()
        results[m] = evaluate_material(out, m, variants, a.width, a.spp, a.workers, masks, a.prepare)
        print(f"  {m}: {time.perf_counter() - t:.0f} s (chain {results[m]['chain_s']} s, "
              f"ground truth {results[m]['gt_s']} s)", flush=True)
    if a.prepare:
        return 0
    rj = out / "results.json"  # one file for all materials evaluated in this folder
    merged = json.loads(rj.read_text()) if rj.is_file() else {}
    merged.update(results)
    rj.write_text(json.dumps(merged, indent=1))
    print_table(results, ["default"] + list(variants))
    print_material_table(results, ["default"] + list(variants))
    met = sum(targets_met(s) for r in results.values() for s in r["scenes"].values())
    total = sum(len(r["scenes"]) for r in results.values())
    print(f"\ntargets met by the defaults: {met} of {total} (material, scene) pairs; figures: {out}/figure_*.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
