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
positions, each relit from its own setting to the target's by a ratio of
two templates of the output height field (:func:`relight_ratio`, with the
per-pixel confidences of :func:`relight_confidence`)::

    btf_T[p] = Σ_m ŵ_m(p) · sample_m[coords[p]] · T_T[p] / T_m[p]

Every pixel still comes from real sample images (scaled by a shading
ratio), height, albedo and all settings share one coordinate map (the
synthesized height *is* the exemplar read at ``coords``, up to the seam
fix), and each texel's values over the settings come from one sample
point's measurements — so the BTF is close to low rank and compresses
(exactly low rank without relighting: rank ≤ samples × channels).  The
same principle — synthesize coordinates once, then copy whole per-texel
reflectance vectors — is that of Tong et al., "Synthesis of bidirectional
texture functions on arbitrary surfaces" (SIGGRAPH 2002) and of Koudelka et
al., "Acquisition, compression and synthesis of bidirectional texture
functions" (Texture 2003).  What it gives up: the per-setting template
match of the block copy, and Eq. 7 rotations; ``scripts/eval_btf.py``
measures both methods.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["exemplar_to_sample_coords", "gather", "coherent_image", "check_coords", "relight_ratio",
           "identity_coords", "confidence_weights", "relit_gather"]

#: Ratio floor, as a fraction of each template's own mean: keeps shadowed template pixels from
#: amplifying noise (a shadowed sample pixel is dark in the sample too).
RATIO_FLOOR = 0.1
#: Largest relighting gain.
RATIO_MAX = 4.0
#: Half-confidence template level, as a fraction of its mean (see :func:`relight_confidence`).
CONFIDENCE_LEVEL = 0.5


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


def identity_coords(shape) -> np.ndarray:
    """The map of a grid onto itself: ``(row, col)`` of every pixel, float32 ``(H, W, 2)``."""
    r, c = np.meshgrid(np.arange(int(shape[0])), np.arange(int(shape[1])), indexing="ij")
    return np.stack([r, c], axis=-1).astype(np.float32)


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


def relight_ratio(target_template: np.ndarray, sample_template: np.ndarray) -> np.ndarray:
    """Shading ratio that moves a reference from its sample's setting to the target's, ``(h, w)``.

    Both templates are gray renders of the *output* height field (constant
    albedo): the reference read at ``coords[p]`` shows the exemplar point
    whose neighbourhood the output copies at ``p``, so its shading under the
    sample's light is what ``sample_template[p]`` predicts, and
    ``target_template[p] / sample_template[p]`` carries it to the target's
    light and view — shadows included — while the measured pixel keeps its
    own albedo, texture and highlights (a quotient-image relighting,
    Shashua & Riklin-Raviv, IEEE PAMI 23(2), 2001).  Each template is
    raised by :data:`RATIO_FLOOR` × its own mean before the quotient, and the
    ratio is capped at :data:`RATIO_MAX`.  The floors keep shadowed pixels
    from amplifying noise; being proportional to each template's own level,
    they leave a change of the overall light level exact (a lower light
    makes every pixel darker by one factor, and so does the ratio), where one
    floor on both would pull every ratio toward 1 and brighten the BTF at
    grazing lights.
    """
    t = np.asarray(target_template, dtype=np.float32)
    s = np.asarray(sample_template, dtype=np.float32)
    floor_t = np.float32(RATIO_FLOOR * max(float(t.mean()), 1e-12))
    floor_s = np.float32(RATIO_FLOOR * max(float(s.mean()), 1e-12))
    return np.minimum((t + floor_t) / (s + floor_s), np.float32(RATIO_MAX))


def relight_confidence(sample_template: np.ndarray) -> np.ndarray:
    """How far a reference pixel can be trusted to relight, ``(h, w)`` in (0, 1).

    A pixel in shadow (or facing away) under the sample's light carries
    little of its lit appearance, and its ratio is large and noisy; with
    several references, each pixel's blend leans on those that saw it lit:
    ``c = T / (T + CONFIDENCE_LEVEL · mean T)``.
    """
    s = np.asarray(sample_template, dtype=np.float32)
    level = np.float32(CONFIDENCE_LEVEL * max(float(s.mean()), 1e-12))
    return np.maximum(s, 0) / (np.maximum(s, 0) + level)


def confidence_weights(weights, confidences) -> list:
    """Per-pixel blend weights ``w_m c_m(p) / Σ_n w_n c_n(p)`` (times ``Σ w``), ``(h, w)`` each.

    Where every reference is unsure (``Σ w c`` near 0), the plain weights.
    """
    wc = [np.float32(w) * c for w, c in zip(weights, confidences)]
    total = sum(wc)
    norm = sum(np.float32(w) for w in weights)
    return [np.where(total > 1e-6, x / np.maximum(total, 1e-12) * norm, np.float32(w)) for x, w in zip(wc, weights)]


def relit_gather(reference: np.ndarray, coords: np.ndarray, target_template: np.ndarray,
                 sample_template: np.ndarray) -> np.ndarray:
    """``reference[coords[p]] · relight_ratio(T_T, T_m)[p]``: one reference moved to the target, ``(h, w, C)``."""
    return gather(reference, coords) * relight_ratio(target_template, sample_template)[..., None]


def coherent_image(references, weights, coords: np.ndarray, ratios=None, confidences=None) -> np.ndarray:
    """Eq. 8 blend of surface-plane ``references`` read through ``coords``.

    Parameters
    ----------
    references : sequence of ndarray ``(H, W, C)``
        Sample images in the surface plane, all on the grid ``coords`` points into.
    weights : sequence of float
        Eq. 8 weights (sum 1).
    coords : ndarray ``(h, w, 2)``
        Sample-image ``(row, col)`` of every output texel.
    ratios : sequence of ndarray ``(h, w)``, optional
        Per-reference relighting gains (:func:`relight_ratio`), output grid.
    confidences : sequence of ndarray ``(h, w)``, optional
        Per-reference pixel confidences (:func:`relight_confidence`): the
        weights become ``w_m c_m(p) / Σ_n w_n c_n(p)`` per pixel.

    Returns
    -------
    ndarray ``(h, w, C)`` float32.
    """
    out = None
    if confidences is not None:
        weights = confidence_weights(weights, confidences)
    for n, (ref, w) in enumerate(zip(references, weights)):
        v = gather(ref, coords) * (np.asarray(w, np.float32)[..., None] if np.ndim(w) else np.float32(w))
        if ratios is not None:
            v = v * ratios[n][..., None]
        out = v if out is None else out + v
    return out
