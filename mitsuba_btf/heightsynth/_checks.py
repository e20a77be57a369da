"""Argument checks shared by the public functions of :mod:`mitsuba_btf.heightsynth`."""

from __future__ import annotations

import numpy as np


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _as_field(height) -> np.ndarray:
    """``height`` as a float64 2-D array (the check every public function of the package makes)."""
    z = np.asarray(height, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"height must be a 2-D array (H, W), got shape {z.shape}")
    return z


def _check_finite(z: np.ndarray) -> None:
    if not np.all(np.isfinite(z)):
        raise ValueError("height contains NaN or infinite values")
