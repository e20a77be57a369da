"""Height-field synthesis (paper Sec. 5): a new height field of any size from a recovered one.

Liu, Yu & Shum (2001, Sec. 5) treat the recovered height field as a gray
image and synthesize it with "an accelerated version of the non-parametric
sampling method [Efros & Leung 1999], much similar to the multi-resolution
algorithm in [Wei & Levoy 2000]", the patch matching sped up by a k-d tree.
We keep that model — an MRF texture, pixels copied from the exemplar position
whose multi-resolution neighbourhood matches best — but choose a *parallel*
synthesis order so that numpy can batch the work; a sequential scan-line
order with one query per pixel cannot reach the speed target (512² = 262k
dependent queries; ~35 µs each even for faiss' exact search).

Algorithm (coordinate synthesis, after Lefebvre & Hoppe, "Parallel
controllable texture synthesis", SIGGRAPH 2005, with the k-coherence search
of Tong et al., "Synthesis of bidirectional texture functions on arbitrary
surfaces", SIGGRAPH 2002):

1. Gaussian pyramids of the (normalized, float) exemplar; the number of
   levels is chosen so the coarsest exemplar keeps ~24 px (default: 4 levels
   for a 200² exemplar).
2. Each exemplar position gets a neighbourhood vector (Wei & Levoy 2000):
   the 5×5 window of its level plus a 3×3 window (step 2) of the coarser
   level upsampled to this level — so a neighbourhood spans the current and
   the coarser level.  Vectors are PCA-reduced to ≤ 8 dimensions (≥ 97 %
   of the variance), as in L&H's and Hertzmann's use of PCA for search.
3. The output is a map of exemplar *coordinates*.  Coarsest level: a random
   patchwork of exemplar blocks.  Each finer level: every pixel inherits its
   parent's coordinate ×2 plus its child offset (coherent upsampling, L&H
   Sec. 3.1), then correction passes (L&H Sec. 3.3) update the pixels in 4
   interleaved sub-passes; each pixel picks, among the k-coherence
   candidates proposed by its 3×3 neighbours (each neighbour's position, and
   its k−1 most similar exemplar positions, shifted back by the neighbour's
   offset), the one whose exemplar neighbourhood is nearest to the output's
   current neighbourhood.
4. The similarity sets are exact k-nearest neighbours of the PCA vectors,
   found with faiss' flat (BLAS) search on all but the finest level; the
   finest level inherits its parent's sets (refined ×2), which avoids the
   one large all-pairs search.  With ``k`` candidates per neighbour the
   per-pixel cost is a 9k-candidate comparison instead of a tree query —
   the role the paper's k-d tree plays, batched.

Heights are never quantized: values are copied from the float exemplar, so
the output is in the exemplar's units and ``height[i, j] ==
exemplar[coords[i, j]]`` exactly.  Extra channels (albedo, ...) are gathered
through the same coordinate map.  With ``tileable=True`` every output-side
neighbourhood wraps around the borders, so the result repeats without seams.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ._core import Synthesizer, synthesize_coords

__all__ = ["synthesize_height", "HeightSynthResult", "DEFAULT_OPTIONS"]

#: Defaults of the tuning options of :func:`synthesize_height`.
DEFAULT_OPTIONS: dict = {
    "levels": None,          # pyramid levels; None: coarsest exemplar >= min_coarse px
    "min_coarse": 24,        # smallest coarsest-level exemplar side, px (when levels is None)
    "max_levels": 4,
    "radius": 2,             # current-level window radius (5×5) on the finer levels
    "coarse_radius": 3,      # window radius on the coarsest level (7×7)
    "guide_radius": 1,       # coarser-level window radius (3×3, step 2)
    "guide_weight": 1.0,     # weight of the coarser-level window
    "k": 2,                  # k-coherence: self + (k-1) similar positions per neighbour
    "passes": (0, 2, 2, 1),  # correction passes per level (coarsest first; last value repeats)
    "coarse_passes": 2,      # correction passes at the coarsest level
    "block": 12,             # block size of the coarsest level's random patchwork, px
    "n_random": 0,           # random candidates per pixel at the coarsest level
    "jitter": (0.0,),        # coordinate jitter amplitude per level after upsampling, px
    "eps_quilt": 0.3,        # tolerance of the coarsest level's block choice
    "eps_coarse": 0.0,       # Efros-Leung tolerance of the coarsest level's correction
    "coherence": 1.0,        # penalty factor for candidates that continue few neighbours' patches
    "eps": 0.0,              # ... at the finer levels (0: always the best match)
    "pca_var": 0.97,         # PCA variance kept
    "pca_max": 8,            # PCA dimensions at most
    "knn_exclude": 3,        # similar positions closer than this (px) are not new candidates
    "exemplar_periodic": False,  # True if the exemplar itself wraps at its borders
    "chunk": 4096,           # pixels per vectorized candidate-evaluation chunk
}

_MIN_EXEMPLAR = 16


@dataclass
class HeightSynthResult:
    """Result of :func:`synthesize_height`.

    Attributes
    ----------
    height : ndarray, shape (h, w), float32
        Synthesized height field, in the exemplar's units.
    coords : ndarray, shape (h, w, 2), int32
        ``(row, col)`` into the exemplar of every output pixel:
        ``height[i, j] == exemplar[coords[i, j, 0], coords[i, j, 1]]``.
    extra : list of ndarray or None
        The ``extra`` arrays gathered through ``coords``: each of shape
        ``(h, w) + e.shape[2:]``, dtype of the input.
    info : dict
        ``timings`` (seconds per stage and ``total``), ``levels``, ``seed``,
        ``tileable``, ``size``, ``exemplar_shape``, ``pca_dims`` and the
        resolved ``options``.
    """

    height: np.ndarray
    coords: np.ndarray
    extra: list | None
    info: dict = field(default_factory=dict)


def _check_size(size) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)) and not isinstance(size, bool):
        hw = (int(size), int(size))
    elif isinstance(size, Sequence) and len(size) == 2 and all(
            isinstance(s, (int, np.integer)) and not isinstance(s, bool) for s in size):
        hw = (int(size[0]), int(size[1]))
    else:
        raise ValueError(f"size must be a positive int or a (height, width) pair of ints, got {size!r}")
    if hw[0] < 1 or hw[1] < 1:
        raise ValueError(f"size must be positive, got {size!r}")
    return hw


def _check_height(height) -> np.ndarray:
    a = np.asarray(height)
    if a.ndim != 2:
        raise ValueError(f"height must be a 2-D array (H, W), got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"height must be a real float (or integer) array, got dtype {a.dtype}")
    if min(a.shape) < _MIN_EXEMPLAR:
        raise ValueError(f"height exemplar must be at least {_MIN_EXEMPLAR}x{_MIN_EXEMPLAR} pixels, "
                         f"got {a.shape[0]}x{a.shape[1]}")
    if not np.all(np.isfinite(a)):
        raise ValueError("height contains NaN or infinite values")
    return a


def _check_extra(extra, shape) -> list | None:
    if extra is None:
        return None
    items = [extra] if isinstance(extra, np.ndarray) else list(extra)
    out = []
    for n, e in enumerate(items):
        e = np.asarray(e)
        if e.ndim < 2 or e.shape[:2] != tuple(shape):
            raise ValueError(f"extra[{n}] must have shape {tuple(shape)} + (...), like the height "
                             f"exemplar, got {e.shape}")
        out.append(e)
    return out


def _auto_levels(ex_shape, out_shape, opts) -> int:
    if opts["levels"] is not None:
        L = int(opts["levels"])
        if L < 1:
            raise ValueError(f"levels must be >= 1, got {L}")
    else:
        L = 1
        while (L < int(opts["max_levels"]) and min(ex_shape) / 2 ** L >= opts["min_coarse"]
               and min(out_shape) / 2 ** L >= 8):
            L += 1
    # A coarse exemplar must still hold a few whole neighbourhoods.
    while L > 1 and min(ex_shape) / 2 ** (L - 1) < 12:
        L -= 1
    return L


def synthesize_height(height: np.ndarray, size, seed: int = 0, tileable: bool = False,
                      extra=None, **options) -> HeightSynthResult:
    """Synthesize a height field statistically like ``height``, of any size.

    Parameters
    ----------
    height : array_like, shape (H, W)
        Exemplar height field (e.g. recovered by height-from-shading), float,
        any units; at least 16×16, finite.  Not assumed periodic (set option
        ``exemplar_periodic=True`` if it is).
    size : int or (int, int)
        Output side in pixels, or ``(h, w)``.
    seed : int
        Random seed; the same inputs and seed give the same output.
    tileable : bool
        Make the output periodic: it can be repeated without seams.
    extra : ndarray or sequence of ndarray, optional
        Arrays of shape ``(H, W, ...)`` aligned with ``height`` (e.g. albedo
        ``(H, W, 3)``), carried along through the coordinate map.
    **options
        Tuning options, see :data:`DEFAULT_OPTIONS` (unknown names raise).

    Returns
    -------
    HeightSynthResult
        ``height`` float32 ``(h, w)`` in the exemplar's units, ``coords``
        int32 ``(h, w, 2)``, ``extra`` (list or None), ``info`` (dict).

    Raises
    ------
    ValueError
        For a non-2-D, non-finite or too small exemplar, a bad ``size``,
        mis-shaped ``extra`` arrays, or unknown options.
    """
    t_start = time.perf_counter()
    ex = _check_height(height)
    out_shape = _check_size(size)
    extra_l = _check_extra(extra, ex.shape)
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}")
    opts = {**DEFAULT_OPTIONS, **options}
    if int(opts["k"]) < 1:
        raise ValueError(f"k must be >= 1, got {opts['k']}")
    try:
        seed_i = int(seed)
    except (TypeError, ValueError):
        raise ValueError(f"seed must be an integer, got {seed!r}") from None

    # Normalize so that the tuning (weights, tolerances) is unit-free; the
    # output copies the original values, so no precision is lost.
    x = ex.astype(np.float64)
    mu, sd = float(x.mean()), float(x.std())
    xn = ((x - mu) / (sd if sd > 1e-12 * max(1.0, abs(mu)) else 1.0)).astype(np.float32)

    L = _auto_levels(ex.shape, out_shape, opts)
    syn = Synthesizer(xn, levels=L, radius=int(opts["radius"]), coarse_radius=int(opts["coarse_radius"]),
                      guide_radius=int(opts["guide_radius"]), guide_weight=float(opts["guide_weight"]),
                      k=int(opts["k"]), pca_var=float(opts["pca_var"]), pca_max=int(opts["pca_max"]),
                      exemplar_periodic=bool(opts["exemplar_periodic"]), knn_exclude=int(opts["knn_exclude"]))
    timings = dict(syn.timings)
    passes = list(np.atleast_1d(opts["passes"]).astype(int))
    jitter = list(np.atleast_1d(opts["jitter"]).astype(float))
    rng = np.random.default_rng(seed_i)
    S = synthesize_coords(syn, out_shape, rng, tileable=bool(tileable), passes=passes,
                          coarse_passes=int(opts["coarse_passes"]), jitter=jitter,
                          eps_coarse=float(opts["eps_coarse"]), eps=float(opts["eps"]),
                          chunk=int(opts["chunk"]), timings=timings, block=int(opts["block"]),
                          n_random=int(opts["n_random"]), eps_quilt=float(opts["eps_quilt"]),
                          coherence=float(opts["coherence"]))
    rows, cols = np.divmod(S.astype(np.int64), ex.shape[1])
    coords = np.stack([rows, cols], axis=-1).astype(np.int32)
    out_h = ex[rows, cols].astype(np.float32)
    extra_out = None if extra_l is None else [e[rows, cols] for e in extra_l]
    timings["total"] = time.perf_counter() - t_start
    info = {
        "timings": timings,
        "levels": L,
        "seed": seed_i,
        "tileable": bool(tileable),
        "size": out_shape,
        "exemplar_shape": tuple(ex.shape),
        "pca_dims": [lv.F.shape[1] for lv in syn.levels],
        "options": opts,
    }
    return HeightSynthResult(height=out_h, coords=coords, extra=extra_out, info=info)
