"""The compressed BTF layout ``pca``: a principal-component factorization of the per-texel ABRDFs.

Each texel's apparent BRDF — its values over all N settings and C channels,
a vector of length N·C — is approximated by the mean ABRDF plus K
eigen-ABRDFs (the "ABRDF" arrangement of the BTF matrix, whose local-PCA
form is Müller et al., "Compression and real-time rendering of measured
BTFs using local PCA", VMV 2003; survey: Müller et al., Computer Graphics
Forum 24(1), 2005)::

    value(texel p, setting i, channel c) ≈ mean[i, c] + Σ_k coef[p, k] · basis[i, c, k]

Why this arrangement: a render-time lookup reads K coefficients of one
texel (one contiguous row, shared by the channels) and a row of a table
small enough to stay in cache (N × C × K), so the plugin reconstructs a
texel inside ``eval`` at about the memory traffic of one uncompressed
texel fetch.  (The transposed "eigen-image" arrangement reads C·K scattered
values per texel; it measured 4–6× slower to render.)

The factorization is a randomized truncated SVD (Halko, Martinsson & Tropp,
"Finding structure with randomness", SIAM Review 53, 2011; 3 power
iterations, a fixed seed), so it never forms the N·C × N·C Gram matrix of a
3600-setting BTF.  Files beside ``btf.json`` (``layout: "pca"``)::

    coef.npy    (G, H·W, K) float16 (or float32)  per-texel coefficients, unit RMS per component
    basis.npy   (N, C, K)   float32               per-setting eigen-ABRDF values
    mean.npy    (N, C)      float32               mean over the texels of each setting and channel
    group.npy   (N,)        int32                 group of each setting (all 0: global)

With ``groups`` (e.g. one per view: the per-view factorization of Sattler,
Sarlette & Klein, "Efficient and realistic visualization of cloth", EGSR
2003) each group of settings has its own per-texel coefficients — ``coef``
is ``(G, H·W, K)`` and ``group.npy`` ``(N,)`` names each setting's group;
the global factorization is the case G = 1.

One setting decompresses on demand from one row of ``basis`` and the
memory-mapped ``coef`` of its group.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_folder, write_json_atomic


@dataclass
class PCAModel:
    """A loaded ``pca`` BTF: ``coef (G, P, K)``, ``basis (N, C, K)``, ``mean (N, C)``, ``group (N,)``,
    image shape ``(H, W, C)``."""

    coef: np.ndarray
    basis: np.ndarray
    mean: np.ndarray
    group: np.ndarray
    shape: tuple

    @property
    def k(self) -> int:
        return int(self.coef.shape[2])

    @property
    def groups(self) -> int:
        return int(self.coef.shape[0])

    def image(self, i: int) -> np.ndarray:
        """Decompress setting ``i`` → float32 ``(H, W, C)``."""
        x = np.asarray(self.coef[int(self.group[i])], np.float32) @ self.basis[i].T + self.mean[i][None, :]
        return x.reshape(self.shape).astype(np.float32)


def load_model(btf) -> PCAModel:
    """Read the factors of a ``pca`` BTF (the per-texel coefficients memory-mapped)."""
    p = Path(btf.path)
    return PCAModel(np.load(p / "coef.npy", mmap_mode="r"), np.load(p / "basis.npy"), np.load(p / "mean.npy"),
                    np.load(p / "group.npy"), tuple(btf.shape))


def view_groups(settings: np.ndarray) -> np.ndarray:
    """Group index of every setting by its view direction (degrees, 1e-6 tolerance), ``(N,)`` int32."""
    s = np.asarray(settings, dtype=np.float64)
    keys = np.round(s[:, :2], 6)
    keys[keys[:, 0] == 0, 1] = 0.0  # every azimuth of the zenith view is one view
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    return inv.reshape(-1).astype(np.int32)


def factorize_groups(images: np.ndarray, groups, k: int, progress: bool = False):
    """:func:`factorize` of each group of settings on its own.

    Returns ``coef (G, H·W, K)``, ``basis (N, C, K)``, ``mean (N, C)``,
    ``group (N,)`` and the fraction of the variance kept (K: the largest the
    groups allow, smaller groups zero-padded).
    """
    n, h, w, c = images.shape
    g = np.zeros(n, np.int32) if groups is None else np.asarray(groups, np.int32).reshape(n)
    G = int(g.max()) + 1
    k = int(max(1, min(k, h * w, max(np.bincount(g)) * c)))
    coef = np.zeros((G, h * w, k), np.float32)
    basis = np.zeros((n, c, k), np.float32)
    mean = np.zeros((n, c), np.float32)
    kept_num = kept_den = 0.0
    it = range(G)
    if progress and G > 1:
        from tqdm import tqdm
        it = tqdm(it, desc="factorize views", unit="view")
    for q in it:
        idx = np.nonzero(g == q)[0]
        cf, bs, mn, kept, total = factorize(images[idx], k, progress=progress and G == 1)
        coef[q, :, :cf.shape[1]] = cf
        basis[idx, :, :bs.shape[2]] = bs
        mean[idx] = mn
        kept_num += kept * total
        kept_den += total
    return coef, basis, mean, g, float(kept_num / max(kept_den, 1e-30))


def factorize(images: np.ndarray, k: int, progress: bool = False, power_iterations: int = 3, seed: int = 0):
    """Truncated PCA of the per-texel ABRDFs of ``images`` ``(N, H, W, C)``.

    Parameters
    ----------
    images : ndarray ``(N, H, W, C)``
        All images of a BTF (any float dtype).
    k : int
        Components; clipped to the rank bound ``min(H·W, N·C)``, where the
        factorization is exact.
    progress : bool
        tqdm bar over the passes through the data.
    power_iterations : int
        Subspace iterations of the randomized SVD.
    seed : int
        Seed of the random test matrix (the result is deterministic).

    Returns
    -------
    coef ``(H·W, K)`` float32, basis ``(N, C, K)`` float32, mean ``(N, C)``
    float32, the fraction of the variance kept, and the total variance.
    """
    n, h, w, c = images.shape
    P, D = h * w, n * c
    # Texels as rows, (setting, channel) as columns.
    X = np.ascontiguousarray(np.moveaxis(np.asarray(images), 0, 2).reshape(P, D), dtype=np.float32)
    mean = X.mean(0, dtype=np.float64).astype(np.float32)
    X -= mean[None, :]
    k = int(max(1, min(k, P, D)))
    ell = min(k + 16, P, D)
    rng = np.random.default_rng(seed)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=2 * power_iterations + 2, desc="factorize", unit="pass")
    step = (lambda: bar.update(1)) if bar is not None else (lambda: None)
    Q, _ = np.linalg.qr(X @ rng.standard_normal((D, ell)).astype(np.float32))
    step()
    for _ in range(power_iterations):
        Z, _ = np.linalg.qr(X.T @ Q)
        step()
        Q, _ = np.linalg.qr(X @ Z)
        step()
    B = (Q.T @ X).astype(np.float64)  # (ell, D)
    step()
    if bar is not None:
        bar.close()
    Ub, S, Vt = np.linalg.svd(B, full_matrices=False)
    Ub, S, Vt = Ub[:, :k], S[:k], Vt[:k]
    # Unit-RMS coefficients (they are stored as half floats), the scale in the basis.
    scale = np.sqrt(P)
    coef = (Q @ Ub.astype(np.float32)) * np.float32(scale)
    basis = (S[:, None] * Vt / scale).T.reshape(n, c, k).astype(np.float32)
    total = max(float(np.einsum("ij,ij->", X, X, dtype=np.float64)), 1e-30)
    return coef.astype(np.float32), basis, mean.reshape(n, c), float(np.sum(S ** 2) / total), total


def write_pca_btf(out, header: dict, coef: np.ndarray, basis: np.ndarray, mean: np.ndarray,
                  group: np.ndarray, half: bool = True) -> Path:
    """Write a ``pca`` BTF folder atomically (header copied from the source, layout changed)."""
    out = Path(out)
    with atomic_folder(out) as tmp:
        np.save(tmp / "coef.npy", coef.astype(np.float16 if half else np.float32))
        np.save(tmp / "basis.npy", basis.astype(np.float32))
        np.save(tmp / "mean.npy", mean.astype(np.float32))
        np.save(tmp / "group.npy", np.asarray(group, np.int32))
        write_json_atomic(tmp / "btf.json", dict(header, layout="pca"))
    return out
