#!/usr/bin/env python
"""Scene fidelity against the material itself: BTFs and baselines in scenes, the true relief as the reference.

Protocol, per material
----------------------
1. **The chain as a user runs it.**  Built-in materials go through
   ``mitsuba-btf demo`` (:class:`mitsuba_btf.pipeline.Pipeline`, demo mode,
   all defaults); held-out materials (``scripts/heldout_materials.py``) are
   captured by the simulator under CUReT's 205 conditions and go through
   ``mitsuba-btf run`` with its defaults.
2. **The reference is the material itself**: its own height field as real
   geometry on the scene's object (:mod:`mitsuba_btf.render.displaced`), with
   its own albedo and its true BSDF.  No angular grid, no recovery and no
   synthesis stand between it and what the samples were captured from.
3. **Two layouts.**

   (a) *The samples' own layout.*  No height synthesis: the BTF is
       synthesized on the recovered height at the samples' layout (``synthesize``
       with its defaults and ``recovered=``).  The reference is the true relief
       at the same layout, pixel-aligned.  Rows beside it split the error:
       ``ours_true_relief`` is the same synthesis from the *true* height, albedo
       and normals (its distance to ``ours`` is the recovery's share),
       ``true_grid`` is the true material captured at the BTF's own settings
       and rendered through the plugin (the angular grid's share).
   (b) *A new, larger layout.*  The run's ``material.btf`` (height synthesis,
       then BTF synthesis).  The reference is the true relief and albedo placed
       through the height synthesis' coordinate map: every synthesized texel
       takes the true height and albedo of the texel it copies.

   A third table keeps the older diagnostic, *synthesis against its own
   guide*: the true BSDF on the synthesized relief, captured at the BTF's
   settings (what the templates approximate), as the reference of (b)'s renders.
4. **Baselines.**  ``bump``: Mitsuba ``bumpmap`` of the recovered (a) or
   synthesized (b) height around ``diffuse`` with the recovered albedo;
   ``oracle`` (a): ``bumpmap`` of the *true* height around the *true* BSDF and
   albedo, what a perfect SVBRDF without shadows or masking does;
   ``principled``: ``bumpmap`` around ``principled`` with base-colour and
   roughness maps and a specular value fitted to the samples by Mitsuba's
   differentiable evaluation with the recovered relief's visibility masks
   (``scripts/fit_svbrdf.py``), carried to (b) by the coordinate map.
5. **Seeds.**  Every render has its own sampler seed (:func:`render_seed`, from
   the method and the draw).  The reference is rendered at
   ``REF_SPP_FACTOR`` × the evaluation's spp; every method, and the reference
   object again (the *floor*: what noise alone costs), at the evaluation's spp
   with ``SEEDS`` seeds.  Each row is the mean over the seeds ± their standard
   deviation.  :func:`check_seeds` refuses a table in which two renders share
   a seed.
6. **Scores**, over the object's pixels (a normals AOV), on what a user sees:
   the renders are exposed so the reference's 99th percentile is 0.8, encoded
   to sRGB and clipped to [0, 1]; PSNR (peak 1) and mean FLIP
   (:mod:`mitsuba_btf.metrics`).
7. **Targets** (the defaults): layout (a): PSNR ≥ bump + 3 dB and ≥
   principled + 3 dB, FLIP below both, and within 3 dB of the oracle (or above
   it); layout (b): PSNR above bump and principled.

Tuning and report data
----------------------
The package's defaults were chosen on ``pebbles``, ``plaster`` and
``roughplastic`` (*tune*).  ``terrycloth``, ``glazed_tiles``,
``woven_ribbon`` and ``lacquered_cobbles`` were report materials of earlier
evaluations and have been looked at since (*seen*).  ``slate_shingles``,
``quilted_satin`` and ``enamel_studs`` (*fresh*) were written with this
evaluation, before any of its scores, and no default is chosen on them.

Results go to ``OUT/<code version>/``: the renders, ``results.json`` (keyed
on a hash of the package's and these scripts' sources, so a result is never
reused by other code) and ``figure_<material>.png``.  ``scripts/write_evaluation.py``
turns the JSON into ``docs/evaluation.md``.

Usage::

    .venv/bin/python scripts/eval_scene.py [--out eval_scene_out] [--materials all|tune|seen|fresh|a,b]
        [--width 256] [--spp 64] [--workers 2] [--json docs/data/scene.json]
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
from heldout_materials import FRESH, HELDOUT, generate_heldout  # noqa: E402
from mitsuba_btf.directions import curet_conditions  # noqa: E402
from mitsuba_btf.errors import InputError  # noqa: E402
from mitsuba_btf.io.btf import BTF  # noqa: E402
from mitsuba_btf.io.images import linear_to_srgb, read_image, write_image, write_png  # noqa: E402
from mitsuba_btf.io.samples import load_sample_set  # noqa: E402
from mitsuba_btf.materials import MATERIALS, Material, generate  # noqa: E402
from mitsuba_btf.metrics import flip, psnr  # noqa: E402
from mitsuba_btf.pipeline import Pipeline, PipelineConfig  # noqa: E402
from mitsuba_btf.render.capture import capture, capture_btf, load_truth  # noqa: E402
from mitsuba_btf.render.displaced import Surface, displaced_mesh  # noqa: E402
from mitsuba_btf.scene_assets import bump_height  # noqa: E402
from mitsuba_btf.synthesis import synthesize_btf  # noqa: E402

TUNE = ("pebbles", "plaster", "roughplastic")
SEEN = ("terrycloth",) + tuple(m for m in HELDOUT if m not in FRESH)
SETS = {"tune": TUNE, "seen": SEEN, "fresh": FRESH}
#: The scenes' objects, sized in texels: a patch of any size keeps the texel's world size.
SURFACES = {"cylinder": Surface("cylinder", 640, 256, 0.8), "plane": Surface("rectangle", 1024, 1024, 2.0)}
SCENES = tuple(SURFACES)
#: Seeds per method (and for the floor); the reference's spp is this factor times the evaluation's.
SEEDS = 3
REF_SPP_FACTOR = 8
#: Samples per pixel of the captures this evaluation makes (the run's own captures keep theirs).
CAPTURE_SPP = 16
#: Side of the held-out materials' captures (pixels).
HELDOUT_SIZE = 128


# ----------------------------------------------------------------------------- scenes
def scene_dict(name: str, obj, width: int, spp: int, integrator: dict | None = None) -> dict:
    """One evaluation scene with ``obj`` (a shape dict or an ``mi.Mesh``) as its only shape."""
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": width, "height": width * 3 // 4, "rfilter": {"type": "gaussian"}}
    sampler = {"type": "independent", "sample_count": spp}
    d = {"type": "scene", "integrator": integrator or {"type": "path", "max_depth": 4}, "object": obj}
    if name == "cylinder":
        d["sensor"] = {"type": "perspective", "fov": 34, "film": film, "sampler": sampler,
                       "to_world": T().look_at(origin=[0, -6.5, 0.6], target=[0, 0, 0], up=[0, 0, 1])}
        d["light"] = {"type": "point", "position": [4, -7, 1.5], "intensity": {"type": "rgb", "value": 120}}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.03}}
    elif name == "plane":
        d["sensor"] = {"type": "perspective", "fov": 40, "film": film, "sampler": sampler,
                       "to_world": T().look_at(origin=[0, -5, 1.6], target=[0, 0, 0], up=[0, 0, 1])}
        d["light"] = {"type": "point", "position": [-3, 3, 2.0], "intensity": {"type": "rgb", "value": 40}}
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 0.03}}
    else:
        raise ValueError(f"unknown scene {name!r}")
    return d


def texture(path, tiles) -> dict:
    """A raw, repeating bitmap of ``path`` on the object's uv scaled by ``tiles``."""
    return {"type": "bitmap", "filename": str(path), "raw": True, "wrap_mode": "repeat",
            "to_uv": mi.ScalarTransform4f().scale([tiles[0], tiles[1], 1])}


