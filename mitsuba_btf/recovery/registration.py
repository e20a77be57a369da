"""Bring images of a sample set onto one surface-plane pixel grid: rectify, then register.

Used by geometry recovery (Sec. 4, "a small number of registered images")
and by the BTF stage, which needs the sample images texel-aligned with the
recovered height field.

View-plane (unrectified) images are back-projected onto the surface plane
with their view angles (orthographic, :func:`mitsuba_btf.warp.rectify`) and
then aligned to a reference image by a sub-pixel translation found by phase
correlation.  Differently lit images share the albedo texture but not the
shading, so the correlation runs on high-passed, windowed copies, which keeps
the texture and suppresses the slow shading gradients.  A rectified set is
by definition already on one grid (see :mod:`mitsuba_btf.io.samples`), so its
images are only passed through unless registration is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, shift as nd_shift

from ..errors import InputError
from ..io.images import to_gray
from ..io.samples import SampleSet
from ..warp import rectify

__all__ = ["Registered", "rectify_and_register", "estimate_shift"]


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


def _highpass(img: np.ndarray, sigma: float) -> np.ndarray:
    g = to_gray(img).astype(np.float64)
    g = np.log(np.maximum(g, 1e-4 * max(float(g.max()), 1e-12)))  # shading is multiplicative
    hp = g - gaussian_filter(g, sigma, mode="nearest")
    win = np.outer(np.hanning(g.shape[0]), np.hanning(g.shape[1]))
    return hp * win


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
        Gaussian scale (pixels) of the shading removed before correlating.

    Returns
    -------
    ndarray, shape ``(2,)``
        Pass to :func:`scipy.ndimage.shift` to move ``moving`` onto ``reference``.
    """
    from skimage.registration import phase_cross_correlation
    s, _, _ = phase_cross_correlation(_highpass(reference, highpass_sigma), _highpass(moving, highpass_sigma),
                                      upsample_factor=upsample, normalization="phase")
    return np.asarray(s, dtype=np.float64)


def _apply_shift(img: np.ndarray, s: np.ndarray, mode: str = "nearest") -> np.ndarray:
    if img.ndim == 2:
        return nd_shift(img, s, order=1, mode=mode)
    return np.stack([nd_shift(img[..., c], s, order=1, mode=mode) for c in range(img.shape[2])], axis=-1)


def rectify_and_register(sample_set: SampleSet, indices, register: bool | None = None, reference: int = 0,
                         max_shift: float | None = None) -> Registered:
    """Rectify (if needed) and register images of a sample set onto the reference image's grid.

    Parameters
    ----------
    sample_set : SampleSet
    indices : sequence of int
        Images to use (indices into the set).
    register : bool, optional
        Estimate and apply translations.  Default: only for view-plane
        (unrectified) sets.
    reference : int
        Position in ``indices`` of the image the others are aligned to.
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
