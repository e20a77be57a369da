"""Detrending: the least-squares polynomial surface a height field's large-scale shape is removed with."""

from __future__ import annotations

import numpy as np

from ._checks import _as_field, _check_finite, _is_int

__all__ = ["MAX_DETREND_ORDER", "check_detrend", "polynomial_trend"]

#: Highest degree of :func:`polynomial_trend`: a trend, not a fit of the texture itself.
MAX_DETREND_ORDER = 8

def check_detrend(order, shape: tuple[int, int]) -> None:
    """Raise ``ValueError`` unless :func:`polynomial_trend` of degree ``order`` suits a field of ``shape``.

    The degree must lie in 0..:data:`MAX_DETREND_ORDER`, and the field must
    hold at least 16 pixels per coefficient, so that the fit stays a trend.
    """
    if not _is_int(order) or not 0 <= order <= MAX_DETREND_ORDER:
        raise ValueError(f"detrend order must be an int from 0 to {MAX_DETREND_ORDER}, got {order!r}")
    terms = (order + 1) * (order + 2) // 2
    n = int(shape[0]) * int(shape[1])
    if 16 * terms > n:
        raise ValueError(f"detrend order {order} needs at least {16 * terms} pixels, the height field has {n}")


def polynomial_trend(height: np.ndarray, order: int) -> np.ndarray:
    """Least-squares polynomial surface of total degree ``order`` through a height field.

    Parameters
    ----------
    height : ndarray, shape (H, W)
        Heights, any units.
    order : int
        Total degree, 0 (the mean) to :data:`MAX_DETREND_ORDER`; 1: a plane,
        2: a quadric.  Higher degrees would fit the texture itself.

    Returns
    -------
    ndarray, shape (H, W), float64
        The trend, in the units of ``height``.  ``height - trend`` is the
        mesostructure when ``height`` also carries the large-scale shape of a
        curved object, or the low-frequency drift that integrating recovered
        normals leaves: the part that breaks the stationarity texture
        synthesis assumes.
    """
    z = _as_field(height)
    check_detrend(order, z.shape)
    _check_finite(z)
    H, W = z.shape
    # Coordinates in [-1, 1] keep the monomials' columns well conditioned.
    y, x = np.meshgrid(np.linspace(-1, 1, H), np.linspace(-1, 1, W), indexing="ij")
    A = np.stack([(x ** i * y ** j).ravel() for i in range(order + 1) for j in range(order + 1 - i)], axis=1)
    c = np.linalg.lstsq(A, z.ravel(), rcond=None)[0]
    return (A @ c).reshape(H, W)