def patch_shape(spec: dict) -> tuple:
    """``(H, W)`` of the patch a method's spec tiles over the object."""
    if spec["kind"] == "btf":
        return tuple(BTF.open(spec["filename"]).shape[:2])
    return tuple(read_image(spec["height"] if "height" in spec else spec["bump"]).shape[:2])


def build_object(spec: dict, surf: Surface):
    """The scene object of a method's spec (a JSON-able dict naming its files) on ``surf``."""
    shape = patch_shape(spec)
    tiles = surf.tiles(shape)
    kind = spec["kind"]
    if kind == "btf":
        extra = {"interpolation": spec["interpolation"]} if "interpolation" in spec else {}
        return surf.shape_dict({"type": "btf", "filename": str(spec["filename"]), **extra,
                                "to_uv": mi.ScalarTransform4f().scale([tiles[0], tiles[1], 1])})
    if kind == "displaced":
        h = read_image(spec["height"])
        bsdf = {**spec["bsdf"], spec["albedo_key"]: texture(spec["albedo"], tiles)}
        return displaced_mesh(surf, h[..., 0] if h.ndim == 3 else h, bsdf)
    if kind == "bump":
        inner = ({**spec["bsdf"], spec["albedo_key"]: texture(spec["albedo"], tiles)} if spec.get("bsdf")
                 else {"type": "diffuse", "reflectance": texture(spec["albedo"], tiles)})
        return surf.shape_dict({"type": "bumpmap", "scale": float(surf.tile_world(shape)),
                                "arbitrary": texture(spec["bump"], tiles), "bsdf": inner})
    if kind == "principled":
        return surf.shape_dict(principled_bsdf(spec["base_color"], spec["roughness"], spec["specular"],
                                               spec["bump"], tiles[0], tiles[1], surf.tile_world(shape)))
    raise ValueError(f"unknown method kind {kind!r}")


