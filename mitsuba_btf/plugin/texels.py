"""Texel access of the ``btf`` plugin: the stored images (or their PCA factors) and the texel filter.

A lookup (:mod:`mitsuba_btf.plugin.interpolation`) says which stored settings
to blend with which weights; this module reads one setting's filtered colour
at a uv, or, for a compressed BTF, the colour of an already blended setting.

* :class:`ImageTexels`: every image in one half-float table, ``(N, H, W, C)``
  flattened; an RGB texel is three adjacent reads (:meth:`.backend.Backend.gather_vector`).
* :class:`PCATexels`: the factors of a ``pca`` BTF (:mod:`mitsuba_btf.io.btf_pca`).
  Per texel its K coefficients padded to whole 4-packets (K4 = 4·ceil(K/4));
  per setting and channel the K basis values, same padding, and the mean.
  One texel's channel is K4/4 dot products of four adjacent reads from the
  (large) texel table and four from the (small, cached) setting table each.  Eq. 8
  weights apply to the setting table first (:meth:`PCATexels.blend`), so the
  images are never decompressed in memory.

uv convention: ``u`` along the image's columns, ``v`` down its rows, both
wrapping (the BTF tiles); texel centres at half-integers.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from .backend import Backend

FILTERS = ("bilinear", "nearest")


class ImageTexels:
    """The images of a plain BTF, with the texel filter ``filter`` (``bilinear`` or ``nearest``)."""

    shared_blend = False  # each setting is fetched on its own
    #: :meth:`fetch_blend` reads these texels (scalar variants: one numpy read for a whole blend).
    blends_in_numpy = True

    def __init__(self, btf, filter: str, backend: Backend):
        if filter not in FILTERS:
            raise ValueError(f"btf: filter must be bilinear or nearest, got {filter!r}")
        self.b = backend
        self.filter = filter
        self.N = len(btf)
        self.H, self.W, self.C = btf.shape
        self._load(btf)

    def _load(self, btf) -> None:
        data = btf.load_all(np.float16)
        self.texels = self.b.array(data.reshape(-1), np.float16)
        self.nbytes = int(data.nbytes)
        if self.b.scalar:  # a view, one row per texel: fetch_blend's table
            self._rows = self.texels.reshape(-1, self.C)

    # -- the filter ---------------------------------------------------------
    def taps(self, u, v) -> list:
        """Texel indices (within one image) and weights of the filter at ``(u, v)``, wrapping."""
        W, H = self.W, self.H
        x = (u - dr.floor(u)) * W - 0.5
        y = (v - dr.floor(v)) * H - 0.5
        if self.filter == "nearest":
            taps = [(dr.round(x), dr.round(y), 1.0)]
        else:
            x0, y0 = dr.floor(x), dr.floor(y)
            fx, fy = x - x0, y - y0
            taps = [(x0, y0, (1 - fx) * (1 - fy)), (x0 + 1, y0, fx * (1 - fy)),
                    (x0, y0 + 1, (1 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)]
        return [(self.texel(tx, ty), tw) for tx, ty, tw in taps]

    def stochastic_tap(self, u, v, xu, xv) -> list:
        """One texel drawn with the filter's weights by the uniform numbers ``xu, xv`` (weight 1)."""
        W, H = self.W, self.H
        x = (u - dr.floor(u)) * W - 0.5
        y = (v - dr.floor(v)) * H - 0.5
        if self.filter == "bilinear":
            x, y = dr.floor(x + xu), dr.floor(y + xv)  # x0 + 1 with probability frac(x)
        else:
            x, y = dr.round(x), dr.round(y)
        return [(self.texel(x, y), 1.0)]

    def texel(self, x, y):
        """Index of texel column ``x``, row ``y`` (float-valued, wrapped into the image)."""
        W, H = self.W, self.H
        x = x - W * dr.floor(x / W)
        y = y - H * dr.floor(y / H)
        return self.b.index(y * W + x)

    # -- reads --------------------------------------------------------------
    def fetch(self, j, taps) -> list:
        """Colour (list of C values) of stored setting ``j`` filtered with ``taps``."""
        H, W, C = self.H, self.W, self.C
        acc = [0.0] * C
        for pix, tw in taps:
            vals = self.b.gather_vector(self.texels, j * (H * W) + pix, C)
            for c in range(C):
                acc[c] = acc[c] + tw * vals[c]
        return acc


    def fetch_blend(self, weighted, taps) -> list:
        """``Σ w · fetch(j, taps)`` over ``weighted`` = [(j, w), ...], as C floats (scalar variants only).

        A scalar variant calls the BSDF once per shading point, so each drjit operation is a
        Python call: the blend's 16–64 texel reads are one numpy gather and one contraction.
        """
        J, Wj = zip(*weighted)
        P, Wp = zip(*taps)
        idx = np.add.outer(np.multiply(J, self.H * self.W), P).ravel()
        w = np.multiply.outer(np.asarray(Wj, np.float64), np.asarray(Wp, np.float64)).ravel()
        return (w @ self._rows[idx].astype(np.float64)).tolist()


