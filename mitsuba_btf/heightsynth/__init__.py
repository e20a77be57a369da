"""Height-field synthesis (paper Sec. 5): a new height field of any size from a recovered one.

Liu, Yu & Shum (2001, Sec. 5) treat the recovered height field as a gray
image and synthesize it with "an accelerated version of the non-parametric
sampling method [Efros & Leung 1999], much similar to the multi-resolution
algorithm in [Wei & Levoy 2000]", the patch matching sped up by a k-d tree.
We keep that model — an MRF texture whose pixels are copied from the
exemplar position whose multi-resolution neighbourhood matches best — but
choose a *parallel* synthesis order, so that numpy can batch the work: a
sequential scan-line order needs 512² = 262k dependent queries (~35 µs each
even with faiss' exact search, i.e. ~9 s), far from the 1.5 s target.

Algorithm — coordinate synthesis after Lefebvre & Hoppe, "Parallel
controllable texture synthesis" (SIGGRAPH 2005), with the k-coherence
candidates of Tong et al., "Synthesis of bidirectional texture functions on
arbitrary surfaces" (SIGGRAPH 2002):

1. Gaussian pyramid of the normalized float exemplar (3 levels for 200²:
   the coarsest exemplar keeps >= 32 px).
2. Neighbourhood vectors (Wei & Levoy 2000) of every exemplar position: the
   5×5 window of its level (7×7 on the coarsest) plus a 3×3, step-2 window
   of the coarser level upsampled to this one — a neighbourhood spans the
   current and the coarser level.  PCA keeps 99 % of the variance (at most
   16 dimensions).
3. The output is a map of exemplar *coordinates*.  Coarsest level: image
   quilting without the cut (Efros & Freeman 2001) gives a coherent start.
   Each finer level: every pixel inherits its parent's coordinate ×2 plus its
   child offset (coherent upsampling, L&H Sec. 3.1).
4. On every level, correction passes (L&H Sec. 3.3), each in 4 interleaved
   sub-passes: a pixel picks, among the candidates proposed by its 3×3
   neighbours — each neighbour's own patch continued, and its k−1 most
   similar exemplar positions, shifted back by the neighbour's offset — the
   one whose neighbourhood is nearest, with penalties for candidates that
   continue few neighbours' patches (coherence, as in Hertzmann et al.'s
   image analogies) and for over-used exemplar positions (keeps the
   histogram and avoids repetition).  Pixels inside a coherent patch that
   already match are skipped.
5. Similarity sets are exact k-nearest neighbours (faiss flat search) on the
   coarsest level and are refined ×2 to the finer levels; on the finest level
   only the neighbours' own patches are candidates (they win ~99 % there).
   This batched candidate evaluation plays the role of the paper's k-d tree.
6. Seams: the final heights are an edge-preserving vote of the overlapping
   patches (Kwatra et al. 2005's averaging step, range-weighted), which only
   changes pixels on seams, followed by a screened fix in the curvature
   domain: every pixel gets the second differences of its own source, so
   the local shape around each pixel — what LBP codes and shading see — is
   a real exemplar shape, seams included, while the steps between patches
   become smooth transitions (``seam_order=1`` instead makes the height
   differences across a seam the mean of the two patches' slopes: the
   gradient-domain stitching of Pérez et al. 2003).  Last, a monotone remap
   onto the exemplar's value distribution (histogram matching, Heeger &
   Bergen 1995) undoes the selection's drift of the histogram without
   changing any ordinal statistic.  ``seam_blend=0, seam_poisson=None,
   match_histogram=False`` keeps pure copies.

Cost: ~0.7 s for 200² → 512² on 2 cores (numpy + faiss, single-threaded
numpy), linear in the output area.

Limitation (``scripts/bench_synth_height.py``): about 40 % of the output
pixels lie within 2 px of a seam.  There the LBP codes of stony or
loop-like textures (pebbles, terrycloth) still differ from their sources',
so LBP histograms stay ~2.4× further from ground truth than two real
instances are, although the *sources'* codes match ground truth; and a
200² exemplar is reused ~6.5× in a 512² output, so patches copied twice
at one offset lift the long-lag autocorrelation of a fine, uncorrelated
texture (terrycloth) above its tiny spread between real instances.

Heights are never quantized: values come from the float exemplar, so the
output is in the exemplar's units; with ``seam_blend=0, seam_poisson=None,
match_histogram=False`` ``height[i, j] == exemplar[coords[i, j]]`` exactly
(the seam fixes change heights near seams, by amounts that decay within a
few pixels of them; the histogram remap is monotone and small).  Extra
channels (albedo, ...) are gathered through the same coordinate map, always
exactly.  With ``tileable=True`` every output-side neighbourhood wraps around
the borders, so the result repeats without seams.

Modules: this one holds the API (:func:`synthesize_height` and its options);
:mod:`._core` the algorithm; :mod:`.detrend` the polynomial trend removed
before synthesis; :mod:`.stationarity` the diagnostics of a non-stationary
exemplar; :mod:`.files` the coordinate map's file output.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..surface import check_height
from ._checks import _is_int
from .detrend import MAX_DETREND_ORDER, check_detrend, polynomial_trend
from .files import write_coords
from .stationarity import MIN_SPREAD_SIZE, STATIONARY_DETAIL_SPREAD, detail_spread, most_uniform_square
from ._core import (ExemplarPyramid, Params, match_histogram, seam_blend, seam_curvature_fix, seam_gradient_fix,
                    seam_pixels, synthesize)

__all__ = ["synthesize_height", "HeightSynthResult", "DEFAULT_OPTIONS", "write_coords", "polynomial_trend",
           "check_detrend", "MAX_DETREND_ORDER", "detail_spread", "most_uniform_square",
           "STATIONARY_DETAIL_SPREAD", "MIN_SPREAD_SIZE", "seam_pixels"]

#: Defaults of the tuning options of :func:`synthesize_height`.
DEFAULT_OPTIONS: dict = {
    "levels": None,          # pyramid levels; None: as many as keep the coarsest exemplar >= min_coarse
    "min_coarse": 32,        # px; see levels
    "max_levels": 4,
    "radius": 2,             # current-level window radius (5×5) on the finer levels
    "coarse_radius": 3,      # window radius on the coarsest level (7×7)
    "guide_radius": 1,       # coarser-level window radius (3×3 at step 2)
    "guide_weight": 1.0,     # weight of the coarser-level window
    "k": 2,                  # k-coherence: each neighbour proposes its patch + (k-1) similar positions
    "finest_k": 1,           # k on the finest level (1: only the neighbours' own patches)
    "passes": (2, 2, 1),     # correction passes per level: coarsest, intermediate levels, finest
    "block": 12,             # quilting block on the coarsest level, coarsest-level px (48 px at 200²→3 levels)
    "eps_quilt": 0.3,        # tolerance of the quilting block choice
    "eps": 0.0,              # Efros-Leung tolerance of the per-pixel choice (0: best match)
    "n_random": 0,           # extra random candidates per pixel on the coarsest level
    "coherence": 3.0,        # penalty factor for candidates continuing few neighbours' patches
    "usage": 1.0,            # penalty factor for over-used exemplar positions
    "pca_var": 0.99,         # PCA variance kept
    "pca_max": 16,           # PCA dimensions at most
    "knn_exclude": 3,        # similar positions closer than this (px) are not new candidates
    "inherit_from": 1,       # levels >= this refine their parent's similarity sets (None: search each)
    "exemplar_periodic": False,  # the exemplar itself wraps at its borders
    "margin": 0,             # exemplar border (px per level) excluded from the candidates
    "window_sigma": None,    # Gaussian fall-off of the current-level window (None: flat)
    "seam_blend": 2,         # seam-vote radius, px (0: output heights are pure copies)
    "seam_range": 0.5,       # range sigma of the seam vote, in exemplar standard deviations
    "seam_poisson": 0.01,    # screened seam fix, weight per pixel (None: off)
    "seam_order": 2,         # seam fix in the curvature (2) or gradient (1) domain
    "match_histogram": True,  # remap the final heights onto the exemplar's value distribution
    "tol": 1e-3,             # skip threshold of the correction, relative to the mean feature energy
    "chunk": 4096,           # pixels per vectorized candidate-evaluation chunk (memory vs. overhead)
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
        ``(row, col)`` into the exemplar of every output pixel.
    extra : list of ndarray or None
        The ``extra`` arrays gathered through ``coords``:
        ``extra[n][i, j] == extra_in[n][coords[i, j, 0], coords[i, j, 1]]``,
        shape ``(h, w) + e.shape[2:]``, dtype of the input.
    info : dict
        ``timings`` (seconds per stage and ``total``; ``activity`` lists, per
        pass, the level and the fractions of pixels evaluated and changed),
        ``levels``, ``exemplar_level_shapes`` (coarsest first), ``passes``
        (per level), ``seed``, ``tileable``, ``size``, ``exemplar_shape``,
        ``pca_dims`` (per level), ``detrend`` and ``trend_std`` (the removed
        trend's standard deviation, height units; 0 without ``detrend``) and
        the resolved ``options``.
    """

    height: np.ndarray
    coords: np.ndarray
    extra: list | None
    info: dict = field(default_factory=dict)


