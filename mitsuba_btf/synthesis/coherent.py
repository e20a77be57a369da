"""Coherent BTF synthesis: every setting gathered through one texel → sample-point map.

The paper's block copy (:mod:`.blockcopy`) picks, for each setting on its
own, the reference blocks that best match that setting's template.  The
images are right one at a time, but a texel shows a different sample point
in every setting, so the texel × setting matrix has no low-rank structure:
a principal-component compression (:mod:`mitsuba_btf.compress`) of such a
BTF stays near 20–24 dB even at 128 components.

Here the correspondence is fixed once, by geometry: the geometry-synthesis
stage returns, for every synthesized texel, the exemplar position it copied
(:func:`mitsuba_btf.heightsynth.synthesize_height`'s ``coords``), and the
exemplar is the height field recovered from these very samples.  Every BTF
image is then the Eq. 8 blend of the ``M`` nearest samples (Eq. 6, no
rotation: a rotated reference would show other sample points) read at those
positions:

    ``btf_T[p] = Σ_m w_m(T) · sample_m[coords[p]]``

Every pixel still comes from real sample images, height, albedo and all
settings share one coordinate map (the synthesized height *is* the exemplar
read at ``coords``), and each texel's values over the settings are a linear
blend of one sample point's measured values — so the BTF has rank at most
the number of samples, and it compresses the way measured BTFs do.  The same
principle — synthesize coordinates once, then copy whole per-texel
reflectance vectors — is that of Tong et al., "Synthesis of bidirectional
texture functions on arbitrary surfaces" (SIGGRAPH 2002) and of Koudelka et
al., "Acquisition, compression and synthesis of bidirectional texture
functions" (Texture 2003).  What it gives up: the per-setting template
match, so a target far from every sample (in Eq. 6 distance) is only as
good as the blend of its neighbours — ``scripts/eval_btf.py`` measures both.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["exemplar_to_sample_coords", "gather", "coherent_image", "check_coords"]


def exemplar_to_sample_coords(coords: np.ndarray, exemplar_shape, crop=None) -> np.ndarray:
    """Map exemplar ``(row, col)`` to sample-image ``(row, col)``, pixel centres aligned.

    Parameters
    ----------
    coords : ndarray ``(h, w, 2)``
        Positions in the exemplar (the recovered height field), pixels.
    exemplar_shape : (int, int)
        ``(H_e, W_e)`` of the exemplar.
    crop : (x, y, w, h), optional
        The region of the sample images the exemplar was recovered from
        (before any resize to ``exemplar_shape``), pixels; default: the whole
        image, which then has the exemplar's shape unless resized — pass
        ``(0, 0, W, H)`` for a resized whole image.

    Returns
    -------
    ndarray ``(h, w, 2)`` float32, sample-image pixels.
    """
    c = np.asarray(coords, dtype=np.float64)
    He, We = (int(v) for v in exemplar_shape)
    x0, y0, w, h = (0, 0, We, He) if crop is None else (float(v) for v in crop)
    r = y0 + (c[..., 0] + 0.5) * (h / He) - 0.5
    q = x0 + (c[..., 1] + 0.5) * (w / We) - 0.5
    return np.stack([r, q], axis=-1).astype(np.float32)


def check_coords(coords: np.ndarray, sample_shape, where=None) -> np.ndarray:
    """Validate a source map against the sample images' shape → float32 ``(h, w, 2)``."""
    c = np.asarray(coords)
    if c.ndim != 3 or c.shape[2] < 2 or min(c.shape[:2]) < 8:
        raise InputError(where, f"coordinate map must be (h, w, 2) with h, w >= 8, got shape {c.shape}")
    c = c[..., :2].astype(np.float32)
    H, W = sample_shape[:2]
    if not np.all(np.isfinite(c)):
        raise InputError(where, "coordinate map contains NaN or infinite values")
    lo, hi = c.reshape(-1, 2).min(0), c.reshape(-1, 2).max(0)
    if lo[0] < -0.5 or lo[1] < -0.5 or hi[0] > H - 0.5 or hi[1] > W - 0.5:
        raise InputError(where, f"coordinate map points outside the {W}x{H} sample images "
                                f"(rows {lo[0]:.1f}..{hi[0]:.1f}, cols {lo[1]:.1f}..{hi[1]:.1f})")
    return c


def gather(image: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Read ``image`` ``(H, W, C)`` at ``coords`` ``(h, w, 2)`` (row, col) → ``(h, w, C)`` float32.

    Integer positions are copied exactly; fractional ones (a resized
    exemplar) are interpolated bilinearly, clamped at the borders.
    """
    img = np.asarray(image, dtype=np.float32)
    img = img if img.ndim == 3 else img[..., None]
    H, W = img.shape[:2]
    r, c = coords[..., 0], coords[..., 1]
    ri, ci = np.rint(r), np.rint(c)
    if np.array_equal(ri, r) and np.array_equal(ci, c):
        return img[np.clip(ri.astype(np.int64), 0, H - 1), np.clip(ci.astype(np.int64), 0, W - 1)]
    r0, c0 = np.floor(r), np.floor(c)
    fr, fc = (r - r0)[..., None], (c - c0)[..., None]
    r0, c0 = r0.astype(np.int64), c0.astype(np.int64)
    r1, c1 = np.clip(r0 + 1, 0, H - 1), np.clip(c0 + 1, 0, W - 1)
    r0, c0 = np.clip(r0, 0, H - 1), np.clip(c0, 0, W - 1)
    top = img[r0, c0] * (1 - fc) + img[r0, c1] * fc
    bot = img[r1, c0] * (1 - fc) + img[r1, c1] * fc
    return (top * (1 - fr) + bot * fr).astype(np.float32)


def coherent_image(references, weights, coords: np.ndarray) -> np.ndarray:
    """Eq. 8 blend of surface-plane ``references`` read through ``coords``.

    Parameters
    ----------
    references : sequence of ndarray ``(H, W, C)``
        Sample images in the surface plane, all on the grid ``coords`` points into.
    weights : sequence of float
        Eq. 8 weights (sum 1).
    coords : ndarray ``(h, w, 2)``
        Sample-image ``(row, col)`` of every output texel.

    Returns
    -------
    ndarray ``(h, w, C)`` float32.
    """
    out = None
    for ref, w in zip(references, weights):
        v = gather(ref, coords) * np.float32(w)
        out = v if out is None else out + v
    return out
