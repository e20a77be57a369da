"""Per-pixel relighting of a fixed-view photo set: the baselines a BTF's images must beat.

A photo set taken by a fixed camera under ``K`` known distant lights
predicts a photo under a new light by any per-pixel model of the pixel's
response to the light direction.  These are the strongest simple ones of
the field, each fitted by linear least squares per pixel over the given
photos (``lights`` are unit vectors in the material frame, the photos'
values linear):

- ``"woodham"``: ``I = g · l`` (Woodham 1980; ``g = ρ n``), relit as
  ``max(g · l, 0)``;
- ``"ambient"``: ``I = g · l + c``: photometric stereo with a constant
  term for the light a real scene adds (interreflection, ambient);
- ``"ptm"``: a polynomial texture map (Malzbender et al. 2001),
  ``I = a0 lx² + a1 ly² + a2 lx ly + a3 lx + a4 ly + a5``.

:func:`nearest_cosine` is the image-based one: the photo of the nearest
light, times the Lambertian cosine ratio of the new light over its own.
:func:`lambertian` relights given normals and albedo (a recovery's).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BASES", "light_basis", "fit_light_model", "predict_light_model", "nearest_cosine", "lambertian",
           "least_squares_gain"]

#: The per-pixel models :func:`fit_light_model` fits, by name.
BASES = ("woodham", "ambient", "ptm")


def light_basis(lights, basis: str) -> np.ndarray:
    """The design matrix ``(K, P)`` of ``basis`` at unit light vectors ``lights`` ``(K, 3)``."""
    L = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    x, y, z = L[:, 0], L[:, 1], L[:, 2]
    if basis == "woodham":
        return L.copy()
    if basis == "ambient":
        return np.column_stack([x, y, z, np.ones_like(x)])
    if basis == "ptm":
        return np.column_stack([x * x, y * y, x * y, x, y, np.ones_like(x)])
    raise ValueError(f"basis must be one of {', '.join(BASES)}, got {basis!r}")


def _stack(images) -> np.ndarray:
    I = np.asarray(images, dtype=np.float64)
    if I.ndim not in (3, 4):
        raise ValueError(f"images must be (K, H, W) or (K, H, W, C), got shape {I.shape}")
    return I


def fit_light_model(images, lights, basis: str) -> np.ndarray:
    """Per-pixel least-squares coefficients of ``basis``: ``(P, H, W[, C])``.

    Parameters
    ----------
    images : array_like ``(K, H, W)`` or ``(K, H, W, C)``
        Linear photo values under the ``K`` lights.
    lights : array_like ``(K, 3)``
        Unit light vectors, material frame.
    basis : str
        One of :data:`BASES`.
    """
    I = _stack(images)
    A = light_basis(lights, basis)
    if A.shape[0] != I.shape[0]:
        raise ValueError(f"{I.shape[0]} images but {A.shape[0]} lights")
    if A.shape[0] < A.shape[1]:
        raise ValueError(f"the {basis} model needs at least {A.shape[1]} photos, got {A.shape[0]}")
    coef = np.linalg.lstsq(A, I.reshape(I.shape[0], -1), rcond=None)[0]
    return coef.reshape((A.shape[1],) + I.shape[1:])


def predict_light_model(coef, light, basis: str) -> np.ndarray:
    """The image ``(H, W[, C])`` of :func:`fit_light_model`'s coefficients under one unit light.

    Predictions are clipped at 0 (a photo has no negative radiance); the
    Woodham model is ``max(g · l, 0)``, its attached shadow.
    """
    a = light_basis(light, basis)[0]
    return np.maximum(np.tensordot(a, np.asarray(coef, dtype=np.float64), axes=1), 0.0)


def _normalized(normals) -> np.ndarray:
    n = np.asarray(normals, dtype=np.float64)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def nearest_cosine(images, lights, light, normals, min_cos: float = 0.05) -> np.ndarray:
    """The photo of the nearest light times ``max(n · l, 0) / max(n · l_k, min_cos)``.

    Parameters
    ----------
    images : array_like ``(K, H, W[, C])``
    lights : array_like ``(K, 3)``
        Unit vectors of the photos' lights.
    light : array_like ``(3,)``
        The new light.
    normals : array_like ``(H, W, 3)``
        Unit normals (e.g. photometric stereo's on the same photos).
    min_cos : float
        The denominator's floor: a pixel in the photo's attached shadow is
        not blown up without bound.
    """
    I = _stack(images)
    L = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    l = np.asarray(light, dtype=np.float64).reshape(3)
    k = int(np.argmax(L @ l))
    n = _normalized(normals)
    ratio = np.maximum(n @ l, 0.0) / np.maximum(n @ L[k], min_cos)
    return I[k] * (ratio[..., None] if I.ndim == 4 else ratio)


def lambertian(albedo, normals, light) -> np.ndarray:
    """``albedo · max(n · l, 0)``: ``(H, W[, C])`` for albedo ``(H, W[, C])`` and normals ``(H, W, 3)``."""
    a = np.asarray(albedo, dtype=np.float64)
    c = np.maximum(_normalized(normals) @ np.asarray(light, dtype=np.float64).reshape(3), 0.0)
    return a * (c[..., None] if a.ndim == 3 else c)


def least_squares_gain(prediction, photo, mask=None) -> float:
    """The scalar ``g`` minimizing ``Σ (g · prediction − photo)²`` over ``mask`` (1 where undefined)."""
    p = np.asarray(prediction, dtype=np.float64)
    t = np.asarray(photo, dtype=np.float64)
    if mask is not None:
        p, t = p[mask], t[mask]
    den = float(np.sum(p * p))
    return float(np.sum(p * t) / den) if den > 0 else 1.0