def _check_size(size) -> tuple[int, int]:
    if _is_int(size):
        hw = (int(size), int(size))
    elif isinstance(size, (Sequence, np.ndarray)) and len(size) == 2 and all(_is_int(s) for s in size):
        hw = (int(size[0]), int(size[1]))
    else:
        raise ValueError(f"size must be a positive int or a (height, width) pair of ints, got {size!r}")
    if hw[0] < 1 or hw[1] < 1:
        raise ValueError(f"size must be positive, got {size!r}")
    return hw


def _check_height(height) -> np.ndarray:
    a = np.asarray(height)
    check_height(a, _MIN_EXEMPLAR)
    return a


def _check_extra(extra, shape) -> list | None:
    if extra is None:
        return None
    items = [extra] if isinstance(extra, np.ndarray) else list(extra)
    out = []
    for n, e in enumerate(items):
        e = np.asarray(e)
        if e.ndim < 2 or e.shape[:2] != tuple(shape):
            raise ValueError(f"extra[{n}] must have shape {tuple(shape)} + (...), aligned with the height "
                             f"exemplar, got {e.shape}")
        out.append(e)
    return out


def _resolve(ex_shape, out_shape, opts: dict) -> Params:
    """Check the options and turn them into the core's :class:`Params`."""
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
    pas = [int(v) for v in np.atleast_1d(opts["passes"])]
    if not pas or min(pas) < 0:
        raise ValueError(f"passes must be non-negative ints, got {opts['passes']!r}")
    if L == 1:
        per_level = (pas[0],)
    else:
        mid = pas[1:-1] or [pas[0] if len(pas) == 1 else pas[-1]]
        per_level = tuple([pas[0]] + [mid[min(i, len(mid) - 1)] for i in range(L - 2)] + [pas[-1]])
    for name in ("k", "finest_k", "radius", "coarse_radius", "guide_radius", "block", "pca_max", "chunk"):
        if int(opts[name]) < 1:
            raise ValueError(f"{name} must be >= 1, got {opts[name]!r}")
    inh = opts["inherit_from"]
    return Params(
        levels=L, passes=per_level, radius=int(opts["radius"]), coarse_radius=int(opts["coarse_radius"]),
        guide_radius=int(opts["guide_radius"]), guide_weight=float(opts["guide_weight"]), k=int(opts["k"]),
        block=int(opts["block"]), eps_quilt=float(opts["eps_quilt"]), eps=float(opts["eps"]),
        n_random=int(opts["n_random"]), coherence=float(opts["coherence"]), usage=float(opts["usage"]),
        pca_var=float(opts["pca_var"]), pca_max=int(opts["pca_max"]), knn_exclude=int(opts["knn_exclude"]),
        inherit_from=None if inh is None else int(inh), exemplar_periodic=bool(opts["exemplar_periodic"]),
        margin=None if opts["margin"] is None else int(opts["margin"]),
        window_sigma=None if opts["window_sigma"] is None else float(opts["window_sigma"]),
        tol=float(opts["tol"]), chunk=int(opts["chunk"]), finest_k=int(opts["finest_k"]))


