"""Warps between a view's image plane and the surface plane (orthographic, minimal parallax).

Under an orthographic camera at view ``(θ, φ)`` a surface offset ``d`` (from
the patch centre, in pixels) appears in the view image (the ``plane="view"``
convention of :mod:`mitsuba_btf.render`) at ``A d`` with
``A = R(φ) diag(cos θ, 1) R(-φ)``: a compression by ``cos θ`` along the view
azimuth.  The paper's reference warp (Sec. 6.2, Fig. 6) is back-projection
(``A^-1``), rotation about the normal, and re-projection (``A'``); the
functions here implement those steps on images.  Image coordinates are
(x right, y up) about the image centre; arrays are (rows, cols) with row 0
at the top.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import affine_transform


def _rot(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def foreshortening_matrix(view_theta_deg: float, view_phi_deg: float) -> np.ndarray:
    """``A = R(φ) diag(cos θ, 1) R(-φ)``: surface offsets → view-image offsets (x right, y up)."""
    return _rot(view_phi_deg) @ np.diag([math.cos(math.radians(view_theta_deg)), 1.0]) @ _rot(-view_phi_deg)


def warp_affine(img: np.ndarray, M: np.ndarray, out_shape=None, order: int = 1, mode: str = "reflect") -> np.ndarray:
    """Resample ``img`` so that output offset ``d`` (x right, y up, about the centre) shows input offset ``M^-1 d``.

    In other words the image content is transformed by ``M``.  ``mode`` is
    scipy's boundary mode (``"wrap"`` for periodic textures).
    """
    img = np.asarray(img, dtype=np.float32)
    H, W = img.shape[:2]
    oh, ow = out_shape if out_shape is not None else (H, W)
    # Convert (x right, y up) to (row, col): row = cy - y, col = cx + x.
    F = np.array([[0.0, -1.0], [1.0, 0.0]])  # (x, y) -> (row, col) offsets
    Minv = np.linalg.inv(M)
    T = F @ Minv @ np.linalg.inv(F)  # output (row, col) offset -> input (row, col) offset
    cin = np.array([(H - 1) / 2.0, (W - 1) / 2.0])
    cout = np.array([(oh - 1) / 2.0, (ow - 1) / 2.0])
    offset = cin - T @ cout
    if img.ndim == 2:
        return affine_transform(img, T, offset=offset, output_shape=(oh, ow), order=order, mode=mode)
    return np.stack([affine_transform(img[..., c], T, offset=offset, output_shape=(oh, ow), order=order, mode=mode)
                     for c in range(img.shape[2])], axis=-1)


def rectify(img: np.ndarray, view_theta_deg: float, view_phi_deg: float, mode: str = "reflect") -> np.ndarray:
    """Back-project a view-plane image onto the surface plane (undo foreshortening)."""
    return warp_affine(img, np.linalg.inv(foreshortening_matrix(view_theta_deg, view_phi_deg)), mode=mode)


def project_to_view(img: np.ndarray, view_theta_deg: float, view_phi_deg: float, mode: str = "reflect") -> np.ndarray:
    """Project a surface-plane (rectified) image into the view's image plane (apply foreshortening)."""
    return warp_affine(img, foreshortening_matrix(view_theta_deg, view_phi_deg), mode=mode)


def rotate_about_normal(img: np.ndarray, r_deg: float, reflect_about_deg: float | None = None,
                        mode: str = "wrap") -> np.ndarray:
    """Rotate a surface-plane image by ``r_deg`` about the normal (counter-clockwise, x toward y).

    With ``reflect_about_deg`` the result is then mirrored about the in-plane
    line at that azimuth (the reflection of Eq. 7).
    """
    M = _rot(r_deg)
    if reflect_about_deg is not None:
        a = math.radians(2 * reflect_about_deg)
        M = np.array([[math.cos(a), math.sin(a)], [math.sin(a), -math.cos(a)]]) @ M
    return warp_affine(img, M, mode=mode)
