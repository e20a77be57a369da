"""The block copy's relighting gains: one brightness ratio per reference, from the templates.

Each reference is copied at its sample's brightness times the templates'
change of brightness from the sample's setting to the target's
(:func:`relight_gain`), optionally moved toward the template's absolute
level (:func:`calibrated_gain`).
"""

from __future__ import annotations

import numpy as np

from .coherent import RATIO_MAX

__all__ = ["relight_gain", "calibrated_gain"]


def relight_gain(target_template, sample_template, limit: float = RATIO_MAX) -> float:
    """Brightness ratio of the target setting to a sample's: ``mean(T_target) / mean(T_sample)``.

    Either argument may be a template image or its mean already taken.

    Both templates are renders of the same height field (and albedo) at the
    two settings, so the ratio carries the change of foreshortening and
    cast shadow between them, which the nearest sample's pixels do not.  It
    is clipped to ``[1 / limit, limit]`` (and 1 for a black sample
    template); the default bound is the coherent method's per-pixel ratios'.
    """
    den = float(np.mean(sample_template))
    if not den > 1e-12:
        return 1.0
    return float(np.clip(float(np.mean(target_template)) / den, 1.0 / limit, limit))


def calibrated_gain(gain: float, sample_template_mean: float, sample_mean: float, kappa: float,
                    limit: float = RATIO_MAX) -> float:
    """A relighting gain moved toward the template's absolute brightness: ``gain · (T_s / I_s)^κ``.

    ``gain`` (:func:`relight_gain`) carries the template's change of
    brightness from the sample's setting to the target's, so the result keeps
    the sample's own level.  Where the template at the sample's setting
    (``T_s``, the synthesized relief rendered there) is darker or brighter
    than the sample itself (``I_s``), the sample's brightness belongs to
    another relief: a highlight flashing off facets the synthesized height
    field does not have.  With ``κ = 1`` the copy takes the template's
    brightness at the target, ``T_t / I_s``; with ``κ = 0`` the ratio alone.
    The factor is clipped to ``[1 / limit, limit]``.
    """
    if kappa == 0 or not (sample_template_mean > 1e-12 and sample_mean > 1e-12):
        return float(gain)
    f = float(np.clip((sample_template_mean / sample_mean) ** float(kappa), 1.0 / limit, limit))
    return float(gain) * f
