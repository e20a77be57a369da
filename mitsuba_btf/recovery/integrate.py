"""Heights from a slope or normal field: least-squares (DCT-Poisson) integration.

Used by the photometric-stereo baseline (Woodham normals → heights) and to
turn photometric-stereo normals into the initial height field of the
height-from-shading solver.  The height-from-shading method itself never
integrates normals.

The slopes, given per pixel, are averaged onto the half-pixel links between
neighbours and the heights minimise the squared differences to them with
free (Neumann) borders, which a type-II DCT diagonalises (Simchony,
Chellappa & Shao 1990).  Unlike Frankot–Chellappa this does not assume the
patch is periodic.
"""

from __future__ import annotations

import numpy as np
from scipy.fft import dctn, idctn

__all__ = ["integrate_slopes", "integrate_normals", "remove_plane"]


def integrate_slopes(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Heights ``(H, W)`` (pixel units, mean 0) whose slopes best match ``p = ∂z/∂x``, ``q = ∂z/∂y``.

    Parameters
    ----------
    p, q : ndarray, shape ``(H, W)``
        Slopes in the material frame (``y`` up, against the rows).
    """
    p = np.asarray(p, dtype=np.float64)
    gr = -np.asarray(q, dtype=np.float64)  # ∂z/∂row
    H, W = p.shape
    fc = 0.5 * (p[:, 1:] + p[:, :-1])  # z[:, j+1] - z[:, j]
    fr = 0.5 * (gr[1:, :] + gr[:-1, :])  # z[i+1, :] - z[i, :]
    # Right-hand side Dᵀf of the normal equations DᵀD z = Dᵀf.
    b = np.zeros((H, W))
    b[:, :-1] -= fc
    b[:, 1:] += fc
    b[:-1, :] -= fr
    b[1:, :] += fr
    lam_c = 2.0 - 2.0 * np.cos(np.pi * np.arange(W) / W)
    lam_r = 2.0 - 2.0 * np.cos(np.pi * np.arange(H) / H)
    denom = lam_r[:, None] + lam_c[None, :]
    denom[0, 0] = 1.0
    bh = dctn(b, type=2, norm="ortho")
    zh = bh / denom
    zh[0, 0] = 0.0
    return idctn(zh, type=2, norm="ortho")


def integrate_normals(normals: np.ndarray, mask: np.ndarray | None = None, max_slope: float = 20.0) -> np.ndarray:
    """Heights ``(H, W)`` (pixel units, mean 0 over ``mask``) of unit normals ``(H, W, 3)``.

    Slopes ``-n_x / n_z``, ``-n_y / n_z`` are clipped to ``±max_slope``
    (normals near the horizon) and set to 0 outside ``mask``.
    """
    n = np.asarray(normals, dtype=np.float64)
    nz = np.maximum(n[..., 2], 1e-3)
    p = np.clip(-n[..., 0] / nz, -max_slope, max_slope)
    q = np.clip(-n[..., 1] / nz, -max_slope, max_slope)
    if mask is not None:
        p = np.where(mask, p, 0.0)
        q = np.where(mask, q, 0.0)
    z = integrate_slopes(p, q)
    return z - (z[mask].mean() if mask is not None and mask.any() else z.mean())


def remove_plane(z: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Heights minus their least-squares plane ``a x + b y + c`` (fitted over ``mask``).

    The material frame's mean plane is ``z = 0``; a recovered field can carry
    a tilt from a small bias of its mean slope, which matters wherever the
    absolute height is used (parallax).
    """
    z = np.asarray(z, dtype=np.float64)
    H, W = z.shape
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    A = np.stack([x.ravel(), y.ravel(), np.ones(z.size)], axis=1)
    sel = np.ones(z.size, bool) if mask is None else np.asarray(mask, bool).ravel()
    c = np.linalg.lstsq(A[sel], z.ravel()[sel], rcond=None)[0]
    return z - (A @ c).reshape(H, W)
