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

from ..directions import regular_grid
from .blockcopy import BlockCopyParams, ReferenceIndex, block_copy
from .reference import ReferenceChoice, WarpedReference

__all__ = ["detect_regular_grid", "quadrilinear_choices", "blend", "synthesize_image", "ImageResult"]


def detect_regular_grid(settings) -> tuple[int, int] | None:
    """``(n_theta, n_phi)`` when ``settings`` are exactly :func:`regular_grid` (any order), else None."""
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    nt = len(np.unique(np.round(s[:, 0], 6)))
    nphi = len(np.unique(np.round(np.mod(s[:, 1], 360.0), 6)))
    if (nt * nphi) ** 2 != len(s):
        return None
    g = regular_grid(nt, nphi)
    key = lambda a: np.round(np.column_stack([a[:, 0], np.mod(a[:, 1], 360), a[:, 2], np.mod(a[:, 3], 360)]), 5)
    a, b = key(s), key(g)
    a = a[np.lexsort(a.T[::-1])]
    b = b[np.lexsort(b.T[::-1])]
    return (nt, nphi) if np.allclose(a, b, atol=1e-4) else None


def _axis_weights(x: np.ndarray, centres: np.ndarray, periodic_deg: float | None):
    """Two neighbouring grid indices and linear weights per value (clamped, or wrapped)."""
    n = len(centres)
    if periodic_deg is not None:
        step = periodic_deg / n
        u = np.mod(x - centres[0], periodic_deg) / step
        i0 = np.floor(u).astype(int) % n
        f = u - np.floor(u)
        return i0, (i0 + 1) % n, f
    step = centres[1] - centres[0] if n > 1 else 1.0
    u = np.clip((x - centres[0]) / step, 0, n - 1)
    i0 = np.minimum(np.floor(u).astype(int), max(n - 2, 0))
    f = u - i0 if n > 1 else np.zeros_like(u)
    return i0, np.minimum(i0 + 1, n - 1), f


def quadrilinear_choices(target, settings, grid: tuple[int, int]) -> list[ReferenceChoice]:
    """Quadrilinear interpolation in ``(θ_v, φ_v, θ_l, φ_l)`` over a regular sample grid.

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
    from ..directions import hemisphere_grid, setting_distance
    nt, nphi = grid
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    t = np.asarray(target, dtype=np.float64).reshape(4)
    d = hemisphere_grid(nt, nphi)
    th = np.unique(d[:, 0])
    ph = np.sort(np.mod(np.unique(np.round(d[:, 1], 9)), 360.0))
    def near(values, x, periodic):
        dd = np.abs(values - x)
        return int(np.argmin(np.minimum(dd, 360.0 - dd) if periodic else dd))

    lookup = {(near(th, c[0], False), near(ph, np.mod(c[1], 360), True),
               near(th, c[2], False), near(ph, np.mod(c[3], 360), True)): k for k, c in enumerate(s)}
    axes = [_axis_weights(np.array([t[0]]), th, None), _axis_weights(np.array([t[1]]), ph, 360.0),
            _axis_weights(np.array([t[2]]), th, None), _axis_weights(np.array([t[3]]), ph, 360.0)]
    acc: dict = {}
    for corner in range(16):
        key, w = [], 1.0
        for ax, (i0, i1, f) in enumerate(axes):
            hi = (corner >> ax) & 1
            key.append(int((i1 if hi else i0)[0]))
            w *= float(f[0] if hi else 1.0 - f[0])
        if w > 0:
            k = lookup[tuple(key)]
            acc[k] = acc.get(k, 0.0) + w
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


def synthesize_image(template: np.ndarray, references, weights=None, params: BlockCopyParams | None = None,
                     seed=0, periodic: bool = False, trace: bool = False, gains=None,
                     anchors=None, chroma=None) -> ImageResult:
    """One BTF image from its template and its (warped) references (Sec. 6.1 + 6.3).

    Parameters
    ----------
    template : ndarray ``(H, W)``
        Gray template at the target setting.
    references : sequence
        Each a :class:`ReferenceIndex`, a :class:`WarpedReference` or an image
        ``(Hr, Wr[, C])`` already warped to the target setting.
    weights : array_like ``(M,)``, optional
        Eq. 8 weights (default: equal).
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
    parts = [block_copy(template, r, r.params, np.random.default_rng(base + [k]), trace=trace, anchor=a,
                        chroma=chroma if r.chroma else None)
             for k, (r, a) in enumerate(zip(refs, anchors))]
    imgs = [p.image for p in parts]
    if gains is not None:
        g = np.asarray(gains, dtype=np.float32)
        if g.shape != (len(parts),):
            raise ValueError(f"need one gain per reference ({len(parts)}), got shape {g.shape}")
        imgs = [im * gk for im, gk in zip(imgs, g)]
    img = imgs[0] if len(imgs) == 1 else blend(imgs, w)
    return ImageResult(image=img, parts=parts, weights=w / w.sum())
