"""Height-field conventions shared by every stage: texel ↔ surface point, normals.

A height field ``h`` of shape ``(H, W)`` holds heights in units of the pixel
spacing.  Texel ``(col, row)`` is the surface point
``(col + 0.5, H - row - 0.5, h[row, col])`` in the material frame of
:mod:`mitsuba_btf.directions` (x right along columns, y up against rows,
z = mean surface normal).
"""

from __future__ import annotations

import os

import numpy as np

#: Smallest side of a height field any stage accepts, pixels.
MIN_HEIGHT_SIZE = 8


def check_height(height, min_size: int = MIN_HEIGHT_SIZE) -> np.ndarray:
    """The one validation of a height field: a finite, real 2-D array at least ``min_size`` on a side.

    Returns it as float32 ``(H, W)``; raises ``ValueError`` naming the problem.
    """
    a = np.asarray(height)
    if a.ndim != 2:
        raise ValueError(f"height must be a 2-D array (H, W), got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"height must be a real-valued (float) array, got dtype {a.dtype}")
    if min(a.shape) < min_size:
        raise ValueError(f"height field must be at least {min_size}x{min_size} pixels, got {a.shape[1]}x{a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError("height contains NaN or infinite values")
    return a.astype(np.float32, copy=False)


def load_height(height, min_size: int = MIN_HEIGHT_SIZE) -> np.ndarray:
    """A height field from an array or an image file (its first channel), checked by :func:`check_height`.

    Raises :class:`mitsuba_btf.errors.InputError` naming the file.
    """
    from .errors import InputError
    is_path = isinstance(height, (str, os.PathLike))
    if is_path:
        from .io.images import read_image
        h = read_image(height)
    else:
        h = np.asarray(height)
    if h.ndim == 3:
        h = h[..., 0]
    try:
        return check_height(h, min_size)
    except ValueError as e:
        raise InputError(height if is_path else None, str(e)) from None


def load_albedo(albedo, height_shape) -> np.ndarray:
    """An albedo map from an array or an image file, checked against its height field's ``(H, W)``.

    Returns float32 ``(H, W[, C])``; raises :class:`mitsuba_btf.errors.InputError`
    naming the file when its size is not the height field's or a value is not finite.
    """
    from .errors import InputError
    is_path = isinstance(albedo, (str, os.PathLike))
    if is_path:
        from .io.images import read_image
        a = read_image(albedo)
    else:
        a = np.asarray(albedo, dtype=np.float32)
    where = albedo if is_path else None
    if a.ndim not in (2, 3) or a.shape[:2] != tuple(height_shape):
        raise InputError(where, f"albedo {'x'.join(map(str, a.shape[1::-1]))} differs from the height field "
                                f"{height_shape[1]}x{height_shape[0]}")
    if not np.all(np.isfinite(a)):
        raise InputError(where, "albedo contains NaN or infinite values")
    return a.astype(np.float32, copy=False)


def height_gradients(height: np.ndarray, periodic: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference slopes ``(dz/dx, dz/dy)`` in the material frame (dimensionless).

    ``dz/dy`` accounts for rows running against +y.  ``periodic`` wraps at the
    borders (the built-in materials are periodic); otherwise one-sided
    differences are used there.
    """
    h = np.asarray(height, dtype=np.float64)
    if periodic:
        dx = 0.5 * (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1))
        dy = 0.5 * (np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0))
    else:
        dx = np.gradient(h, axis=1)
        dy = -np.gradient(h, axis=0)
    return dx, dy


def normals_from_height(height: np.ndarray, periodic: bool = True) -> np.ndarray:
    """Unit normals ``(H, W, 3)`` (x, y, z in the material frame) of a height field."""
    dx, dy = height_gradients(height, periodic)
    n = np.stack([-dx, -dy, np.ones_like(dx)], axis=-1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def angular_error_deg(n1: np.ndarray, n2: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean angle in degrees between two normal maps ``(H, W, 3)`` (optionally over a mask)."""
    a = np.asarray(n1, dtype=np.float64)
    b = np.asarray(n2, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))
    return float(ang[mask].mean() if mask is not None else ang.mean())


def shaded_relief(height: np.ndarray, light_deg: tuple = (45.0, 135.0)) -> np.ndarray:
    """A gray hill-shade of a height field in [0, 1] (light from the upper left by default).

    ``light_deg`` is the light's (θ, φ) in degrees in the material frame.
    """
    n = normals_from_height(height)
    t, p = np.radians(light_deg[0]), np.radians(light_deg[1])
    L = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
    return np.clip(n @ L, 0.0, 1.0).astype(np.float32)
