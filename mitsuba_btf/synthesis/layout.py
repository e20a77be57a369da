"""The layout rule of BTF synthesis: images of texels that lie on the sample images.

Where the output's texels are the samples' own pixels (the BTF of the
samples' own layout, or a layout mapped onto them by ``coords``), the texel
``p`` shows sample point ``coords[p]`` in every sample, and each reference
``m`` gives the measured pixel moved from its light and view to the
target's by the templates' shading ratio (:func:`.coherent.relit_gather`)::

    btf_T[p] = Σ_m ŵ_m(p) · sample_m[coords[p]] · T_T[p] / T_m[p]

with the Eq. 8 weights times each pixel's confidence (a pixel leans on the
references whose templates show it lit).  The references are the samples
nearest in direction (:func:`~mitsuba_btf.directions.direction_distance`),
unrotated: a rotated reference would show other points.

The templates render the recovered relief.  Its cast shadows are only as
right as the recovered heights, which integrate the normals and carry their
drift: on real photos the relief at full height can shadow what the photos
show lit.  :func:`choose_relief` therefore picks the relief's height scale
(shading always comes from the recovered normals) by how well the rule
predicts each sample from the others: a leave-one-out on the samples
themselves, so no held-out image takes part.
"""

from __future__ import annotations

import numpy as np

from ..io.images import to_gray
from .coherent import confidence_weights, gather, relight_confidence, relit_gather
from .reference import choose_references

__all__ = ["RELIEF_SCALES", "LEAVE_OUT_PROBES", "layout_blend", "choose_relief"]

#: Height scales of the recovered relief that :func:`choose_relief` compares (0: no cast shadows,
#: shading from the normals alone; 1: the relief as recovered).
RELIEF_SCALES = (0.0, 0.25, 0.5, 1.0)
#: At most this many samples, spread through the sample list, are left out in turn by :func:`choose_relief`.
LEAVE_OUT_PROBES = 12


def layout_blend(references, weights, coords: np.ndarray, target_template: np.ndarray,
                 sample_templates, valid: np.ndarray | None = None) -> np.ndarray:
    """The rule's image ``(h, w, C)`` float32 from surface-plane ``references`` and their templates.

    Texels outside ``valid`` (``(h, w)`` bool; None: all valid) are no
    material: the templates say nothing there, and the references are
    blended as they are, with no relighting.

    Parameters
    ----------
    references : sequence of ndarray ``(H, W, C)``
        Sample images in the surface plane.
    weights : sequence of float
        Their Eq. 8 weights.
    coords : ndarray ``(h, w, 2)``
        Sample-image ``(row, col)`` of every output texel.
    target_template, sample_templates
        Templates ``(h, w)`` at the target's setting and at each reference's.
    """
    values = [relit_gather(r, coords, target_template, st) for r, st in zip(references, sample_templates)]
    w = confidence_weights(list(weights), [relight_confidence(st) for st in sample_templates])
    out = sum(v * wk[..., None] for v, wk in zip(values, w))
    if valid is not None and not np.all(valid):
        plain = sum(gather(r, coords) * np.float32(wk) for r, wk in zip(references, weights))
        out = np.where(np.asarray(valid, bool)[..., None], out, plain)
    return out.astype(np.float32)


def _probes(n: int) -> np.ndarray:
    return np.unique(np.rint(np.linspace(0, n - 1, min(n, LEAVE_OUT_PROBES))).astype(int))


def _relative_error(pred: np.ndarray, image: np.ndarray, valid) -> float:
    """``|g·pred − image|² / |image|²`` over ``valid`` after the least-squares gain ``g`` (gray)."""
    p, t = to_gray(pred).astype(np.float64), to_gray(np.asarray(image, np.float32)).astype(np.float64)
    if valid is not None:
        p, t = p[valid], t[valid]
    den = float(np.sum(p * p))
    g = float(np.sum(p * t) / den) if den > 0 else 1.0
    return float(np.sum((g * p - t) ** 2) / max(float(np.sum(t * t)), 1e-20))


def choose_relief(render_templates, images, settings, coords: np.ndarray, valid, refs: int, beta: float,
                  gamma: float, scales=RELIEF_SCALES) -> tuple[float, dict]:
    """The relief scale under which the layout rule best predicts each sample from the others.

    Parameters
    ----------
    render_templates : callable
        ``render_templates(scale, indices)`` → the templates ``(h, w)`` at the
        settings of those samples, of the relief at that height scale.
    images : callable
        ``images(k)`` → sample ``k`` in the surface plane ``(H, W, C)``.
    settings : ndarray ``(N, 4)``
        The samples' settings, degrees.
    coords : ndarray ``(h, w, 2)``
        The layout's map onto the sample images.
    valid : ndarray ``(h, w)`` of bool or None
        The texels that are material (scored).
    refs, beta, gamma
        The synthesis' M and Eq. 6/8 coefficients.
    scales : sequence of float
        Candidates; the first of equal errors wins.

    Returns
    -------
    (scale, errors)
        The chosen scale and every candidate's summed relative error
        (:func:`_relative_error`, one per left-out sample).
    """
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    n = len(s)
    if n < 2:
        return float(scales[-1]), {}
    plan = {}
    for k in _probes(n):
        others = np.delete(np.arange(n), k)
        ch = choose_references(s[k], s[others], refs, beta, gamma, directions=True)
        plan[int(k)] = [(int(others[c.index]), c.weight) for c in ch]
    needed = sorted(set(plan) | {i for v in plan.values() for i, _ in v})
    truth = {k: gather(images(k), coords) for k in plan}
    errors = {}
    for scale in scales:
        tpl = dict(zip(needed, render_templates(float(scale), needed)))
        errors[float(scale)] = sum(
            _relative_error(layout_blend([images(i) for i, _ in v], [w for _, w in v], coords, tpl[k],
                                         [tpl[i] for i, _ in v], valid), truth[k], valid)
            for k, v in plan.items())
    best = min(errors, key=lambda sc: (errors[sc], list(errors).index(sc)))
    return best, errors

