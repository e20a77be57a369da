"""The per-pixel weights of Eq. 5: pixel classes α_k(i, j) and edge-adaptive smoothness λ(i, j).

Pixel classification (paper Sec. 4.2, "Classification of pixels")
-----------------------------------------------------------------
Each pixel of each image is *normal*, *shadow* or *highlight*.  Shadow and
highlight pixels are outliers of the Lambertian model: given the current fit
(normals ``n``, albedo ``ρ``) the relative residual
``e = I / ρ − n · L`` (units of a cosine) is compared against a robust
scale, ``σ = 1.4826 · median |e − median e|`` over all pixels and images
(the MAD, which is unaffected by up to half of the pixels being outliers).
``e < −κσ`` (darker than Lambertian: a cast shadow) is a shadow pixel,
``e > κσ`` (brighter: a highlight) a highlight pixel, provided the pixel is
also clearly darker (brighter) than predicted in ratio; where the fit itself
predicts ``n · L ≤ 0`` (an attached shadow) and the pixel is dark, it is a
shadow pixel too, because the unclamped reflectance of Eq. 4 cannot model
it.  Outliers get the weight ``outlier_weight`` (small, not zero, so that
every pixel still pulls a little).  Fitting and classifying alternate
(fit, find outliers, re-weight) with a threshold κ that starts loose and
tightens over the rounds (:class:`~mitsuba_btf.recovery.methods.HFSParams`),
so that an early, still wrong fit cannot brand the pixels that contradict
it as outliers and so lock itself in.

Before any fit, :func:`dark_pixels` gives a first guess of the shadow pixels
from the images alone.

Edge-adaptive smoothness (paper Sec. 4.2, "Geometry smoothness")
----------------------------------------------------------------
``λ(i, j) = λ · max(floor, 1 / (1 + (g / g₀)²))`` where ``g`` is the mean
over the images of the gradient magnitude of the log intensity (so edges of
a dark and a bright image count alike) and ``g₀ = edge_scale · median g``.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, gaussian_gradient_magnitude

from .hfs import footprint_filter

__all__ = ["NORMAL", "SHADOW", "HIGHLIGHT", "dark_pixels", "classify_pixels", "pixel_weights",
           "intensity_edges", "edge_weights", "robust_scale"]

NORMAL, SHADOW, HIGHLIGHT = 0, 1, 2


def robust_scale(x: np.ndarray) -> float:
    """``1.4826 · MAD`` of a sample: the standard deviation for Gaussian inliers."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def dark_pixels(images: np.ndarray, lights: np.ndarray, mask: np.ndarray | None = None,
                tau: float = 0.25) -> np.ndarray:
    """First guess of shadow pixels from the images alone, ``(K, H, W)`` bool.

    A pixel is dark in image ``k`` when ``I_k / cos θ_k`` (the intensity a
    flat texel of the same albedo would have under a frontal light) is below
    ``tau`` times its median over the images, or when it is practically
    black (below 10⁻³ of the brightest level in the set).

    Parameters
    ----------
    images : ndarray, shape ``(K, H, W)``
    lights : ndarray, shape ``(K, 3)``
    mask : ndarray of bool ``(H, W)``, optional
        Pixels to consider; others are returned False.
    tau : float
    """
    I = np.asarray(images, dtype=np.float64)
    cos = np.maximum(np.asarray(lights, dtype=np.float64)[:, 2], 0.1)
    norm = I / cos[:, None, None]
    ref = np.median(norm, axis=0)
    sel = norm[:, mask] if mask is not None else norm
    top = float(np.percentile(sel, 99.0)) if sel.size else 0.0
    dark = (norm < tau * ref[None]) | (I <= 1e-3 * top)
    if mask is not None:
        dark &= mask[None]
    return dark


