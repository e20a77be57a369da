"""Stationarity diagnostics: whether a recovered height field is one texture, and where it is most so."""

from __future__ import annotations

import numpy as np

from ._checks import _as_field, _check_finite, _is_int

__all__ = ["STATIONARY_DETAIL_SPREAD", "MIN_SPREAD_SIZE", "detail_spread", "most_uniform_square"]

#: :func:`detail_spread` above which an exemplar is not a stationary texture.  The
#: capture simulator's four materials give 0.03-0.12 on 128² crops (their roughness
#: differs between tiles by sampling alone); the recovered PSM rock gives 0.42, the
#: cat figurine 0.71.
STATIONARY_DETAIL_SPREAD = 0.3

#: Smallest side, pixels, that :func:`detail_spread` measures with its default 4 × 4 tiles
#: (tiles of fewer than 8 × 8 pixels have too few pixels for a roughness).
MIN_SPREAD_SIZE = 32
_MIN_TILE_PX = 8

def detail_spread(height: np.ndarray, tiles: int = 4, sigma_px: float = 2.0) -> float:
    """How unevenly the fine relief of a height field is spread over it.

    Non-parametric synthesis assumes a stationary exemplar: every region a
    sample of one texture.  A recovered field that mixes smooth and rough
    regions (an object rather than a material patch, or a photo whose
    recovery failed in places) is cut into patches that mix both, so the
    output describes neither.  This measures it: the coefficient of variation
    (std / mean) of the fine-detail roughness — the std of ``height`` minus
    its Gaussian blur — over a ``tiles × tiles`` grid.  Compare with
    :data:`STATIONARY_DETAIL_SPREAD`.

    Parameters
    ----------
    height : ndarray, shape (H, W)
        Heights, any units (the measure is scale free); detrend first
        (:func:`polynomial_trend`).
    tiles : int
        Tiles per side, >= 2; each must hold at least 8×8 pixels.
    sigma_px : float
        Blur scale in pixels that separates the fine detail, > 0.

    Returns
    -------
    float
        0 for a uniformly rough (or a flat) field; larger when some tiles
        are much rougher than others.
    """
    from scipy import ndimage

    z = _as_field(height)
    if not _is_int(tiles) or tiles < 2:
        raise ValueError(f"tiles must be an int >= 2, got {tiles!r}")
    if min(z.shape) < _MIN_TILE_PX * tiles:
        raise ValueError(f"{tiles}x{tiles} tiles need a height field of at least {_MIN_TILE_PX * tiles}² pixels, "
                         f"got {z.shape[0]}x{z.shape[1]}")
    if not sigma_px > 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px!r}")
    _check_finite(z)
    detail = z - ndimage.gaussian_filter(z, float(sigma_px), mode="reflect")
    H, W = z.shape
    rough = np.array([detail[i * H // tiles:(i + 1) * H // tiles, j * W // tiles:(j + 1) * W // tiles].std()
                      for i in range(tiles) for j in range(tiles)])
    mean = float(rough.mean())
    scale = float(np.abs(z - z.mean()).max())  # relative to the field's own relief: offsets and units drop out
    return 0.0 if mean <= 1e-12 * scale else float(rough.std() / mean)


def most_uniform_square(height: np.ndarray, side: int, step: int | None = None) -> tuple[int, int, float]:
    """The ``side × side`` square of a height field whose :func:`detail_spread` is smallest.

    Where to crop a mixed sample so that what is left is closest to one
    stationary texture.

    Parameters
    ----------
    height : ndarray, shape (H, W)
        Heights, any units (detrended).
    side : int
        Side of the square, pixels; from :data:`MIN_SPREAD_SIZE` to ``min(H, W)``.
    step : int, optional
        Spacing of the candidate corners, pixels (default ``max(1, side // 12)``).

    Returns
    -------
    (row, col, spread) : (int, int, float)
        Top-left corner of the square, pixels, and its ``detail_spread``.
    """
    z = _as_field(height)
    if not _is_int(side) or not MIN_SPREAD_SIZE <= side <= min(z.shape):
        raise ValueError(f"side must be an int from {MIN_SPREAD_SIZE} to {min(z.shape)}, got {side!r}")
    step = max(1, side // 12) if step is None else step
    if not _is_int(step) or step < 1:
        raise ValueError(f"step must be a positive int, got {step!r}")
    rows = sorted(set(range(0, z.shape[0] - side + 1, step)) | {z.shape[0] - side})
    cols = sorted(set(range(0, z.shape[1] - side + 1, step)) | {z.shape[1] - side})
    spread, r, c = min((detail_spread(z[r:r + side, c:c + side]), r, c) for r in rows for c in cols)
    return int(r), int(c), float(spread)
