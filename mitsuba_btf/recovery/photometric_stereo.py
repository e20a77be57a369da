"""Woodham's least-squares photometric stereo (the baseline, and the initial guess of ``hfs``).

Per pixel, the scaled normal ``g = ρ n`` minimises ``Σ_k w_k (L_k · g − I_k)²``
over the images ``k``: with ``w ≡ 1`` this is Woodham (1980); with the
outlier weights of :mod:`mitsuba_btf.recovery.weights` it is the robust
variant used to start the height-from-shading solver.  :func:`woodham_robust` is
per-pixel outlier rejection: each pixel is fitted again without its darkest
image where that is a cast shadow, or else its brightest where that is a
highlight (after the four-light rule of Coleman & Jain 1982) — the second
baseline of ``recover`` (``method="ps-robust"``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["woodham", "woodham_robust"]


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


def woodham_robust(images: np.ndarray, lights: np.ndarray, min_nz: float = 0.05,
                   shadow_ratio: float = 0.5, highlight_ratio: float = 1.25, kappa: float = 5.0,
                   floor: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """:func:`woodham` with per-pixel outlier rejection: at most one image per pixel left out.

    A pixel is a candidate where the least-squares fit of all its ``K`` images leaves a residual
    (norm over the images) above ``kappa`` times the set's median one.  For every image ``k``, the
    fit of the other ``K - 1`` predicts it (``p_k``) and ``q_k = I_k / p_k`` says how far it
    departs.  Per candidate pixel, the darkest image is a cast shadow if
    its ``q_k`` is below ``shadow_ratio``; failing that, the brightest is a highlight if its ``q_k``
    is above ``highlight_ratio``.  That image gets weight 0 and the pixel is fitted again from the
    others; a pixel with neither keeps all its images.  Shadows are found reliably (a cast shadow
    is near black).  Highlights are not always: with four lights in a ring (the automatic choice's
    usual pick) one outlier is ambiguous — a highlight in one image fits exactly as well as shadows
    in the two images beside it, and the residuals of the fit of all four are equal — so a pixel
    whose darkest image falls below ``shadow_ratio`` of its prediction is read as shadowed.
    Needs ``K >= 4`` (with three images nothing can be left out: plain Woodham).

    Parameters
    ----------
    images, lights, min_nz
        As :func:`woodham`.
    shadow_ratio, highlight_ratio : float
        Thresholds on ``q_k`` (as :func:`mitsuba_btf.recovery.weights.classify_pixels`'s).
    kappa : float
        Candidate pixels' residual, in medians of the set's.
    floor : float
        Predictions are floored at this (the images' scale), so that ``q_k`` stays finite.

    Returns
    -------
    normals, albedo
        As :func:`woodham`.
    """
    I = np.asarray(images, dtype=np.float64)
    L = np.asarray(lights, dtype=np.float64)
    K = len(I)
    if K < 4:
        return woodham(I, L, min_nz=min_nz)
    Iv = I.reshape(K, -1)
    q = np.empty_like(Iv)
    for k in range(K):
        others = np.arange(K) != k
        q[k] = Iv[k] / np.maximum(L[k] @ (np.linalg.pinv(L[others]) @ Iv[others]), floor)
    # Only pixels the fit of all K images misses by far more than is usual for the set are
    # candidates: noise and model error alone must not cost a pixel one of its few images.
    residual = np.linalg.norm(Iv - L @ (np.linalg.pinv(L) @ Iv), axis=0)
    suspect = residual > kappa * np.median(residual)
    dark, bright = np.argmin(Iv, axis=0), np.argmax(Iv, axis=0)
    cols = np.arange(Iv.shape[1])
    shadow = suspect & (q[dark, cols] < shadow_ratio)
    high = suspect & (q[bright, cols] > highlight_ratio)
    pick = np.where(shadow, dark, bright)
    reject = shadow | high
    weights = np.ones_like(Iv)
    weights[pick[reject], cols[reject]] = 0.0
    return woodham(I, L, weights.reshape(I.shape), min_nz=min_nz)