def synthesize_height(height: np.ndarray, size, seed: int = 0, tileable: bool = False,
                      extra=None, detrend: int | None = None, **options) -> HeightSynthResult:
    """Synthesize a height field statistically like ``height``, of any size.

    Parameters
    ----------
    height : array_like, shape (H, W)
        Exemplar height field (e.g. recovered by height-from-shading), real
        valued, any units; at least 16×16, finite.  Not assumed periodic (set
        ``exemplar_periodic=True`` if it is).
    size : int or (int, int)
        Output side in pixels, or ``(h, w)``; any positive size.
    seed : int
        Random seed; the same inputs and seed give the same output.
    tileable : bool
        Make the output periodic, so that it repeats without seams.
    extra : ndarray or sequence of ndarray, optional
        Arrays of shape ``(H, W, ...)`` aligned with ``height`` (e.g. albedo
        ``(H, W, 3)``), carried along through the coordinate map.
    detrend : int, optional
        Subtract the exemplar's :func:`polynomial_trend` of this total degree
        first and synthesize the rest (the output is then mesostructure with
        zero trend).  For height fields recovered from photographs of curved
        objects, whose large-scale shape would otherwise be cut into patches
        and stitched into creases.  ``None`` (default): the exemplar as given.
    **options
        Tuning options, see :data:`DEFAULT_OPTIONS` (unknown names raise).

    Returns
    -------
    HeightSynthResult
        ``height`` float32 ``(h, w)`` in the exemplar's units, ``coords``
        int32 ``(h, w, 2)`` as ``(row, col)`` into the exemplar, ``extra``
        (list or None), ``info`` (dict).

    Raises
    ------
    ValueError
        For a non-2-D, non-real, non-finite or too small exemplar, a bad
        ``size``, a non-integer ``seed``, mis-shaped ``extra`` arrays, or
        unknown or invalid options.
    """
    t_start = time.perf_counter()
    ex = _check_height(height)
    trend_std = 0.0
    if detrend is not None:
        trend = polynomial_trend(ex, detrend)
        trend_std = float(trend.std())
        ex = ex - trend
    out_shape = _check_size(size)
    extra_l = _check_extra(extra, ex.shape)
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)}; known: {sorted(DEFAULT_OPTIONS)}")
    if not _is_int(seed):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    opts = {**DEFAULT_OPTIONS, **options}
    if opts["seam_poisson"] is not None and not float(opts["seam_poisson"]) > 0:
        raise ValueError(f"seam_poisson must be > 0 or None, got {opts['seam_poisson']!r}")
    if opts["seam_order"] not in (1, 2):
        raise ValueError(f"seam_order must be 1 (gradient) or 2 (curvature), got {opts['seam_order']!r}")
    params = _resolve(ex.shape, out_shape, opts)

    # Normalize so that weights and tolerances are unit-free; the output
    # copies the original values, so nothing is lost.
    x = ex.astype(np.float64)
    mu, sd = float(x.mean()), float(x.std())
    flat = sd <= 1e-12 * max(1.0, abs(mu))
    xn = ((x - mu) / (1.0 if flat else sd)).astype(np.float32)

    timings: dict = {}
    t0 = time.perf_counter()
    pyr = ExemplarPyramid(xn, params)
    timings["exemplar"] = time.perf_counter() - t0
    rng = np.random.default_rng(int(seed))
    S = synthesize(pyr, out_shape, rng, bool(tileable), timings)
    rows, cols = np.divmod(S.astype(np.int64), ex.shape[1])
    coords = np.stack([rows, cols], axis=-1).astype(np.int32)
    t0 = time.perf_counter()
    radius = int(opts["seam_blend"])
    if radius > 0 and not flat:
        out_h = seam_blend(x, coords, radius, float(opts["seam_range"]) * sd, bool(tileable),
                           params.exemplar_periodic)
    else:
        out_h = ex[rows, cols].astype(np.float32)
    if opts["seam_poisson"] is not None and not flat:
        if opts["seam_order"] == 2:
            out_h = seam_curvature_fix(x, coords, out_h, float(opts["seam_poisson"]), bool(tileable),
                                       params.exemplar_periodic)
        else:
            out_h = seam_gradient_fix(x, coords, out_h, float(opts["seam_poisson"]), bool(tileable),
                                      params.exemplar_periodic)
    if opts["match_histogram"] and not flat:
        out_h = match_histogram(out_h, x)
    timings["seam_blend"] = time.perf_counter() - t0
    extra_out = None if extra_l is None else [e[rows, cols] for e in extra_l]
    timings["total"] = time.perf_counter() - t_start
    info = {
        "timings": timings,
        "levels": params.levels,
        "exemplar_level_shapes": [lv.E.shape for lv in pyr.levels],
        "passes": list(params.passes),
        "seed": int(seed),
        "tileable": bool(tileable),
        "size": out_shape,
        "exemplar_shape": tuple(ex.shape),
        "pca_dims": [lv.F.shape[1] for lv in pyr.levels],
        "detrend": detrend,
        "trend_std": trend_std,
        "options": opts,
    }
    return HeightSynthResult(height=out_h, coords=coords, extra=extra_out, info=info)