def render_seed(scene: str, label: str) -> int:
    """The sampler seed of render ``label`` (a method and its draw) in ``scene``: its own, from a hash of both.

    A method added to a table does not move the others' seeds.
    """
    return int.from_bytes(hashlib.sha1(f"{scene}/{label}".encode()).digest()[:4], "little")


def render_key(spec: dict, scene: str, width: int, spp: int, seed: int) -> str:
    """Checksum of what one render shows: the scene, the method's spec, the contents of the files it reads and the code.

    A render is reused only while this is unchanged, so a BTF or map made again, or any change of
    the package's code, is never scored through an older picture of it.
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
    walk(spec)
    return h.hexdigest()


def table_renders(methods: dict, seeds: int = SEEDS) -> dict:
    """The renders of one table: ``{render label: (method, spp factor)}``.

    ``methods`` maps a method's name to its spec, whose ``id`` names the render (a spec shared
    by two tables keeps its renders).  The reference (method ``"reference"``) is rendered once at
    ``REF_SPP_FACTOR`` × spp; the floor (the reference's object again) and every method ``seeds``
    times at the evaluation's spp.
    """
    ref = methods["reference"]["id"]
    out = {f"{ref}/ref": ("reference", REF_SPP_FACTOR)}
    for k in range(seeds):
        out[f"{ref}/floor{k}"] = ("reference", 1)
        for m, spec in methods.items():
            if m != "reference":
                out[f"{spec['id']}/{k}"] = (m, 1)
    return out


def check_seeds(scene: str, labels) -> None:
    """Refuse a table in which two renders would share a sampler seed."""
    labels = list(labels)
    seeds = [render_seed(scene, k) for k in labels]
    if len(set(seeds)) != len(seeds):
        raise RuntimeError(f"{scene}: renders share a seed: {dict(zip(labels, seeds))}")


def render(d: dict, seed: int = 0) -> np.ndarray:
    scene = mi.load_dict(d)
    return np.array(mi.render(scene, seed=seed), dtype=np.float32)[..., :3]


def object_mask(name: str, width: int) -> np.ndarray:
    """Pixels fully covered by the object (unit shading normal after pixel filtering)."""
    d = scene_dict(name, SURFACES[name].shape_dict({"type": "diffuse"}), width, 16,
                   integrator={"type": "aov", "aovs": "n:sh_normal"})
    n = render(d)
    return np.linalg.norm(n, axis=2) > 0.98


# ----------------------------------------------------------------------------- chain
def heldout_material(material: str) -> Material:
    """The held-out material the evaluation captures."""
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
                    progress=False, workers=workers)
        p = Pipeline(work / "run", PipelineConfig(workers=workers), source=src, progress=False)
    p.run(until=until)
    return p


def true_bsdf(material: str) -> tuple[dict, str]:
    m = generate(material, 8, 0) if material in MATERIALS else generate_heldout(material, 16, 0)
    return dict(m.bsdf), m.albedo_key


def truth_folder(work: Path, p: Pipeline) -> Path:
    """The capture's ``truth/`` folder: the height, albedo and normals the samples were rendered from."""
    for folder in (p.out / "samples", work / "capture"):
        if (folder / "truth").is_dir():
            return folder
    raise RuntimeError(f"{work}: no truth/ folder beside the samples")


def write_maps(folder: Path, **maps) -> dict:
    """Write arrays as ``folder/NAME.exr`` (once) and return their paths as strings."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for k, a in maps.items():
        f = folder / f"{k}.exr"
        if not f.is_file():
            write_image(f, np.asarray(a, np.float32))
        out[k] = str(f)
    return out


def made_again(out: Path, make, why: str):
    """``make()``, which resumes ``out``; where ``out`` was begun from other inputs or options
    (the writer refuses to resume it), ``out`` is removed and made again."""
    try:
        return make()
    except InputError as e:
        if "cannot resume" not in str(e):
            raise
        print(f"  {out.name}: {why}, redone ({e})")
        shutil.rmtree(out)
        return make()


def synthesized(out: Path, p: Pipeline, workers: int, **changes) -> str:
    """A BTF synthesized with the run's arguments, ``changes`` applied (``None`` removes one)."""
    args = p.btf_arguments()
    args.update(changes)
    args = {k: v for k, v in args.items() if v is not None}
    args.update(progress=False, workers=workers)
    made_again(out, lambda: synthesize_btf(out=out, **args), "made with other inputs")
    return str(out)


def captured(out: Path, m: Material, settings, workers: int) -> str:
    """The capture simulator's BTF of ``m`` at ``settings`` (resumed, or made again from other inputs)."""
    made_again(out, lambda: capture_btf(m, out, settings, spp=CAPTURE_SPP, resume=True, workers=workers),
               "captured from other inputs")
    return str(out)


def fitted(work: Path, p: Pipeline, rec_h: np.ndarray, rec_a: np.ndarray) -> dict:
    """The fitted ``principled`` maps on the recovered grid (masked fit), and their specular value."""
    out = work / "principled_a"
    meta = out / "fit.json"
    if not meta.is_file():
        maps = fit_principled(load_sample_set(p.out / "samples"), rec_h, rec_a)
        write_maps(out, base_color=maps["base_color"], roughness=maps["roughness"])
        meta.write_text(json.dumps({k: maps[k] for k in ("specular", "loss", "heldout", "heldout_rel_rmse")}))
    return {"base_color": str(out / "base_color.exr"), "roughness": str(out / "roughness.exr"),
            "specular": json.loads(meta.read_text())["specular"]}


def albedo_level(true_a: np.ndarray, carried: np.ndarray) -> np.ndarray:
    """Per channel: the true albedo's mean over the carried (recovered, synthesized) albedo's mean.

    Under a coat the recovered albedo is an effective Lambertian reflectance below the BSDF's
    diffuse parameter; the guide reference puts the true level back, keeping the carried pattern.
    """
    return true_a.reshape(-1, 3).mean(0) / np.maximum(carried.reshape(-1, 3).mean(0), 1e-6)


def gather(a: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """``a`` read through a coordinate map ``(h, w, 2)`` of (row, col) on ``a``'s grid (wrapping)."""
    c = np.rint(coords[..., :2]).astype(int)
    return a[c[..., 0] % a.shape[0], c[..., 1] % a.shape[1]]


def prepare_material(out: Path, material: str, workers: int) -> tuple[dict, dict]:
    """Run the chain and make every method's inputs: ``({table: {method: spec}}, timings)``."""
    work = out / material
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    p = run_chain(work, material, workers)
    times = {"chain_s": time.perf_counter() - t0}
    rec, hs = p.out / "recovered", p.out / "heightsynth"
    truth = load_truth(truth_folder(work, p))
    th, ta = truth["height"], truth["albedo"]
    th = th[..., 0] if th.ndim == 3 else th
    rec_h = read_image(rec / "height.exr")
    rec_h = rec_h[..., 0] if rec_h.ndim == 3 else rec_h
    if rec_h.shape != th.shape:
        raise RuntimeError(f"{material}: the recovery's grid {rec_h.shape} is not the capture's {th.shape}")
    bsdf, key = true_bsdf(material)
    settings = BTF.open(p.btf_path).settings
    t0 = time.perf_counter()
    # (a) the samples' own layout.
    ta_files = write_maps(work / "truth_a", height=th, albedo=np.clip(ta, 0, 1), bump=bump_height(th))
    true_rec = work / "true_relief"
    write_maps(true_rec, height=th, albedo=np.clip(ta, 0, 1), normals=truth["normals"])
    shutil.copy(rec / "recover.json", true_rec / "recover.json")
    own = {"height": rec / "height.exr", "coords": None, "recovered": rec, "albedo": rec / "albedo.exr",
           "height_source": None}
    a_ours = synthesized(work / "a_ours.btf", p, workers, **own)
    a_true = synthesized(work / "a_true_relief.btf", p, workers, **{**own, "height": true_rec / "height.exr",
                                                                   "albedo": true_rec / "albedo.exr",
                                                                   "recovered": true_rec})
    truth_m = Material(material, th.astype(np.float32), np.clip(ta, 0, 1).astype(np.float32), bsdf, key)
    a_grid = captured(work / "a_true_grid.btf", truth_m, settings, workers)
    rec_a = read_image(rec / "albedo.exr")
    a_bump = write_maps(work / "bump_a", bump=bump_height(rec_h))["bump"]
    fit = fitted(work, p, rec_h, rec_a)
    times["layout_a_s"] = time.perf_counter() - t0
    # (b) a new layout: the run's own BTF; the truth placed through the coordinate map.
    t0 = time.perf_counter()
    coords = read_image(hs / "coords.exr")
    syn_h = read_image(hs / "height.exr")
    syn_h = syn_h[..., 0] if syn_h.ndim == 3 else syn_h
    syn_a = read_image(hs / "albedo.exr")
    tb_files = write_maps(work / "truth_b", height=gather(th, coords), albedo=np.clip(gather(ta, coords), 0, 1))
    b_bump = write_maps(work / "bump_b", bump=bump_height(syn_h))["bump"]
    fit_b = write_maps(work / "principled_b", base_color=gather(read_image(fit["base_color"]), coords),
                       roughness=gather(read_image(fit["roughness"]), coords))
    # The guide: the true BSDF on the synthesized relief with the carried albedo at the true level.
    guide_m = Material(material, syn_h.astype(np.float32),
                       np.clip(syn_a * albedo_level(ta, syn_a), 0, 1).astype(np.float32), bsdf, key)
    guide = captured(work / "guide_gt.btf", guide_m, settings, workers)
    times["layout_b_s"] = time.perf_counter() - t0
    displaced = lambda f: {"kind": "displaced", "height": f["height"], "albedo": f["albedo"],  # noqa: E731
                           "bsdf": bsdf, "albedo_key": key}
    tables = {
        "a": {"reference": displaced(ta_files),
              "ours": {"kind": "btf", "filename": a_ours},
              "ours_true_relief": {"kind": "btf", "filename": a_true},
              "true_grid": {"kind": "btf", "filename": a_grid},
              "bump": {"kind": "bump", "bump": a_bump, "albedo": str(rec / "albedo.exr")},
              "oracle": {"kind": "bump", "bump": ta_files["bump"], "albedo": ta_files["albedo"], "bsdf": bsdf,
                         "albedo_key": key},
              "principled": {"kind": "principled", "bump": a_bump, **fit}},
        "b": {"reference": displaced(tb_files),
              "ours": {"kind": "btf", "filename": str(p.btf_path)},
              "bump": {"kind": "bump", "bump": b_bump, "albedo": str(hs / "albedo.exr")},
              "principled": {"kind": "principled", "bump": b_bump, "specular": fit["specular"], **fit_b}},
    }
    for t, methods in tables.items():
        for m, spec in methods.items():
            spec["id"] = f"{t}/{m}"
    tables["guide"] = {"reference": {"kind": "btf", "filename": guide, "id": "guide/gt"},
                       "ours": tables["b"]["ours"], "bump": tables["b"]["bump"]}
    return tables, {k: round(v, 1) for k, v in times.items()}


# ----------------------------------------------------------------------------- scores
def reference_exposure(ref: np.ndarray, mask: np.ndarray) -> float:
    """The exposure that puts the reference render's 99th percentile over the object at 0.8."""
    return 0.8 / max(float(np.percentile(ref[mask].mean(-1), 99)), 1e-6)


def display(img: np.ndarray, exposure: float) -> np.ndarray:
    return np.clip(linear_to_srgb(np.clip(img * exposure, 0, 1)), 0, 1).astype(np.float32)


def render_table(folder: Path, scene: str, methods: dict, width: int, spp: int) -> dict:
    """Every render of one table in one scene (cached by :func:`render_key`): ``{label: image}``."""
    plan = table_renders(methods)
    check_seeds(scene, plan)
    folder.mkdir(parents=True, exist_ok=True)
    surf = SURFACES[scene]
    imgs = {}
    for label, (m, factor) in plan.items():
        spec = methods[m]
        seed, n = render_seed(scene, label), spp * factor
        key = render_key(spec, scene, width, n, seed)
        f = folder / f"{scene}_{label.replace('/', '_')}.exr"
        stamp = f.with_suffix(".key")
        if not (f.is_file() and stamp.is_file() and stamp.read_text() == key):
            write_image(f, render(scene_dict(scene, build_object(spec, surf), width, n), seed=seed))
            stamp.write_text(key)
        imgs[label] = read_image(f)[..., :3]
    return imgs


def score_table(imgs: dict, methods: dict, mask: np.ndarray) -> tuple[dict, dict]:
    """Per method (and ``floor``): PSNR and FLIP of each seed's render against the reference.

    Returns the scores and the display images of draw 0 (for the figure).
    """
    ref = methods["reference"]["id"]
    exposure = reference_exposure(imgs[f"{ref}/ref"], mask)
    ref_d = display(imgs[f"{ref}/ref"], exposure)
    scores, shown = {}, {"reference": ref_d}
    for m, spec in methods.items():
        stem = f"{ref}/floor" if m == "reference" else f"{spec['id']}/"
        name = "floor" if m == "reference" else m
        disp = [display(imgs[f"{stem}{k}"], exposure) for k in range(SEEDS)]
        scores[name] = {"psnr": [round(psnr(ref_d, d, 1.0, mask), 3) for d in disp],
                        "flip": [round(flip(ref_d, d, mask), 4) for d in disp]}
        shown[name] = disp[0]
    return scores, shown


def mean_std(v) -> tuple[float, float]:
    return float(np.mean(v)), float(np.std(v))


def targets(table: str, s: dict) -> dict:
    """Which of the targets a scene's row meets (the defaults, ``ours``)."""
    m = {k: mean_std(v["psnr"])[0] for k, v in s.items()}
    f = {k: mean_std(v["flip"])[0] for k, v in s.items()}
    if table == "a":
        return {"bump+3dB": m["ours"] >= m["bump"] + 3, "principled+3dB": m["ours"] >= m["principled"] + 3,
                "flip": f["ours"] < min(f["bump"], f["principled"]), "oracle-3dB": m["ours"] >= m["oracle"] - 3}
    if table == "b":
        return {"above bump": m["ours"] > m["bump"], "above principled": m["ours"] > m["principled"]}
    return {}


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
FIGURE_METHODS = {"a": ("ours", "bump", "principled", "oracle"), "b": ("ours", "bump", "principled")}


def evaluate_material(out: Path, material: str, width: int, spp: int, workers: int, masks: dict) -> dict:
    tables, times = prepare_material(out, material, workers)
    t0 = time.perf_counter()
    fit = json.loads((out / material / "principled_a" / "fit.json").read_text())
    res = {"set": next(k for k, v in SETS.items() if material in v), "times": times, "tables": {},
           "principled_fit": {k: fit.get(k) for k in ("specular", "heldout_rel_rmse")}}
    rows = []
    for sc in SCENES:
        for t, methods in tables.items():
            imgs = render_table(out / material / "renders", sc, methods, width, spp)
            scores, shown = score_table(imgs, methods, masks[sc])
            res["tables"].setdefault(t, {})[sc] = scores
            if t in FIGURE_METHODS:
                rows.append([(shown["reference"], f"{material} {sc} ({t}): true material")]
                            + [(shown[m], f"{m} {mean_std(scores[m]['psnr'])[0]:.1f} dB") for m in FIGURE_METHODS[t]])
    figure(rows, out / f"figure_{material}.png")
    res["times"]["renders_s"] = round(time.perf_counter() - t0, 1)
    return res


TABLE_TITLES = {"a": "Layout (a): the samples' own layout, against the true material",
                "b": "Layout (b): a new layout (height synthesis), against the true material placed by its map",
                "guide": "Diagnostic: synthesis against its own guide (the true BSDF on the synthesized relief)"}


def format_tables(results: dict) -> str:
    """The tables of a results dict as markdown (PSNR mean ± std over seeds / mean FLIP)."""
    lines = []
    for t, title in TABLE_TITLES.items():
        cols = None
        for mat, r in results.items():
            for sc, s in r["tables"].get(t, {}).items():
                if cols is None:
                    cols = list(s)
                    lines += ["", f"{title}.  PSNR dB (mean ± std over {SEEDS} seeds) / FLIP", "",
                              "| material | set | scene | " + " | ".join(cols) + (" | targets |" if t != "guide" else " |"),
                              "|" + " --- |" * (len(cols) + 3 + (t != "guide"))]
                cells = []
                for c in cols:
                    mp, sp = mean_std(s[c]["psnr"])
                    cells.append(f"{mp:.2f} ± {sp:.2f} / {mean_std(s[c]['flip'])[0]:.3f}")
                tg = targets(t, s)
                tail = f" | {', '.join(k + (' met' if v else ' MISSED') for k, v in tg.items())} |" if tg else " |"
                lines.append(f"| {mat} | {r['set']} | {sc} | " + " | ".join(cells) + tail)
    return "\n".join(lines)


def add_run_arguments(ap: argparse.ArgumentParser, width: int, spp: int, json_example: str) -> None:
    """The render and output arguments this script shares with ``scripts/eval_grid.py``."""
    ap.add_argument("--width", type=int, default=width)
    ap.add_argument("--spp", type=int, default=spp)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help=f"also write the results here (e.g. {json_example})")


def run_argument_problems(a: argparse.Namespace) -> list[str]:
    """What is wrong with ``--materials`` and the :func:`add_run_arguments` of ``a``, one line each.

    ``--materials`` is ``all``, a set name (:data:`SETS`) or a comma-separated list; on success
    ``a.materials`` becomes the tuple of names.
    """
    known = TUNE + SEEN + FRESH
    mats = known if a.materials == "all" else SETS.get(a.materials)
    if mats is None:
        mats = tuple(m.strip() for m in a.materials.split(",") if m.strip())
        bad = [m for m in mats if m not in known]
        if bad or not mats:
            return [f"--materials: unknown {', '.join(bad) or '(none)'} (choose from {', '.join(known)})"]
    a.materials = mats
    return [f"--{n} must be at least 1, got {getattr(a, n)}" for n in ("width", "spp", "workers") if getattr(a, n) < 1]


def main(argv=None) -> int:
    from mitsuba_btf.runtime import code_version
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="eval_scene_out")
    ap.add_argument("--materials", default="all", help="all, tune, seen, fresh, or a comma-separated list")
    add_run_arguments(ap, 256, 64, "docs/data/scene.json")
    a = ap.parse_args(argv)
    problems = run_argument_problems(a)
    if problems:
        print(f"eval_scene: {problems[0]}", file=sys.stderr)
        return 2
    mats = a.materials
    version = code_version(extra=[__file__, Path(__file__).with_name("fit_svbrdf.py"),
                                  Path(__file__).with_name("heldout_materials.py")])
    out = Path(a.out) / version[:12]
    out.mkdir(parents=True, exist_ok=True)
    print(f"eval_scene: variant {mi.variant()}, {a.width} px wide, {a.spp} spp ({a.spp * REF_SPP_FACTOR} for the "
          f"reference), {SEEDS} seeds, materials {', '.join(mats)}; results in {out}", flush=True)
    masks = {sc: object_mask(sc, a.width) for sc in SCENES}
    rj = out / "results.json"
    doc = json.loads(rj.read_text()) if rj.is_file() else {}
    if doc.get("setup") != {"width": a.width, "spp": a.spp, "seeds": SEEDS, "ref_spp": a.spp * REF_SPP_FACTOR}:
        doc = {"code_version": version, "variant": mi.variant(),
               "setup": {"width": a.width, "spp": a.spp, "seeds": SEEDS, "ref_spp": a.spp * REF_SPP_FACTOR},
               "materials": {}}
    for m in mats:
        t = time.perf_counter()
        doc["materials"][m] = evaluate_material(out, m, a.width, a.spp, a.workers, masks)
        rj.write_text(json.dumps(doc, indent=1))  # after each material: an interrupted run keeps what it did
        print(f"  {m}: {time.perf_counter() - t:.0f} s {doc['materials'][m]['times']}", flush=True)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(doc, indent=1))
    print(format_tables({m: doc["materials"][m] for m in mats}))
    print(f"\nfigures: {out}/figure_*.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
