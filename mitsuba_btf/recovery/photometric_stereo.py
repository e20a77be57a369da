"""Woodham's least-squares photometric stereo (the baseline, and the initial guess of ``hfs``).

Per pixel, the scaled normal ``g = ρ n`` minimises ``Σ_k w_k (L_k · g − I_k)²``
over the images ``k``: with ``w ≡ 1`` this is Woodham (1980); with the
outlier weights of :mod:`mitsuba_btf.recovery.weights` it is the robust
variant used to start the height-from-shading solver.
"""

from __future__ import annotations

import numpy as np

__all__ = ["woodham"]


def woodham(images: np.ndarray, lights: np.ndarray, weights: np.ndarray | None = None,
            min_nz: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Normals and albedo by (weighted) least squares.

    Parameters
    ----------
    images : ndarray, shape ``(K, H, W)``
        Intensities, ``I = ρ max(n · L, 0)`` in the model.
    lights : ndarray, shape ``(K, 3)``
        Unit light vectors, material frame.
    weights : ndarray, shape ``(K, H, W)``, optional
        Per-pixel weights; pixels where fewer than three images keep weight
        get a small ridge so that the solve stays defined.
    min_nz : float
        Normals are kept at least this far above the horizon (``n_z``):
        least squares can tip shadowed pixels over, which integration cannot use.

    Returns
    -------
    normals : ndarray, shape ``(H, W, 3)``
        Unit normals, material frame.
    albedo : ndarray, shape ``(H, W)``
        ``|g|``, in the images' scale.
    """
    I = np.asarray(images, dtype=np.float64)
    L = np.asarray(lights, dtype=np.float64)
    K, H, W = I.shape
    Iv = I.reshape(K, -1)
    if weights is None:
        g = np.linalg.pinv(L) @ Iv  # (3, N)
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(K, -1)
        A = np.einsum("kn,ki,kj->nij", w, L, L)
        b = np.einsum("kn,kn,ki->ni", w, Iv, L)
        ridge = 1e-6 * np.maximum(np.trace(A, axis1=1, axis2=2), 1e-12)
        A += ridge[:, None, None] * np.eye(3)
        g = np.linalg.solve(A, b[..., None])[..., 0].T
    g = g.T.reshape(H, W, 3)
    rho = np.linalg.norm(g, axis=-1)
    n = np.where(rho[..., None] > 1e-12, g / np.maximum(rho, 1e-12)[..., None], np.array([0.0, 0.0, 1.0]))
    if min_nz is not None:
        nz = n[..., 2]
        low = nz < min_nz
        if np.any(low):
            t = np.hypot(n[..., 0], n[..., 1])
            s = np.sqrt(1.0 - min_nz ** 2) / np.maximum(t, 1e-12)
            n = np.where(low[..., None], np.stack([n[..., 0] * s, n[..., 1] * s, np.full_like(nz, min_nz)], -1), n)
    return n, rho
