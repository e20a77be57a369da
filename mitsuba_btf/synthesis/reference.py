"""Reference image generation (paper Sec. 6.2): nearest samples and the three-step warp.

Choosing references
-------------------
The references of a target setting ``C_T`` are the ``M`` samples nearest by
Eq. 6, or by Eq. 7 for isotropic materials (the default), with their Eq. 8
weights (:func:`mitsuba_btf.directions.eq8_weights`).  Eq. 7 also gives, per
reference, the rotation ``r`` about the normal (and whether the reflection
``Ĉ_T`` attained the minimum) that brings the sample's setting onto ``C_T``.

The warp (Fig. 6), and what it reduces to here
----------------------------------------------
1. *Back-project* the sample image onto the surface plane.  Rectified sample
   sets (texel ↔ surface point, :mod:`mitsuba_btf.io.samples`) already are;
   view-plane images are rectified with their own view angles
   (:func:`mitsuba_btf.warp.rectify`, ``cos θ`` stretch along the view
   azimuth).
2. *Rotate* the surface-plane image about the normal by ``r``
   (:func:`mitsuba_btf.warp.rotate_about_normal`), so the sample's light
   azimuth ``φ_l + r`` matches the target's.  Where Eq. 7 chose the
   reflected target, the rotated image is then mirrored about the in-plane
   line at the target's light azimuth ``φ_lT``: the mirror maps
   ``rotate(C_S, r) ≈ Ĉ_T`` onto ``C_T`` and preserves the Eq. 7 distance
   exactly (a mirror applied to both settings is an isometry of Eq. 6, and
   mirroring ``Ĉ_T`` about ``φ_lT`` gives back ``C_T``).
3. *Re-project* onto the target view for its foreshortening.  BTF images are
   stored rectified to the surface plane (:mod:`mitsuba_btf.io.btf`), and
   re-projecting onto the target view followed by the rectification of the
   storage format is the identity, so this step is exact by construction and
   no resampling is done for it.  What remains of the foreshortening
   difference in the surface plane is the parallax of the relief (a texel at
   height ``z`` shows the surface displaced by ``z tan θ_v`` along the view
   azimuth), which the paper's "minimal parallax" assumption ignores; the
   block copy against the template (rendered at the *target* view) is what
   corrects it.

An unrotated, unreflected rectified sample is returned as is (no resampling).
Rotations resample by nearest neighbour by default, so that the warped
reference (and hence the BTF) still consists of sample pixels and keeps their
local contrast (bilinear resampling blurs, which shows in the texture
statistics); ``resample="bilinear"`` is the alternative.  Periodic samples
(simulated captures of periodic materials) wrap, others get a validity mask
that excludes the corners a rotation brings in from outside the image.

Optional irradiance correction
------------------------------
Pixels copied from a sample lit at ``θ_lS`` keep that light's irradiance
(the stored radiance includes ``cos θ_l``).  With ``irradiance=True`` the
warped sample is multiplied by ``cos θ_lT / cos θ_lS`` — a flat-surface
Lambertian estimate of the brightness change to the target light, outside
the paper (which copies pixels unchanged) and off by default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..directions import EQ8_BETA, EQ8_GAMMA, eq8_weights, isotropic_distance, wrap_deg
from ..warp import rectify, warp_affine

__all__ = ["ReferenceChoice", "WarpedReference", "choose_references", "warp_reference", "warped_setting",
           "normal_transform"]


@dataclass(frozen=True)
class ReferenceChoice:
    """One reference of a target setting.

    Attributes
    ----------
    index : int
        Sample index in the sample set.
    weight : float
        Eq. 8 weight (the weights of one target sum to 1).
    distance : float
        Eq. 6 or Eq. 7 distance to the target, radians.
    rotation_deg : float
        Rotation about the normal applied to the sample (Eq. 7's ``r``; 0 for Eq. 6).
    reflected : bool
        Mirror about the target's light azimuth after the rotation.
    """

    index: int
    weight: float
    distance: float
    rotation_deg: float = 0.0
    reflected: bool = False

    @property
    def identity(self) -> bool:
        """True when the warp leaves a rectified sample unchanged."""
        return abs(float(wrap_deg(self.rotation_deg))) < 1e-9 and not self.reflected


@dataclass
class WarpedReference:
    """A sample warped to a target setting, in the surface plane.

    Attributes
    ----------
    image : ndarray ``(H, W, C)`` float32
    valid : ndarray ``(H, W)`` bool or None
        None when every pixel holds sample content.
    choice : ReferenceChoice
    setting : ndarray ``(4,)``
        The setting the warped image shows (degrees): the sample's, rotated
        and reflected; close to the target.
    """

    image: np.ndarray
    valid: np.ndarray | None
    choice: ReferenceChoice
    setting: np.ndarray


def choose_references(target, settings, m: int = 1, beta: float = EQ8_BETA, gamma: float = EQ8_GAMMA,
                      isotropic: bool = False, directions: bool = False) -> list[ReferenceChoice]:
    """The ``m`` samples nearest to ``target``, with Eq. 8 weights and Eq. 7 rotations.

    Parameters
    ----------
    target : array_like ``(4,)``
        Target setting, degrees.
    settings : array_like ``(N, 4)``
        Sample settings, degrees.
    m : int
        Number of references (clipped to N).
    beta : float
        Light weight of Eq. 6.
    gamma : float
        Eq. 8 coefficient, per radian.
    isotropic : bool
        Eq. 7 (rotations and reflections allowed) instead of Eq. 6 (default,
        as :func:`~mitsuba_btf.directions.eq8_weights`; the synthesis passes
        its ``isotropic`` option).
    directions : bool
        Distances between the directions themselves
        (:func:`~mitsuba_btf.directions.direction_distance`), unrotated.

    Returns
    -------
    list of ReferenceChoice, nearest first.
    """
    t = np.asarray(target, dtype=np.float64).reshape(4)
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    idx, w, d = eq8_weights(t, s, m, beta, gamma, isotropic, directions)
    idx, w, d = idx[0], w[0], d[0]
    if not isotropic:
        return [ReferenceChoice(int(i), float(wi), float(di)) for i, wi, di in zip(idx, w, d)]
    _, r, refl = isotropic_distance(t[None], s[idx], beta)
    return [ReferenceChoice(int(i), float(wi), float(di), float(ri), bool(fi))
            for i, wi, di, ri, fi in zip(idx, w, d, r, refl)]


def warped_setting(sample_setting, target_setting, choice: ReferenceChoice) -> np.ndarray:
    """The setting shown by a sample after the warp of ``choice`` (degrees, ``(4,)``)."""
    c = np.asarray(sample_setting, dtype=np.float64).copy()
    c[1] = wrap_deg(c[1] + choice.rotation_deg)
    c[3] = wrap_deg(c[3] + choice.rotation_deg)
    if choice.reflected:
        a = float(target_setting[3])
        c[1] = wrap_deg(2 * a - c[1])
        c[3] = wrap_deg(2 * a - c[3])
    return c


def normal_transform(r_deg: float, reflect_about_deg: float | None = None) -> np.ndarray:
    """2×2 in-plane map of step 2: rotation by ``r_deg``, then the mirror about ``reflect_about_deg``.

    The matrix of :func:`mitsuba_btf.warp.rotate_about_normal` (x right, y up),
    built here so the warp can choose its resampling order.
    """
    a = np.radians(r_deg)
    M = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if reflect_about_deg is not None:
        b = np.radians(2 * reflect_about_deg)
        M = np.array([[np.cos(b), np.sin(b)], [np.sin(b), -np.cos(b)]]) @ M
    return M


def warp_reference(image: np.ndarray, sample_setting, target_setting, choice: ReferenceChoice,
                   rectified: bool = True, periodic: bool = False, valid: np.ndarray | None = None,
                   resample: str = "nearest", irradiance: bool = False) -> WarpedReference:
    """Warp one sample image to a target setting (the three steps of the module doc).

    Parameters
    ----------
    image : ndarray ``(H, W)`` or ``(H, W, C)``
        The sample image, linear.
    sample_setting, target_setting : array_like ``(4,)``
        Degrees.
    choice : ReferenceChoice
        From :func:`choose_references` (its rotation and reflection are applied).
    rectified : bool
        The image is already in the surface plane; else it lies in its view's
        image plane and is rectified first.
    periodic : bool
        The image wraps at its borders (rotations then wrap too).
    valid : ndarray ``(H, W)`` bool, optional
        Pixels of the sample that show material (e.g. the sample set's mask).
    resample : ``"nearest"`` | ``"bilinear"``
        Interpolation of the rotation (module doc).
    irradiance : bool
        Scale by ``cos θ_lT / cos θ_lS`` (module doc).

    Returns
    -------
    WarpedReference
    """
    img = np.asarray(image, dtype=np.float32)
    img = img if img.ndim == 3 else img[..., None]
    ss = np.asarray(sample_setting, dtype=np.float64)
    cover = None if valid is None else np.asarray(valid, dtype=np.float32)
    if not rectified:
        # Step 1: back-project; the corners the stretch brings in are not sample content.
        cover = np.ones(img.shape[:2], np.float32) if cover is None else cover
        cover = rectify(cover, ss[0], ss[1], mode="constant")
        img = rectify(img, ss[0], ss[1], mode="nearest")
        periodic = False
    if resample not in ("nearest", "bilinear"):
        raise ValueError(f"resample must be 'nearest' or 'bilinear', got {resample!r}")
    if not choice.identity:
        # Step 2: rotate (and mirror) about the normal.
        M = normal_transform(choice.rotation_deg, float(target_setting[3]) if choice.reflected else None)
        mode = "wrap" if periodic else "constant"
        img = warp_affine(img, M, order=0 if resample == "nearest" else 1, mode=mode)
        if not periodic:
            cover = np.ones(img.shape[:2], np.float32) if cover is None else cover
        if cover is not None:
            cover = warp_affine(cover, M, order=1, mode=mode)
    # Step 3 is the identity in the surface plane the BTF is stored in (module doc).
    if irradiance:
        img = img * np.float32(np.cos(np.radians(target_setting[2])) / np.cos(np.radians(ss[2])))
    ok = None if cover is None else cover > 0.999
    return WarpedReference(image=np.ascontiguousarray(img, dtype=np.float32), valid=ok, choice=choice,
                           setting=warped_setting(ss, target_setting, choice))