class PCATexels(ImageTexels):
    """The factors of a compressed (``pca``) BTF (see the module doc)."""

    blends_in_numpy = False

    def _load(self, btf) -> None:
        model = btf.model()
        K = model.k
        P, C = self.H * self.W, self.C
        self.groups = model.groups
        self.shared_blend = self.groups == 1  # one basis for all settings: blend first, reconstruct once
        self.q = -(-K // 4)
        K4 = 4 * self.q
        half = model.coef.dtype == np.float16 and not self.b.scalar
        U = np.zeros((self.groups * P, K4), np.float16 if half else np.float32)
        U[:, :K] = np.asarray(model.coef).reshape(self.groups * P, K)
        V = np.zeros((self.N, C, K4), np.float32)
        V[..., :K] = model.basis
        self.group = self.b.array(model.group.astype(np.int32), np.int32)
        if self.b.scalar:
            self.U, self.V, self.mean = U.astype(np.float32), V, model.mean.astype(np.float32)
        else:
            self.U = self.b.array(U.reshape(-1), np.float16 if half else np.float32)
            self.V = self.b.array(V.reshape(-1))
            self.mean = self.b.array(model.mean.reshape(-1))
        self.nbytes = int(U.nbytes + V.nbytes + model.mean.nbytes)

    def fetch(self, j, taps) -> list:
        return self.reconstruct(self.blend([(j, 1.0)]), taps, j if self.groups > 1 else None)

    def blend(self, weighted) -> tuple:
        """Σ w_i · (basis, mean) of the settings ``weighted`` = [(j, w), ...]: Eq. 8 before reconstruction."""
        C, Q = self.C, self.q
        basis, mean = None, None
        for j, w in weighted:
            if self.b.scalar:
                bj, mj = self.V[int(j)] * w, self.mean[int(j)] * w
                basis, mean = (bj, mj) if basis is None else (basis + bj, mean + mj)
                continue
            bj = [[mi.Vector4f(*self.b.gather_vector(self.V, (j * C + c) * Q + q, 4)) * w for q in range(Q)]
                  for c in range(C)]
            mj = [self.b.gather(self.mean, j * C + c) * w for c in range(C)]
            if basis is None:
                basis, mean = bj, mj
            else:
                basis = [[x + y for x, y in zip(bc, ac)] for bc, ac in zip(bj, basis)]
                mean = [x + y for x, y in zip(mj, mean)]
        return basis, mean

    def reconstruct(self, setting, taps, j=None) -> list:
        """Colour (list of C values) of the filtered texels ``taps`` for a blended ``setting``.

        ``j``: a setting of the blend's group (per-view factors); None for global ones.
        """
        basis, mean = setting
        C, Q = self.C, self.q
        P = self.H * self.W
        acc = [mean[c] for c in range(C)]
        base = 0 if j is None else self.b.gather_index(self.group, j) * P
        for pix, tw in taps:
            if self.b.scalar:
                val = basis @ self.U[int(base + pix)]
                acc = [acc[c] + tw * float(val[c]) for c in range(C)]
                continue
            row = (base + pix) * Q
            u = [mi.Vector4f(*self.b.gather_vector(self.U, row + q, 4)) for q in range(Q)]
            for c in range(C):
                val = dr.dot(u[0], basis[c][0])
                for q in range(1, Q):
                    val = val + dr.dot(u[q], basis[c][q])
                acc[c] = acc[c] + tw * val
        return acc


def load_texels(btf, filter: str, backend: Backend) -> ImageTexels:
    """The texel store of ``btf``'s layout (plain images or PCA factors)."""
    return (PCATexels if btf.layout == "pca" else ImageTexels)(btf, filter, backend)
