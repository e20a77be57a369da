"""Several references per image (paper Sec. 6.3): per-reference block copy, then a weighted average.

Each of the ``M`` references of a target is block-copied against the same
template (:func:`mitsuba_btf.synthesis.blockcopy.block_copy`), and the
results are averaged with the Eq. 8 weights of the references
(:func:`mitsuba_btf.synthesis.reference.choose_references`).  For sample sets
on a full regular grid (:func:`mitsuba_btf.directions.regular_grid`), the
paper's alternative — quadrilinear interpolation in
``(θ_v, φ_v, θ_l, φ_l)`` — is :func:`quadrilinear_choices`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..directions import quadrilinear_weights, regular_grid_order, setting_distance
from .blockcopy import BlockCopyParams, PreparedTemplate, ReferenceIndex, _template_key, block_copy
from .reference import ReferenceChoice, WarpedReference

__all__ = ["detect_regular_grid", "quadrilinear_choices", "blend", "synthesize_image", "level_factor", "ImageResult"]


def detect_regular_grid(settings) -> tuple[int, int] | None:
    """``(n_theta, n_phi)`` when ``settings`` are exactly :func:`regular_grid` (any order), else None
    (:func:`mitsuba_btf.directions.regular_grid_order`)."""
    g = regular_grid_order(settings)
    return None if g is None else (g[0], g[1])


def quadrilinear_choices(target, settings, grid: tuple[int, int]) -> list[ReferenceChoice]:
    """Quadrilinear interpolation in ``(θ_v, φ_v, θ_l, φ_l)`` over a regular sample grid.

    The weights are :func:`mitsuba_btf.directions.quadrilinear_weights` (the
    plugin's quadrilinear lookup uses the same nodes).

    Parameters
    ----------
    target : array_like ``(4,)``
        Degrees.
    settings : array_like ``(N, 4)``
        The sample settings, a full ``regular_grid(*grid)`` in any order.
    grid : (n_theta, n_phi)

    Returns
    -------
    list of ReferenceChoice
        Up to 16 samples with non-zero weight (summing to 1), unrotated;
        ``distance`` is the Eq. 6 distance (radians).
    """
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    t = np.asarray(target, dtype=np.float64).reshape(4)
    found = regular_grid_order(s)
    if found is None or tuple(found[:2]) != tuple(grid):
        raise ValueError(f"settings are not a full {grid[0]}x{grid[1]} regular grid")
    idx, w = quadrilinear_weights(t, *grid)
    acc: dict = {}
    for g, wk in zip(idx, w):
        if wk > 0:
            k = int(found[2][g])
            acc[k] = acc.get(k, 0.0) + float(wk)
    total = sum(acc.values())
    out = [ReferenceChoice(k, w / total, float(setting_distance(t, s[k]))) for k, w in acc.items()]
    return sorted(out, key=lambda c: -c.weight)


def blend(images, weights) -> np.ndarray:
    """Weighted average ``Σ w_k I_k`` of same-shaped images (weights sum to 1), float32."""
    w = np.asarray(weights, dtype=np.float64)
    if len(images) != len(w) or len(w) == 0:
        raise ValueError("one weight per image required")
    out = np.zeros(np.shape(images[0]), np.float64)
    for img, wk in zip(images, w):
        out += wk * np.asarray(img, dtype=np.float64)
    return out.astype(np.float32)


@dataclass
class ImageResult:
    """Output of :func:`synthesize_image`.

    Attributes
    ----------
    image : ndarray ``(H, W, C)`` float32
        The Eq. 8 blend of the per-reference results.
    parts : list of BlockCopyResult
        One per reference, in the order given.
    weights : ndarray ``(M,)``
    """

    image: np.ndarray
    parts: list = field(default_factory=list)
    weights: np.ndarray = field(default_factory=lambda: np.ones(1))


def _as_index(ref, params: BlockCopyParams, periodic: bool) -> ReferenceIndex:
    if isinstance(ref, ReferenceIndex):
        return ref
    if isinstance(ref, WarpedReference):
        return ReferenceIndex(ref.image, ref.valid, params, periodic=periodic)
    return ReferenceIndex(np.asarray(ref, dtype=np.float32), None, params, periodic=periodic)


def level_factor(image: np.ndarray, level: float) -> float:
    """The factor that gives ``image`` the mean gray value ``level`` (1 for a black image)."""
    from ..io.images import to_gray
    m = float(np.mean(to_gray(np.asarray(image, np.float32))))
    return level / m if m > 1e-12 else 1.0


def synthesize_image(template: np.ndarray, references, weights=None, params: BlockCopyParams | None = None,
                     seed=0, periodic: bool = False, trace: bool = False, gains=None,
                     anchors=None, chroma=None, levels=None) -> ImageResult:
    """One BTF image from its template and its (warped) references (Sec. 6.1 + 6.3).

    Parameters
    ----------
    template : ndarray ``(H, W)``
        Gray template at the target setting.
    references : sequence
        Each a :class:`ReferenceIndex`, a :class:`WarpedReference` or an image
        ``(Hr, Wr[, C])`` already warped to the target setting.
    weights : array_like ``(M,)``, optional
        Eq. 8 weights, read as proportions (default: equal).
    params : BlockCopyParams, optional
        Used for references given as images; a ReferenceIndex keeps its own.
    seed : int or sequence of int
        Reference ``k`` breaks priority ties with ``default_rng([*seed, k])``.
    periodic : bool
        References given as images wrap at their borders.
    trace : bool
        Keep the Fig. 5 stages of each part.
    gains : array_like ``(M,)``, optional
        Radiometric factor of each reference's copied pixels, applied before
        blending (the parts themselves stay pure copies).
    anchors : sequence, optional
        Per reference, the ``anchor`` map of :func:`.blockcopy.block_copy`
        (or None for a reference without one).
    chroma : ndarray ``(H, W, 2)``, optional
        The target's chromaticity, for references that match colour
        (``colour_weight > 0``; :func:`.blockcopy.block_copy`).
    levels : array_like ``(M,)``, optional
        Mean gray value each reference's copy is scaled to; given, it
        replaces ``gains`` (a black copy stays black).

    Returns
    -------
    ImageResult
    """
    params = params or BlockCopyParams()
    refs = [_as_index(r, params, periodic) for r in references]
    if not refs:
        raise ValueError("at least one reference is needed")
    w = np.full(len(refs), 1.0 / len(refs)) if weights is None else np.asarray(weights, dtype=np.float64)
    base = list(np.atleast_1d(seed).astype(np.int64))
    anchors = [None] * len(refs) if anchors is None else list(anchors)
    if len(anchors) != len(refs):
        raise ValueError(f"need one anchor (or None) per reference ({len(refs)}), got {len(anchors)}")
    prepared: dict = {}

    def prepare(r):  # the template's side, once per image (per kind of reference)
        key = (_template_key(r.params), bool(r.chroma))
        if key not in prepared:
            prepared[key] = PreparedTemplate(template, r.params, True, chroma if r.chroma else None)
        return prepared[key]
    parts = [block_copy(prepare(r), r, r.params, np.random.default_rng(base + [k]), trace=trace, anchor=a)
             for k, (r, a) in enumerate(zip(refs, anchors))]
    imgs = [p.image for p in parts]
    if gains is not None and levels is None:
        g = np.asarray(gains, dtype=np.float32)
        if g.shape != (len(parts),):
            raise ValueError(f"need one gain per reference ({len(parts)}), got shape {g.shape}")
        imgs = [im * gk for im, gk in zip(imgs, g)]
    if levels is not None:
        lv = np.asarray(levels, dtype=np.float64)
        if lv.shape != (len(parts),):
            raise ValueError(f"need one level per reference ({len(parts)}), got shape {lv.shape}")
        imgs = [p.image * np.float32(level_factor(p.image, v)) for p, v in zip(parts, lv)]
    w = w / w.sum()  # the Eq. 8 weights of a target sum to 1; given ones are read as proportions
    img = imgs[0] if len(imgs) == 1 else blend(imgs, w)
    return ImageResult(image=img, parts=parts, weights=w)
