"""Geometry recovery from a sample set (paper Sec. 4): choose images, register, fit, write.

``recover`` takes a :class:`~mitsuba_btf.io.samples.SampleSet` (or its
folder) and returns a :class:`RecoveryResult`; ``recover_to_folder`` also
writes it::

    OUT/height.exr      float32 (H, W), pixel-spacing units, mean 0 (over the mask)
    OUT/albedo.exr      reflectance ρ (gray, or RGB for colour input), see below
    OUT/normals.exr     (H, W, 3) x, y, z in the material frame
    OUT/weights_K.png   α of image K (the set's index): white = normal pixel,
                        dark = shadow/highlight outlier, black = no data
    OUT/recover.json    images used, settings, method, parameters, energies, time

Albedo scale: the model is ``I = (ρ / π) · max(n · L, 0)`` for radiance
images under a unit-irradiance light (the convention of
:mod:`mitsuba_btf.render`), so the fitted intensity scale is multiplied by π
and ``albedo.exr`` is the reflectance ρ.  For photographs of unknown light
power it is ρ up to one global factor.  Colour albedo: the gray fit's ρ times
each channel's ratio to gray, averaged over the normal pixels of the images.

Gloss (``gloss="auto"``, ``hfs`` only): a Lambertian fit of a glossy
material explains its highlights by tilting the normals toward the light
(rough plastic: slopes ~25 % too steep).  Recovery therefore fits twice,
Lambertian and with one global glossy lobe (:mod:`.hfs`), and keeps the
model that better predicts *held-out* images of the set: the next
:data:`HELDOUT` lowest-cost candidates of the automatic choice, which
neither fit saw.  The lobe is kept only where it lowers their error by
:data:`GLOSS_MIN_GAIN` (:func:`keeps_lobe`): one that only absorbs the
fitted images' misfit (matte materials) does not.  Where the glossy fit
has locked in (:func:`locked_in`: its held-out error a multiple of the
Lambertian one's), the lobe is fitted again with :data:`MILD_OUTLIER_WEIGHT`,
and that fit replaces the first where it predicts the held-out images clearly
better (the same margin): a lobe that starts wrong can make the robust
weights discard the very pixels that would correct it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.images import to_gray, write_image, write_png
from ..io.samples import SAMPLES_JSON, SampleSet, load_sample_set
from .methods import METHODS, HFSParams, fit, prediction_error
from .registration import rectify_and_register
from .select import check_images, image_stats, lights_of, pick_images, rank_images
from .weights import NORMAL

__all__ = ["RecoveryResult", "recover", "recover_to_folder", "choose_images", "working_shape", "HELDOUT",
           "GLOSS_MIN_GAIN", "MILD_OUTLIER_WEIGHT", "LOCKED_IN_RATIO", "keeps_lobe", "locked_in"]

#: The automatic choice takes half the set's images, at least :data:`AUTO_IMAGES_MIN` (the paper's
#: four) and at most :data:`AUTO_IMAGES_MAX`.  Four lights determine a normal and an albedo, but
#: the lights the choice finds among a set's near-frontal, unshadowed images share few azimuths,
#: so four leave the normals' tilt poorly conditioned and its drift integrates into a tilted,
#: too tall relief; more lights condition every direction and average out the pixels one light
#: shadows.  The other half stays out: it decides ``gloss="auto"`` and checks the fit.
#: Chosen on the tuning materials.
AUTO_IMAGES_MIN = 4
AUTO_IMAGES_MAX = 16
#: Held-out images that decide ``gloss="auto"`` (the automatic choice's other candidates).
HELDOUT = 16

#: Outlier weight α of the second glossy fit of ``gloss="auto"``.  A lobe that starts wrong can make
#: the robust weights (α = 0.02 by default) discard the pixels that would correct it, and the fit
#: locks in: on stepped terraces half the pixels became outliers and the lobe came out 30 times too
#: high.  With α = 0.5 those pixels still pull; the held-out images choose between the two fits
#: (:func:`keeps_lobe`'s margin).
MILD_OUTLIER_WEIGHT = 0.5

#: The share by which the glossy lobe must lower the held-out prediction error to be kept.  A lobe
#: that describes the material lowers it by much more (rough plastic: 15-20 %); the lobes a matte
#: surface's misfit grows lower it by small amounts or raise it (plaster at most 1.5 %, often with
#: narrow lobes at the width's lower bound; pebbles -3 to +8 %), and they flatten the relief.
#: Chosen on the tuning materials.
GLOSS_MIN_GAIN = 0.05

#: How many times the Lambertian fit's held-out error the usual glossy fit's must be for it to count
#: as locked in (:func:`locked_in`), and the mild-weight fit to be tried.  On the tuning sets the two
#: that locked in predicted the held-out images 450× (stepped terraces) and 2.2× (woven fabric) worse
#: than the Lambertian fit; every other one at most 1.13× worse.  The third fit costs a second fit's
#: time, so it is not run where it cannot help.
LOCKED_IN_RATIO = 1.5


def locked_in(heldout_mse_lambert: float, heldout_mse_gloss: float) -> bool:
    """Whether the usual glossy fit has locked in: its held-out error over :data:`LOCKED_IN_RATIO` × Lambert's.

    Only then does ``gloss="auto"`` fit the lobe again at :data:`MILD_OUTLIER_WEIGHT`.
    """
    return bool(heldout_mse_gloss > LOCKED_IN_RATIO * heldout_mse_lambert)


def keeps_lobe(heldout_mse_lambert: float, heldout_mse_gloss: float) -> bool:
    """Whether ``gloss="auto"`` keeps the glossy fit: its held-out error is :data:`GLOSS_MIN_GAIN` lower.

    The same margin decides between the two glossy fits (:data:`MILD_OUTLIER_WEIGHT`): the mild
    weights' fit replaces the usual one only where its held-out error is that much lower.
    """
    return bool(heldout_mse_gloss < (1.0 - GLOSS_MIN_GAIN) * heldout_mse_lambert)


@dataclass
class RecoveryResult:
    """Recovered geometry on the working grid.

    Attributes
    ----------
    height : ndarray ``(H, W)`` float32
        Pixel-spacing units, mean 0 over ``mask``.
    albedo : ndarray ``(H, W)`` or ``(H, W, 3)`` float32
        Reflectance ρ (see the module doc).
    normals : ndarray ``(H, W, 3)`` float32
        Material frame.
    weights : ndarray ``(K, H, W)`` float32
        α_k(i, j) of each used image.
    labels : ndarray ``(K, H, W)`` uint8
        0 normal, 1 shadow, 2 highlight.
    mask : ndarray ``(H, W)`` bool
        Pixels with data.
    info : dict
        ``images`` (indices), ``files``, ``settings``, ``method``, ``time_s``,
        ``energies``, ``params``, ``shifts``, ``size`` (``[width, height]`` of the working grid,
        pixels), ``crop`` (``[x, y, w, h]`` of the rectified images), ``scale``.
    """

    height: np.ndarray
    albedo: np.ndarray
    normals: np.ndarray
    weights: np.ndarray
    labels: np.ndarray
    mask: np.ndarray
    info: dict = field(default_factory=dict)


def _gray_stack(imgs) -> np.ndarray:
    return np.stack([to_gray(i) for i in imgs]).astype(np.float64)


def auto_image_count(n_images: int) -> int:
    """How many images ``images="auto"`` takes from a set of ``n_images`` (see :data:`AUTO_IMAGES_MIN`)."""
    return int(min(AUTO_IMAGES_MAX, max(AUTO_IMAGES_MIN, n_images // 2)))


def choose_images(sample_set: SampleSet, images="auto", n: int | None = None) -> list[int]:
    """Resolve ``images`` (``"auto"``, ``"all"`` or a list of indices) to validated indices.

    ``"auto"`` is :func:`mitsuba_btf.recovery.select.pick_images` of ``n``
    images (default :func:`auto_image_count` of the set's size) over the
    whole set.  Raises :class:`InputError` for out-of-range or repeated
    indices and for sets with fewer than 3 images.
    """
    where = sample_set.root / SAMPLES_JSON
    N = len(sample_set)
    if N < 3:
        raise InputError(where, f"recovery needs at least 3 images, the set has {N}")
    if isinstance(images, str):
        if images == "all":
            return list(range(N))
        if images != "auto":
            raise InputError(None, f"images must be 'auto', 'all' or a list of indices, got {images!r}")
        return pick_images(sample_set.settings, _set_stats(sample_set), n=auto_image_count(N) if n is None else n,
                           where=where)
    idx = [int(i) for i in images]
    bad = [i for i in idx if not 0 <= i < N]
    if bad:
        raise InputError(where, f"image indices {bad} out of range 0..{N - 1}")
    if len(set(idx)) != len(idx):
        raise InputError(where, f"image indices {idx} repeat")
    if len(idx) < 3:
        raise InputError(where, f"recovery needs at least 3 images, got {len(idx)} ({idx})")
    return idx


def _set_stats(sample_set: SampleSet):
    """:func:`image_stats` of every image of a set (all must have one size)."""
    L = lights_of(sample_set.settings)
    m = sample_set.mask() if sample_set.rectified else None
    grays = [to_gray(sample_set.image(i)) for i in range(len(sample_set))]
    for i, g in enumerate(grays):
        if g.shape != grays[0].shape:
            raise InputError(sample_set.files[i], f"size {g.shape[1]}x{g.shape[0]} differs from "
                             f"{grays[0].shape[1]}x{grays[0].shape[0]} of {sample_set.files[0].name}")
    return image_stats(grays, L, m)


def _crop_and_resize(stack: list, valid: np.ndarray, crop, size):
    H, W = valid.shape
    if crop is not None:
        x, y, w, h = (int(v) for v in crop)
        if w < 8 or h < 8 or x < 0 or y < 0 or x + w > W or y + h > H:
            raise InputError(None, f"crop {x},{y},{w},{h} must be at least 8x8 and inside the {W}x{H} images")
        stack = [im[y:y + h, x:x + w] for im in stack]
        valid = valid[y:y + h, x:x + w]
    if size is not None:
        size = int(size)
        if size < 8:
            raise InputError(None, f"must be at least 8 pixels, got {size}", param="size")
        from skimage.transform import resize
        h, w = valid.shape
        f = size / max(h, w)  # the longer side becomes `size`; a square region becomes size × size
        shape = (max(8, round(h * f)), max(8, round(w * f)))
        stack = [resize(im, shape + im.shape[2:], order=1, anti_aliasing=f < 1, preserve_range=True)
                 .astype(np.float32) for im in stack]
        valid = resize(valid.astype(np.float32), shape, order=1, anti_aliasing=False) > 0.999
    return stack, valid


def recover(samples, images="auto", method: str = "hfs", size: int | None = None, crop=None,
            params: HFSParams | None = None, gloss="auto") -> RecoveryResult:
    """Recover a height field, albedo and normals from a sample set.

    Parameters
    ----------
    samples : SampleSet or path-like
        A loaded set or its folder.
    images : ``"auto"`` | ``"all"`` | sequence of int
        Which images: the automatic choice (:func:`auto_image_count`: half the set, 4 to 16), all,
        or indices.
    method : str
        ``"hfs"`` (paper), ``"hfs-basic"`` (original Leclerc–Bobick) or
        ``"ps"`` (Woodham + integration) or ``"ps-robust"`` (the same, a shadowed or
        highlighted image left out per pixel); see :mod:`mitsuba_btf.recovery.methods`.
    size : int, optional
        Resample the working region so that its longer side has this many
        pixels (heights are then in units of the new pixel spacing).
    crop : sequence of 4 int, optional
        ``x, y, w, h`` of the rectified images, pixels (before ``size``).
    params : HFSParams, optional
    gloss : ``"auto"`` | bool
        ``hfs`` only: fit a glossy lobe with the heights (True), not (False),
        or keep whichever model predicts the held-out images better (module doc).
        Overrides ``params.gloss``.

    Returns
    -------
    RecoveryResult

    Raises
    ------
    InputError
        Unreadable set, fewer than 3 usable images, an almost entirely
        shadowed image, nearly coplanar lights, bad crop/size/method.
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise InputError(None, f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    s = samples if isinstance(samples, SampleSet) else load_sample_set(samples)
    where = s.root / SAMPLES_JSON
    idx = choose_images(s, images)
    reg = rectify_and_register(s, idx)
    imgs, valid = _crop_and_resize(reg.images, reg.valid, crop, size)
    if not valid.any():
        raise InputError(where, "no pixel is covered by all chosen images (check the mask and crop)")
    I = _gray_stack(imgs)
    L = lights_of(s.settings[idx])
    check_images(idx, s.files, s.settings, image_stats(list(I), L, valid, max_side=max(I.shape[1:])), where)
    scale = float(np.percentile(I[:, valid], 99.0))
    if not scale > 0:
        raise InputError(where, f"images {idx} are black inside the mask")
    params = params or HFSParams()
    if gloss not in ("auto", True, False):
        raise InputError(None, f"must be 'auto', True or False, got {gloss!r}", param="gloss")
    views = s.settings[idx, :2]
    gloss_info = None
    if method != "hfs" or gloss is False:
        f = fit(I / scale, L, valid, method, replace(params, gloss=False), views=views)
    elif gloss is True:
        f = fit(I / scale, L, valid, method, replace(params, gloss=True), views=views)
        gloss_info = {"mode": "on", "used": True}
    else:
        f, gloss_info = _fit_choosing_gloss(s, idx, I / scale, L, valid, views, params, scale, crop, size)
    if gloss_info is not None and gloss_info["used"]:
        gloss_info.update(peak_radiance=f.log["gloss"]["height"] * scale, alpha=f.log["gloss"]["alpha"])

    h = f.height - float(f.height[valid].mean())
    rho = math.pi * scale * f.albedo
    albedo = rho
    if imgs[0].ndim == 3:
        rgb = np.stack([np.asarray(im, dtype=np.float64) for im in imgs])  # (K, H, W, 3)
        w = ((f.labels == NORMAL) & valid[None])[..., None]
        ratio = (rgb * w).sum(0) / np.maximum((I[..., None] * w).sum(0), 1e-12)
        ratio = np.where(w.any(0), ratio, 1.0)
        albedo = rho[..., None] * ratio
    info = {
        "method": method,
        "images": idx,
        "files": [s.files[i].name for i in idx],
        "settings": s.settings[idx].tolist(),
        "shifts": reg.shifts.tolist(),
        "size": [int(v) for v in valid.shape[::-1]],
        "crop": None if crop is None else [int(v) for v in crop],
        "scale": scale,
        "albedo_units": "reflectance (pi x fitted intensity scale)",
        "init": params.init if not method.startswith("ps") else None,
        "params": params.as_dict() if not method.startswith("ps") else None,
        "energies": f.log.get("steps", []),
        "final_energy_terms": f.log.get("final_terms"),
        "classification": f.log.get("rounds", []),
        "gloss": gloss_info,
        "time_s": time.perf_counter() - t0,
    }
    return RecoveryResult(height=h.astype(np.float32), albedo=np.asarray(albedo, dtype=np.float32),
                          normals=np.asarray(f.normals, dtype=np.float32),
                          weights=f.weights.astype(np.float32), labels=f.labels, mask=valid, info=info)


def _fit_choosing_gloss(s: SampleSet, idx, I, L, valid, views, params: HFSParams, scale, crop, size):
    """Fit without and with the glossy lobe; keep the one that predicts held-out images better.

    The glossy model is fitted with the set's outlier weight and, where that fit has locked in
    (:func:`locked_in`) and the weight differs, again with :data:`MILD_OUTLIER_WEIGHT`; the second
    is the glossy candidate only where it predicts the held-out images clearly better
    (:func:`keeps_lobe`'s margin), so that noise-level differences do not flip the choice.
    """
    ho = [int(i) for i in rank_images(s.settings, _set_stats(s)) if int(i) not in idx][:HELDOUT]
    info = {"mode": "auto", "heldout_images": ho}
    if not ho:
        info.update(used=False, why="no held-out image")
        return fit(I, L, valid, "hfs", replace(params, gloss=False), views=views), info
    usual = float(params.outlier_weight)
    candidates = [replace(params, gloss=False), replace(params, gloss=True)]
    # The fits are independent and their array work releases the GIL: on threads (with a core per
    # fit) the choice costs about the slower fit.  Each fit is deterministic, so the result does
    # not depend on the threads.
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(len(candidates)) as pool:
        fits = [f.result() for f in [pool.submit(fit, I, L, valid, "hfs", p, views=views) for p in candidates]]
    ref = int(np.argmin(s.settings[idx, 0]))
    reg = rectify_and_register(s, [idx[ref]] + ho, reference=0)
    imgs, v = _crop_and_resize(reg.images[1:], reg.valid, crop, size)
    J = _gray_stack(imgs) / scale
    Lh, Vh = lights_of(s.settings[ho]), s.settings[ho, :2]
    errors = [prediction_error(f, J, Lh, Vh, valid & v, params) for f in fits]
    weights = [usual]
    if locked_in(errors[0], errors[1]) and usual != MILD_OUTLIER_WEIGHT:
        mild = fit(I, L, valid, "hfs", replace(params, gloss=True, outlier_weight=MILD_OUTLIER_WEIGHT), views=views)
        fits.append(mild)
        errors.append(prediction_error(mild, J, Lh, Vh, valid & v, params))
        weights.append(MILD_OUTLIER_WEIGHT)
    best = 2 if len(fits) == 3 and keeps_lobe(errors[1], errors[2]) else 1
    info.update(heldout_mse={"lambert": errors[0], "gloss": errors[best]},
                gloss_fits={f"{w:g}": e for w, e in zip(weights, errors[1:])},
                used=keeps_lobe(errors[0], errors[best]))
    if info["used"]:
        info["outlier_weight"] = weights[best - 1]
    return (fits[best] if info["used"] else fits[0]), info


def working_shape(info: dict) -> tuple[int, int]:
    """``(H, W)`` of a recovery's working grid from its ``recover.json`` (which stores ``size`` as
    ``[width, height]``, like the crop's ``[x, y, w, h]``)."""
    w, h = (int(v) for v in info["size"])
    return h, w


def _previous_weight_maps(out: Path) -> set:
    """Weight-map names an earlier recovery wrote into ``out`` (from its ``recover.json``)."""
    try:
        return {f"weights_{int(i)}.png" for i in json.loads((out / "recover.json").read_text())["images"]}
    except (OSError, ValueError, KeyError, TypeError):
        return set()


def write_result(result: RecoveryResult, out) -> Path:
    """Write a result into folder ``out`` (see the module doc); every file lands complete or not at all.

    All files are written to a temporary sibling folder first and then moved
    into ``out`` (created if missing; same-named files in it are replaced,
    and an earlier recovery's weight maps that this one does not write are
    removed, so the folder describes one run).
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    tmp = Path(tempfile.mkdtemp(prefix="." + out.name + ".", dir=out.parent))
    try:
        write_image(tmp / "height.exr", result.height)
        write_image(tmp / "albedo.exr", result.albedo)
        write_image(tmp / "normals.exr", result.normals)
        for k, i in enumerate(result.info["images"]):
            write_png(tmp / f"weights_{i}.png", result.weights[k], linear=False)
        (tmp / "recover.json").write_text(json.dumps(result.info, indent=1))
        if not out.exists():
            os.replace(tmp, out)
        else:
            stale = _previous_weight_maps(out) - {f"weights_{i}.png" for i in result.info["images"]}
            for f in sorted(tmp.iterdir()):
                os.replace(f, out / f.name)
            for name in stale:  # an earlier recovery's maps of images this one did not use
                (out / name).unlink(missing_ok=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def recover_to_folder(samples, out, images="auto", method: str = "hfs", size: int | None = None, crop=None,
                      params: HFSParams | None = None, gloss="auto") -> RecoveryResult:
    """:func:`recover`, then write the result into ``out`` (nothing is written if recovery fails)."""
    from ..io.atomic import check_output
    check_output(out, overwrite=True, folder=True, inputs=(samples.root if isinstance(samples, SampleSet) else samples,))
    res = recover(samples, images=images, method=method, size=size, crop=crop, params=params, gloss=gloss)
    write_result(res, out)
    return res
