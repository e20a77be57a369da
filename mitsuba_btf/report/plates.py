"""Figures of the paper's Sec. 6 / Sec. 7 for synthesized BTFs (8-bit sRGB PNGs).

- :func:`stages_figure` — Fig. 5: template, reference, after the
  high-priority blocks, before hole filling, during hole filling, final;
- :func:`lights_plate` — Fig. 8: one view of a BTF under many lights.
"""

from __future__ import annotations

import numpy as np

from ..io.images import write_png
from ..render.capture import contact_sheet, setting_label
from ..synthesis.blockcopy import BlockCopyResult

__all__ = ["stages_figure", "lights_plate", "HOLE_COLOUR"]

#: Display colour of pixels not yet copied (linear RGB, before exposure).
HOLE_COLOUR = (0.5, 0.0, 0.5)


def _rgb(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    return np.repeat(a, 3, axis=2) if a.shape[2] == 1 else a[..., :3]


def _exposed(img: np.ndarray, scale: float) -> np.ndarray:
    """Image times ``scale`` with NaN (uncovered) pixels in :data:`HOLE_COLOUR`."""
    a = _rgb(img) * scale
    hole = np.isnan(a).any(axis=2)
    a[hole] = HOLE_COLOUR
    return a


def _scale(img: np.ndarray) -> float:
    p = float(np.nanpercentile(np.asarray(img, dtype=np.float32), 99.0))
    return 0.9 / p if p > 0 else 1.0


def stages_figure(template: np.ndarray, reference: np.ndarray, result: BlockCopyResult, path=None) -> np.ndarray:
    """Fig. 5: the stages of one block copy side by side.

    Parameters
    ----------
    template : ndarray ``(H, W)``
        The gray template.
    reference : ndarray ``(Hr, Wr[, C])``
        The warped reference it copied from.
    result : BlockCopyResult
        From ``block_copy(..., trace=True)``.
    path : path-like, optional
        Also write the PNG there.

    Returns
    -------
    ndarray ``(h, w, 3)`` uint8
    """
    need = ("priority", "blocks", "hole_filling", "final")
    if any(k not in result.stages for k in need):
        raise ValueError("result has no stages: run block_copy(..., trace=True)")
    k = _scale(reference)  # stages share the reference's exposure: they hold its pixels
    covered = {n: float(np.mean(~np.isnan(result.stages[n]).any(axis=2))) for n in need}
    imgs = [_exposed(template, _scale(template)), _exposed(reference, k)] + [_exposed(result.stages[n], k) for n in need]
    labels = ["(a) template", "(b) reference",
              f"(c) priority {covered['priority']:.0%}", f"(d) blocks {covered['blocks']:.0%}",
              f"(e) holes {covered['hole_filling']:.0%}", "(f) final"]
    sheet = contact_sheet(imgs, labels, cols=3, exposure=1.0)
    if path is not None:
        write_png(path, sheet)
    return sheet


def lights_plate(images, settings, path=None, cols: int = 4) -> np.ndarray:
    """Fig. 8: images of one view under many lights, one exposure for all, labelled by setting.

    Parameters
    ----------
    images : sequence of ndarray ``(H, W[, C])``
        Linear images.
    settings : array_like ``(N, 4)``
        Their settings, degrees (for the labels).
    path : path-like, optional
        Also write the PNG there.

    Returns
    -------
    ndarray uint8
    """
    settings = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    sheet = contact_sheet([_rgb(i) for i in images], [setting_label(c) for c in settings], cols=cols)
    if path is not None:
        write_png(path, sheet)
    return sheet
