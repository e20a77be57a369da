"""What BTF synthesis is compared against.

- :func:`nearest_sample` / :func:`sample_blend`: the warped nearest sample
  alone, and the Eq. 8 blend of the ``M`` warped nearest samples, i.e. the
  references of Sec. 6.2/6.3 without the template-guided block copy;
- :func:`quilt`: plain 2-D texture synthesis of one image from its reference
  with no template — the independent per-image synthesis the paper's Fig. 4
  shows cannot give a consistent BTF.  It is image quilting (Efros & Freeman,
  SIGGRAPH 2001) without the minimum-error boundary cut: blocks in raster
  order, each chosen at random among the reference blocks whose overlap with
  what is already synthesized is within ``1 + tolerance`` of the best.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import fftconvolve

from ..directions import EQ8_BETA, EQ8_GAMMA, EQ8_M
from .blend import blend
from .reference import choose_references, warp_reference

__all__ = ["nearest_sample", "sample_blend", "quilt"]


def sample_blend(samples, target, m: int = EQ8_M, beta: float = EQ8_BETA, gamma: float = EQ8_GAMMA, isotropic: bool = True,
                 periodic: bool = False) -> np.ndarray:
    """Eq. 8 blend of the ``m`` nearest samples warped to ``target`` (surface plane), ``(H, W, C)``.

    Parameters
    ----------
    samples : SampleSet
    target : array_like ``(4,)``
        Degrees.
    """
    ch = choose_references(target, samples.settings, m, beta, gamma, isotropic)
    imgs = [warp_reference(samples.image(c.index), samples.settings[c.index], target, c,
                           rectified=samples.rectified, periodic=periodic).image for c in ch]
    return blend(imgs, [c.weight for c in ch])


def nearest_sample(samples, target, beta: float = 1.0, isotropic: bool = True, periodic: bool = False) -> np.ndarray:
    """The nearest sample warped to ``target`` (surface plane), ``(H, W, C)``."""
    return sample_blend(samples, target, 1, beta, 8.0, isotropic, periodic)


def _window_sums(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``Σ mask(u) a(y+u)`` over every placement of ``mask`` inside ``a`` (valid correlation)."""
    return fftconvolve(a, mask[::-1, ::-1], mode="valid")


def quilt(reference: np.ndarray, shape, block: int = 24, overlap: int = 6, tolerance: float = 0.1,
          rng: np.random.Generator | None = None) -> np.ndarray:
    """Synthesize a texture of ``shape`` from ``reference`` by simple quilting (no template).

    Parameters
    ----------
    reference : ndarray ``(Hr, Wr[, C])``
        Example image, linear.
    shape : (H, W)
        Output size, pixels.
    block, overlap : int
        Block side and overlap width, pixels (``overlap < block``).
    tolerance : float
        Candidates within ``(1 + tolerance)`` of the least overlap SSD are
        drawn from uniformly.
    rng : numpy Generator, optional

    Returns
    -------
    ndarray ``(H, W, C)`` float32; every pixel is a reference pixel.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    ref = np.asarray(reference, dtype=np.float64)
    ref = ref if ref.ndim == 3 else ref[..., None]
    Hr, Wr, C = ref.shape
    H, W = shape
    if not 0 <= overlap < block <= min(Hr, Wr):
        raise ValueError("need 0 <= overlap < block <= reference side")
    step = block - overlap
    ny = max(1, int(np.ceil((H - overlap) / step)))
    nx = max(1, int(np.ceil((W - overlap) / step)))
    canvas = np.zeros((overlap + ny * step, overlap + nx * step, C))
    sq = (ref ** 2).sum(axis=2)
    for by in range(ny):
        for bx in range(nx):
            y, x = by * step, bx * step
            mask = np.zeros((block, block))
            if by:
                mask[:overlap, :] = 1
            if bx:
                mask[:, :overlap] = 1
            if not mask.any():
                i, j = rng.integers(0, Hr - block + 1), rng.integers(0, Wr - block + 1)
            else:
                tgt = canvas[y:y + block, x:x + block] * mask[..., None]
                # SSD(i, j) = Σ m R² − 2 Σ m R T + Σ m T², for every placement at once.
                e = _window_sums(sq, mask) - 2 * sum(_window_sums(ref[..., c], tgt[..., c]) for c in range(C)) \
                    + float((tgt ** 2).sum())
                ok = np.argwhere(e <= e.min() * (1 + tolerance) + 1e-12)
                i, j = ok[rng.integers(0, len(ok))]
            canvas[y:y + block, x:x + block] = ref[i:i + block, j:j + block]
    return canvas[:H, :W].astype(np.float32)