def classify_pixels(images: np.ndarray, lights: np.ndarray, normals: np.ndarray, albedo: np.ndarray,
                    mask: np.ndarray | None = None, kappa: float = 3.0, dilate: int = 0,
                    shadow_ratio: float = 0.6, highlight_ratio: float = 1.5,
                    min_sigma: float = 0.02, footprint: float = 0.0) -> np.ndarray:
    """Label every pixel of every image NORMAL, SHADOW or HIGHLIGHT against a Lambertian fit.

    Parameters
    ----------
    images : ndarray, shape ``(K, H, W)``
    lights : ndarray, shape ``(K, 3)``
    normals : ndarray, shape ``(H, W, 3)``
        Current unit normals.
    albedo : ndarray, shape ``(H, W)``
        Current albedo in the images' scale.
    mask : ndarray of bool ``(H, W)``, optional
        Pixels outside are labelled NORMAL (their weight is 0 anyway).
    kappa : float
        Outlier threshold in robust standard deviations.
    dilate : int
        Grow shadow and highlight regions by this many pixels (their soft
        borders are not Lambertian either).
    shadow_ratio, highlight_ratio : float
        An outlier must also be below ``shadow_ratio`` (above
        ``highlight_ratio``) times the Lambertian prediction: with a few
        images the fit nearly interpolates them, the residuals' spread is
        small, and a residual test alone would flag ordinary model error.
    min_sigma : float
        Floor of the robust scale (cosine units), for the same reason.
    footprint : float
        The prediction ``ρ n · L`` is seen through this pixel footprint
        (:func:`mitsuba_btf.recovery.hfs.footprint_filter`), as in the energy.

    Returns
    -------
    ndarray of uint8, shape ``(K, H, W)``
    """
    I = np.asarray(images, dtype=np.float64)
    R = np.einsum("hwc,kc->khw", np.asarray(normals, dtype=np.float64), np.asarray(lights, dtype=np.float64))
    rho = np.maximum(np.asarray(albedo, dtype=np.float64), 1e-6)
    if footprint:
        R = footprint_filter(rho[None] * R, footprint) / rho[None]
    rel = I / rho[None]
    e = rel - R
    inside = np.ones(I.shape[1:], bool) if mask is None else np.asarray(mask, bool)
    lit = (R > 0) & inside[None]
    sigma = max(robust_scale(e[lit]), min_sigma)
    shadow = (lit & (e < -kappa * sigma) & (rel < shadow_ratio * R)) | \
             ((R <= 0) & inside[None] & (rel < kappa * sigma))
    high = lit & (e > kappa * sigma) & (rel > highlight_ratio * R)
    if dilate > 0:
        st = np.ones((3, 3), bool)
        shadow = np.stack([binary_dilation(a, st, iterations=dilate) for a in shadow]) & inside[None]
        high = np.stack([binary_dilation(a, st, iterations=dilate) for a in high]) & inside[None]
    labels = np.zeros(I.shape, dtype=np.uint8)
    labels[high] = HIGHLIGHT
    labels[shadow] = SHADOW
    return labels


def pixel_weights(labels: np.ndarray, mask: np.ndarray | None = None, outlier_weight: float = 0.02) -> np.ndarray:
    """α_k(i, j) of Eq. 5: 1 for NORMAL pixels, ``outlier_weight`` for the others, 0 outside ``mask``."""
    a = np.where(np.asarray(labels) == NORMAL, 1.0, float(outlier_weight))
    if mask is not None:
        a = a * np.asarray(mask, bool)[None]
    return a


def _log_images(images: np.ndarray) -> np.ndarray:
    I = np.asarray(images, dtype=np.float64)
    return np.log(np.maximum(I, 1e-3 * max(float(I.max()), 1e-12)))


def intensity_edges(images: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """Mean over the images of the log-intensity gradient magnitude, ``(H, W)`` (per pixel)."""
    return np.mean([gaussian_gradient_magnitude(g, sigma, mode="nearest") for g in _log_images(images)], axis=0)


def edge_weights(edges: np.ndarray, mask: np.ndarray | None = None, edge_scale: float = 2.0,
                 floor: float = 0.1) -> np.ndarray:
    """Relative regularisation weight in ``[floor, 1]``, ``(H, W)``: ``max(floor, 1 / (1 + (g / g₀)²))``.

    Parameters
    ----------
    edges : ndarray ``(H, W)``
        Edge strength ``g`` (:func:`intensity_edges`).
    mask : ndarray of bool ``(H, W)``, optional
        The median edge strength is taken inside it.
    edge_scale : float
        ``g₀ = edge_scale · median g``: edges that strong halve the weight.
    floor : float
        Smallest relative weight.
    """
    g = np.asarray(edges, dtype=np.float64)
    ref = float(np.median(g[mask] if mask is not None and np.any(mask) else g))
    g0 = max(edge_scale * ref, 1e-12)
    return np.maximum(floor, 1.0 / (1.0 + (g / g0) ** 2))
