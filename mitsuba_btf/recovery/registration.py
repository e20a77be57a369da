"""Bring images of a sample set onto one surface-plane pixel grid: rectify, then register.

Used by geometry recovery (Sec. 4, "a small number of registered images")
and by the BTF stage, which needs the sample images texel-aligned with the
recovered height field.

View-plane (unrectified) images are back-projected onto the surface plane
with their view angles (orthographic, :func:`mitsuba_btf.warp.rectify`) and
then aligned to a reference image by a sub-pixel translation found by phase
correlation.  Differently lit images share the albedo texture but not the
shading, so the correlation runs on the high-passed, windowed gradient magnitude of the
log images, which keeps the texture and the relief's outlines and drops the
shading's light-dependent sign; a shift that does not make the images more
alike (normalised cross-correlation) is discarded.  A rectified set is
by definition already on one grid (see :mod:`mitsuba_btf.io.samples`), so its
images are only passed through unless registration is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, gaussian_gradient_magnitude, shift as nd_shift

from ..errors import InputError
from ..io.images import to_gray
from ..io.samples import SampleSet
from ..warp import rectify

__all__ = ["Registered", "rectify_and_register", "estimate_shift", "parallax_offsets", "undo_parallax"]


@dataclass
class Registered:
    """Images of a sample set on one surface-plane grid.

    Attributes
    ----------
    images : list of ndarray
        ``(H, W)`` or ``(H, W, 3)`` float32, linear, in the surface plane.
    indices : list of int
        Indices into the sample set, in the order of ``images``.
    shifts : ndarray, shape ``(K, 2)``
        Translation applied to each image, ``(rows, cols)`` in pixels (0 for the reference).
    valid : ndarray of bool, shape ``(H, W)``
        Pixels that every image covers (rectification and shifting leave
        uncovered borders) and, if the set has one, inside its mask.
    """

    images: list
    indices: list
    shifts: np.ndarray
    valid: np.ndarray


def _features(img: np.ndarray, sigma: float) -> np.ndarray:
    # Gradient magnitude of the log image, high-passed and windowed: albedo texture and
    # the outlines of the relief survive a change of light; shading's sign does not.
    g = to_gray(img).astype(np.float64)
    g = np.log(np.maximum(g, 1e-4 * max(float(g.max()), 1e-12)))
    m = gaussian_gradient_magnitude(g, 1.0, mode="nearest")
    m = m - gaussian_filter(m, sigma, mode="nearest")
    return m * np.outer(np.hanning(g.shape[0]), np.hanning(g.shape[1]))


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float(np.sum(a * b) / max(np.sqrt(np.sum(a * a) * np.sum(b * b)), 1e-300))


def estimate_shift(reference: np.ndarray, moving: np.ndarray, upsample: int = 20,
                   highpass_sigma: float = 4.0) -> np.ndarray:
    """Sub-pixel translation ``(rows, cols)`` that aligns ``moving`` to ``reference`` (phase correlation).

    Parameters
    ----------
    reference, moving : ndarray, ``(H, W)`` or ``(H, W, 3)``
        Linear images of equal size.
    upsample : int
        Sub-pixel precision is ``1 / upsample`` pixels.
    highpass_sigma : float
        Gaussian scale (pixels) of the slow variation removed before correlating.

    Returns
    -------
    ndarray, shape ``(2,)``
        Pass to :func:`scipy.ndimage.shift` to move ``moving`` onto ``reference``.
        Zero when the shift found does not make the two images more alike.
    """
    from skimage.registration import phase_cross_correlation
    fr, fm = _features(reference, highpass_sigma), _features(moving, highpass_sigma)
    s, _, _ = phase_cross_correlation(fr, fm, upsample_factor=upsample, normalization="phase")
    s = np.asarray(s, dtype=np.float64)
    if _ncc(fr, nd_shift(fm, s, order=1, mode="nearest")) <= _ncc(fr, fm):
        return np.zeros(2)
    return s


def _apply_shift(img: np.ndarray, s: np.ndarray, mode: str = "nearest") -> np.ndarray:
    if img.ndim == 2:
        return nd_shift(img, s, order=1, mode=mode)
    return np.stack([nd_shift(img[..., c], s, order=1, mode=mode) for c in range(img.shape[2])], axis=-1)


def rectify_and_register(sample_set: SampleSet, indices, register: bool | None = None,
                         reference: int | None = None, max_shift: float | None = None) -> Registered:
    """Rectify (if needed) and register images of a sample set onto the reference image's grid.

    Parameters
    ----------
    sample_set : SampleSet
    indices : sequence of int
        Images to use (indices into the set).
    register : bool, optional
        Estimate and apply translations.  Default: only for view-plane
        (unrectified) sets.
    reference : int, optional
        Position in ``indices`` of the image the others are aligned to;
        default the most frontal view (the least parallax and resampling).
    max_shift : float, optional
        Discard (treat as 0) estimated shifts longer than this many pixels;
        default a quarter of the smaller image side.  Phase correlation of
        very differently lit images can lock onto a shading pattern.

    Raises
    ------
    InputError
        An image or the mask differs in size from the reference image.

    Returns
    -------
    Registered
        The set's mask, when it has one, is taken to lie on the reference
        image's grid (the image plane for a view-plane set it is rectified
        with the reference view).
    """
    indices = [int(i) for i in indices]
    register = (not sample_set.rectified) if register is None else bool(register)
    if reference is None:
        reference = int(np.argmin(sample_set.settings[indices, 0]))
    ref_shape = sample_set.image(indices[reference]).shape[:2]
    imgs, covers = [], []
    for i in indices:
        img = np.asarray(sample_set.image(i), dtype=np.float32)
        if img.shape[:2] != ref_shape:
            raise InputError(sample_set.files[i], f"size {img.shape[1]}x{img.shape[0]} differs from the "
                             f"reference image's {ref_shape[1]}x{ref_shape[0]}; registration needs one size")
        cover = np.ones(ref_shape, dtype=np.float32)
        if not sample_set.rectified:
            vt, vp = sample_set.settings[i, :2]
            cover = rectify(cover, vt, vp, mode="constant")
            img = rectify(img, vt, vp, mode="nearest")
        imgs.append(img)
        covers.append(cover)
    shifts = np.zeros((len(indices), 2))
    if register:
        limit = 0.25 * min(ref_shape) if max_shift is None else float(max_shift)
        for k in range(len(indices)):
            if k == reference:
                continue
            s = estimate_shift(imgs[reference], imgs[k])
            if np.hypot(*s) <= limit:
                shifts[k] = s
                imgs[k] = _apply_shift(imgs[k], s)
                covers[k] = _apply_shift(covers[k], s, mode="constant")
    valid = np.all(np.stack(covers) > 0.999, axis=0)
    m = sample_set.mask()
    if m is not None:
        if m.shape != ref_shape:
            raise InputError(sample_set.mask_file, f"mask size {m.shape[1]}x{m.shape[0]} differs from the "
                             f"images' {ref_shape[1]}x{ref_shape[0]}")
        if not sample_set.rectified:
            vt, vp = sample_set.settings[indices[reference], :2]
            m = rectify(m.astype(np.float32), vt, vp, mode="constant") > 0.5
        valid &= m
    return Registered(images=imgs, indices=indices, shifts=shifts, valid=valid)


def parallax_offsets(views) -> np.ndarray:
    """Per-unit-height displacement ``t = tan θ_v (cos φ_v, sin φ_v)`` of each view, ``(K, 2)`` (x, y).

    In a surface-plane image the texel at ``x'`` with height ``z`` appears at
    ``x = x' − z t`` (the ray toward the camera meets the mean plane there).
    """
    v = np.radians(np.asarray(views, dtype=np.float64).reshape(-1, 2))
    t = np.tan(v[:, 0])
    return np.stack([t * np.cos(v[:, 1]), t * np.sin(v[:, 1])], axis=1)


def undo_parallax(images: np.ndarray, height: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Resample surface-plane images so that each pixel shows its own texel of a height field.

    Registration by one translation per image cannot undo the relief's
    parallax (``z · tan θ_v`` pixels, different for every texel); given a
    height field it can be undone per texel (occlusions are ignored — the
    occluded texel just takes the colour of its occluder).  The paper
    suggests registering input images with the recovered height field (Sec. 6).

    Parameters
    ----------
    images : ndarray, shape ``(K, H, W)``
    height : ndarray, shape ``(H, W)``
        Pixel-spacing units, relative to the mean plane the images were rectified on.
    offsets : ndarray, shape ``(K, 2)``
        From :func:`parallax_offsets`.

    Returns
    -------
    ndarray, shape ``(K, H, W)``
    """
    from scipy.ndimage import map_coordinates
    I = np.asarray(images, dtype=np.float64)
    z = np.asarray(height, dtype=np.float64)
    H, W = z.shape
    rr, cc = np.mgrid[0:H, 0:W].astype(np.float64)
    out = np.empty_like(I)
    for k, (tx, ty) in enumerate(np.asarray(offsets, dtype=np.float64)):
        if tx == 0.0 and ty == 0.0:
            out[k] = I[k]
        else:  # x = x' − z t, with rows running against y
            out[k] = map_coordinates(I[k], [rr + z * ty, cc - z * tx], order=1, mode="nearest")
    return out

