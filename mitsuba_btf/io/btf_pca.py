"""The compressed BTF layout ``pca``: a linear factorization of the texel × setting matrix.

Every image ``x_i`` (flattened texels × channels, length D) is stored as
``x_i ≈ mean + sum_k coef[i, k] basis[:, k]``, the truncated principal
component decomposition of the N × D matrix of all images (the "global
PCA" / eigen-texture family of BTF compression reviewed by Müller et al.,
"Acquisition, Synthesis and Rendering of Bidirectional Texture Functions",
Computer Graphics Forum 24(1), 2005; per-view PCA is Sattler et al. 2003).
Files beside ``btf.json`` (``layout: "pca"``)::

    basis.npy   (D, K) float16   orthonormal eigen-images
    mean.npy    (D,)   float32   mean image
    coef.npy    (N, K) float32   per-setting coefficients

One setting decompresses on demand from one row of ``coef`` and the
(memory-mapped) basis; the ``btf`` plugin reconstructs texels inside ``eval``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_folder, write_json_atomic


@dataclass
class PCAModel:
    """A loaded ``pca`` BTF: ``basis (D, K)``, ``mean (D,)``, ``coef (N, K)`` and the image shape."""

    basis: np.ndarray
    mean: np.ndarray
    coef: np.ndarray
    shape: tuple

    @property
    def k(self) -> int:
        return int(self.basis.shape[1])

    def image(self, i: int) -> np.ndarray:
        """Decompress setting ``i`` → float32 ``(H, W, C)``."""
        x = self.mean + self.basis.astype(np.float32) @ self.coef[i]
        return x.reshape(self.shape).astype(np.float32)


def load_model(btf) -> PCAModel:
    """Read the factors of a ``pca`` BTF (the basis memory-mapped)."""
    p = Path(btf.path)
    return PCAModel(np.load(p / "basis.npy", mmap_mode="r"), np.load(p / "mean.npy"), np.load(p / "coef.npy"),
                    tuple(btf.shape))


def factorize(images: np.ndarray, k: int, progress: bool = False, chunk: int = 1 << 16):
    """Truncated PCA of ``images`` ``(N, D)`` through the N × N Gram matrix (N ≪ D).

    Returns ``basis (D, K)``, ``mean (D,)``, ``coef (N, K)`` and the fraction
    of variance kept.
    """
    X = images
    n, d = X.shape
    k = int(min(k, n))
    mean = np.zeros(d, dtype=np.float64)
    for a in range(0, d, chunk):
        mean[a:a + chunk] = X[:, a:a + chunk].astype(np.float64).mean(0)
    G = np.zeros((n, n), dtype=np.float64)
    it = range(0, d, chunk)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="gram", unit="chunk")
    for a in it:
        c = X[:, a:a + chunk].astype(np.float32) - mean[a:a + chunk].astype(np.float32)
        G += (c @ c.T).astype(np.float64)
    w, V = np.linalg.eigh(G)
    order = np.argsort(w)[::-1][:k]
    w, V = np.maximum(w[order], 1e-30), V[:, order]
    basis = np.empty((d, k), dtype=np.float32)
    for a in range(0, d, chunk):
        c = X[:, a:a + chunk].astype(np.float32) - mean[a:a + chunk].astype(np.float32)
        basis[a:a + chunk] = (c.T @ V) / np.sqrt(w)[None, :]
    coef = (V * np.sqrt(w)[None, :]).astype(np.float32)
    total = max(float(np.trace(G)), 1e-30)
    return basis, mean.astype(np.float32), coef, float(w.sum() / total)


def write_pca_btf(out, header: dict, basis: np.ndarray, mean: np.ndarray, coef: np.ndarray,
                  half: bool = True) -> Path:
    """Write a ``pca`` BTF folder atomically (header copied from the source, layout changed)."""
    out = Path(out)
    with atomic_folder(out) as tmp:
        np.save(tmp / "basis.npy", basis.astype(np.float16 if half else np.float32))
        np.save(tmp / "mean.npy", mean.astype(np.float32))
        np.save(tmp / "coef.npy", coef.astype(np.float32))
        write_json_atomic(tmp / "btf.json", dict(header, layout="pca"))
    return out
