"""Numerical core of the height-field synthesizer (see the package docstring).

Everything here works on *normalized* exemplars (zero mean, unit std) and on
flat exemplar indices ``u = row * n_cols + col``; the public wrapper in
:mod:`mitsuba_btf.heightsynth` validates input and maps back to exemplar units.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import faiss
import numpy as np
from scipy import ndimage

# Binomial 5-tap kernel (Burt & Adelson): the usual Gaussian-pyramid filter.
_BINOMIAL5 = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0


def pyramid_down(img: np.ndarray, periodic: bool) -> np.ndarray:
    """One Gaussian-pyramid step: blur with the binomial kernel, keep even pixels.

    Coarse pixel ``i`` sits on fine pixel ``2 i``; the coarse size is
    ``ceil(n / 2)`` so odd sizes lose nothing.
    """
    mode = "wrap" if periodic else "reflect"
    b = ndimage.correlate1d(img, _BINOMIAL5, axis=0, mode=mode)
    b = ndimage.correlate1d(b, _BINOMIAL5, axis=1, mode=mode)
    return np.ascontiguousarray(b[::2, ::2], dtype=np.float32)


def upsample2(img: np.ndarray, shape: tuple[int, int], periodic: bool) -> np.ndarray:
    """Linear ×2 upsampling onto ``shape`` with coarse pixel ``i`` at fine ``2 i``.

    The same operator is applied to the exemplar's coarse level and to the
    synthesized coarse level, so the two "guide" images are comparable.
    """
    h, w = shape
    out = img
    for axis, n in ((0, h), (1, w)):
        m = out.shape[axis]
        x = np.arange(n) / 2.0
        i0 = np.floor(x).astype(np.intp)
        t = (x - i0).astype(np.float32)
        i1 = i0 + 1
        if periodic:
            i0 %= m
            i1 %= m
        else:
            i0 = np.clip(i0, 0, m - 1)
            i1 = np.clip(i1, 0, m - 1)
        a = np.take(out, i0, axis=axis)
        b = np.take(out, i1, axis=axis)
        tt = t[:, None] if axis == 0 else t[None, :]
        out = a + (b - a) * tt
    return np.ascontiguousarray(out, dtype=np.float32)


def window_offsets(radius: int, step: int = 1) -> list[tuple[int, int]]:
    """Offsets ``(dy, dx)`` of a square window, row-major, spaced by ``step``."""
    r = range(-radius, radius + 1)
    return [(dy * step, dx * step) for dy in r for dx in r]


def _shifted_stack(img: np.ndarray, offsets, pad: int, mode: str, parity=None, out=None) -> np.ndarray:
    """Stack ``img[p + δ]`` for every offset δ: shape ``(len(offsets), h', w')``.

    With ``parity=(a, b)`` only pixels with ``row % 2 == a`` and ``col % 2 == b``
    are taken (one sub-pass of the 2×2 interleaved correction).
    """
    h, w = img.shape
    P = np.pad(img, pad, mode=mode)
    if parity is None:
        a, b, s = 0, 0, 1
        hh, ww = h, w
    else:
        a, b = parity
        s = 2
        hh, ww = (h - a + 1) // 2, (w - b + 1) // 2
    if out is None:
        out = np.empty((len(offsets), hh, ww), dtype=np.float32)
    for k, (dy, dx) in enumerate(offsets):
        r0, c0 = pad + a + dy, pad + b + dx
        out[k] = P[r0:r0 + s * (hh - 1) + 1:s, c0:c0 + s * (ww - 1) + 1:s]
    return out


@dataclass
class Level:
    """Exemplar-side data of one pyramid level."""

    E: np.ndarray            # (n_r, n_c) float32 exemplar values at this level
    guide: np.ndarray | None  # (n_r, n_c) upsampled coarser level, or None at the coarsest
    valid_lo: int            # first valid row/col (the neighbourhood fits inside)
    valid_hi_r: int          # last valid row
    valid_hi_c: int          # last valid col
    F: np.ndarray = None     # (n_r * n_c, d) PCA features
    F2: np.ndarray = None    # (n_r * n_c,) squared norms of F
    Pc: np.ndarray = None    # (n_cur, d) projection of the current-level window
    Pg: np.ndarray = None    # (n_guide, d) projection of the guide window
    mu_p: np.ndarray = None  # (d,) mean @ projection
    valid_idx: np.ndarray = None  # flat indices of valid positions
    K: np.ndarray = None     # (n_r * n_c, k) k-coherence table, column 0 = self


def clamp_flat(rows, cols, lv: Level, periodic: bool, n_r: int, n_c: int):
    """Flat index of (rows, cols), wrapped (periodic exemplar) or clamped to the valid region."""
    if periodic:
        return (rows % n_r) * n_c + (cols % n_c)
    rows = np.clip(rows, lv.valid_lo, lv.valid_hi_r)
    cols = np.clip(cols, lv.valid_lo, lv.valid_hi_c)
    return rows * n_c + cols


class Synthesizer:
    """Multi-resolution coordinate synthesis with k-coherence correction passes.

    Parameters are documented in :func:`mitsuba_btf.heightsynth.synthesize_height`.
    """

    def __init__(self, exemplar: np.ndarray, *, levels: int, radius: int, coarse_radius: int,
                 guide_radius: int, guide_weight: float, k: int, pca_var: float, pca_max: int,
                 exemplar_periodic: bool, knn_exclude: int):
        self.periodic_ex = exemplar_periodic
        self.radius = radius
        self.coarse_radius = coarse_radius
        self.guide_radius = guide_radius
        self.guide_weight = guide_weight
        self.k = k
        self.pca_var = pca_var
        self.pca_max = pca_max
        self.knn_exclude = knn_exclude
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        pyr = [np.ascontiguousarray(exemplar, dtype=np.float32)]
        for _ in range(levels - 1):
            pyr.append(pyramid_down(pyr[-1], exemplar_periodic))
        pyr = pyr[::-1]  # coarsest first
        self.levels: list[Level] = []
        for l, E in enumerate(pyr):
            guide = None if l == 0 else upsample2(pyr[l - 1], E.shape, exemplar_periodic)
            r = self._cur_radius(l)
            reach = max(r, 2 * guide_radius if guide is not None else 0)
            n_r, n_c = E.shape
            if exemplar_periodic:
                lo, hr, hc = 0, n_r - 1, n_c - 1
            else:
                # Keep at least a few valid positions even for tiny exemplars.
                reach = min(reach, (min(n_r, n_c) - 2) // 2)
                lo, hr, hc = reach, n_r - 1 - reach, n_c - 1 - reach
            self.levels.append(Level(E=E, guide=guide, valid_lo=lo, valid_hi_r=hr, valid_hi_c=hc))
        self.timings["pyramid"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for l in range(len(self.levels)):
            self._features(l)
        self.timings["features"] = time.perf_counter() - t0

    def _cur_radius(self, l: int) -> int:
        return self.coarse_radius if l == 0 else self.radius

    def _offsets(self, l: int):
        cur = window_offsets(self._cur_radius(l))
        g = window_offsets(self.guide_radius, 2) if l > 0 else []
        return cur, g

    def _features(self, l: int) -> None:
        """PCA-projected neighbourhood vectors of every exemplar position at level ``l``."""
        lv = self.levels[l]
        mode = "wrap" if self.periodic_ex else "reflect"
        cur, g = self._offsets(l)
        n_r, n_c = lv.E.shape
        pad = max([abs(v) for o in cur + g for v in o] + [1])
        raw_c = _shifted_stack(lv.E, cur, pad, mode).reshape(len(cur), -1)
        blocks = [raw_c]
        if g:
            raw_g = _shifted_stack(lv.guide, g, pad, mode).reshape(len(g), -1) * self.guide_weight
            blocks.append(raw_g)
        raw = np.concatenate(blocks, axis=0)  # (D, n)
        rr, cc = np.meshgrid(np.arange(lv.valid_lo, lv.valid_hi_r + 1),
                             np.arange(lv.valid_lo, lv.valid_hi_c + 1), indexing="ij")
        lv.valid_idx = (rr * n_c + cc).ravel()
        X = raw[:, lv.valid_idx].astype(np.float64)
        mu = X.mean(axis=1)
        Xc = X - mu[:, None]
        cov = Xc @ Xc.T / max(X.shape[1] - 1, 1)
        evals, evecs = np.linalg.eigh(cov)
        evals, evecs = evals[::-1], evecs[:, ::-1]
        tot = max(evals.sum(), 1e-30)
        d = int(np.searchsorted(np.cumsum(evals) / tot, self.pca_var) + 1)
        d = max(1, min(d, self.pca_max, raw.shape[0]))
        P = evecs[:, :d].astype(np.float32)  # (D, d)
        F = (P.T @ raw).T  # (n, d)
        mu_p = (mu @ P).astype(np.float32)
        F -= mu_p
        lv.F = np.ascontiguousarray(F, dtype=np.float32)
        lv.F2 = np.einsum("nd,nd->n", lv.F, lv.F)
        lv.Pc = P[:len(cur)]
        # The guide rows of P act on *weighted* guide values; fold the weight in.
        lv.Pg = P[len(cur):] * self.guide_weight if g else None
        lv.mu_p = mu_p

    # ------------------------------------------------------------------ kNN
    def knn_table(self, l: int) -> None:
        """k-coherence table (Tong et al. 2002): each position's k-1 most similar others.

        Matches closer than ``knn_exclude`` pixels are dropped: they are the
        position's own shifted copies and add no new candidate.
        """
        lv = self.levels[l]
        n = lv.E.size
        K = np.repeat(np.arange(n, dtype=np.int32)[:, None], self.k, axis=1)
        if self.k > 1:
            vi = lv.valid_idx
            Fv = np.ascontiguousarray(lv.F[vi])
            index = faiss.IndexFlatL2(Fv.shape[1])
            index.add(Fv)
            kk = min(len(vi), 4 * self.k + 8)
            _, I = index.search(Fv, kk)
            n_c = lv.E.shape[1]
            cand = vi[np.clip(I, 0, None)]
            dr = np.abs(cand // n_c - (vi // n_c)[:, None])
            dc = np.abs(cand % n_c - (vi % n_c)[:, None])
            if self.periodic_ex:
                n_r = lv.E.shape[0]
                dr = np.minimum(dr, n_r - dr)
                dc = np.minimum(dc, n_c - dc)
            ok = (np.maximum(dr, dc) > self.knn_exclude) & (I >= 0)
            # Take the first (k-1) acceptable matches per row; fall back to self.
            rank = np.cumsum(ok, axis=1)
            for j in range(1, self.k):
                sel = ok & (rank == j)
                has = sel.any(axis=1)
                col = np.argmax(sel, axis=1)
                K[vi[has], j] = cand[has, col[has]]
        lv.K = K

    def inherit_table(self, l: int) -> None:
        """k-coherence table of level ``l`` refined from level ``l-1`` (no search).

        The similar positions of a pixel's parent, moved to the same child
        offset, are good candidates for the pixel itself; this saves the
        costliest kNN search, on the finest level.
        """
        lv, pc = self.levels[l], self.levels[l - 1]
        n_r, n_c = lv.E.shape
        pn_r, pn_c = pc.E.shape
        rr, cc = np.divmod(np.arange(n_r * n_c), n_c)
        pr, pcol = np.minimum(rr // 2, pn_r - 1), np.minimum(cc // 2, pn_c - 1)
        par = pc.K[pr * pn_c + pcol]  # (n, k)
        qr, qc = np.divmod(par, pn_c)
        K = clamp_flat(2 * qr + (rr % 2)[:, None], 2 * qc + (cc % 2)[:, None], lv, self.periodic_ex, n_r, n_c)
        K[:, 0] = np.arange(n_r * n_c)
        lv.K = K.astype(np.int32)

    def shifted_tables(self, l: int, nbr):
        """``T[j][u, i]`` = flat index of ``K[u, i] - nbr[j]`` (the candidate a neighbour proposes)."""
        lv = self.levels[l]
        n_r, n_c = lv.E.shape
        kr, kc = np.divmod(lv.K, n_c)
        return [clamp_flat(kr - dy, kc - dx, lv, self.periodic_ex, n_r, n_c).astype(np.int32)
                for dy, dx in nbr]


# 3×3 neighbours whose coherent / k-coherent matches become candidates.
_NBR3 = window_offsets(1)


def level_shapes(out_shape: tuple[int, int], levels: int) -> list[tuple[int, int]]:
    """Output shape at each level, coarsest first (each coarser level halves, rounding up)."""
    shapes = [tuple(out_shape)]
    for _ in range(levels - 1):
        h, w = shapes[-1]
        shapes.append(((h + 1) // 2, (w + 1) // 2))
    return shapes[::-1]


def _subpass_query(syn: Synthesizer, l: int, cur_img: np.ndarray, Gq, parity, mode, buf):
    """PCA features of the output pixels of one sub-pass, ``(n_sub, d)`` float32."""
    lv = syn.levels[l]
    cur, _ = syn._offsets(l)
    r = syn._cur_radius(l)
    stack = _shifted_stack(cur_img, cur, r, mode, parity=parity, out=buf)
    d = lv.Pc.shape[1]
    q = lv.Pc.T @ stack.reshape(len(cur), -1)
    if Gq is not None:
        a, b = parity
        q += Gq[:, a::2, b::2].reshape(d, -1)
    else:
        q -= lv.mu_p[:, None]
    return np.ascontiguousarray(q.T)


def _pick(dist: np.ndarray, rng, eps: float) -> np.ndarray:
    """Column of the best candidate per row; with ``eps > 0`` a uniformly random one
    among those within ``(1 + eps)`` of the best (Efros & Leung 1999)."""
    if eps <= 0:
        return np.argmin(dist, axis=1)
    best = dist.min(axis=1, keepdims=True)
    ok = dist <= best + eps * np.abs(best) + 1e-6
    score = rng.random(dist.shape, dtype=np.float32) * ok
    return np.argmax(score, axis=1)


def _correct(syn: Synthesizer, l: int, S: np.ndarray, Gq, T, rng, mode: str, eps: float, chunk: int,
             n_random: int, coherence: float = 0.0) -> None:
    """One correction pass (4 interleaved sub-passes, Lefebvre & Hoppe 2005), in place on ``S``.

    Each pixel picks, among the k-coherence candidates proposed by its 3×3
    neighbours (plus ``n_random`` uniformly random positions), the one whose
    exemplar neighbourhood best matches the pixel's current neighbourhood.
    """
    lv = syn.levels[l]
    h, w = S.shape
    for parity in rng.permutation(4):
        a, b = int(parity) // 2, int(parity) % 2
        cur_img = lv.E.ravel()[S]
        q = _subpass_query(syn, l, cur_img, Gq, (a, b), mode, None)
        Sp = np.pad(S, 1, mode=mode)
        hh, ww = (h - a + 1) // 2, (w - b + 1) // 2
        cands = []
        for j, (dy, dx) in enumerate(_NBR3):
            r0, c0 = 1 + a + dy, 1 + b + dx
            Sn = Sp[r0:r0 + 2 * (hh - 1) + 1:2, c0:c0 + 2 * (ww - 1) + 1:2].ravel()
            cands.append(T[j][Sn])
        if n_random > 0:
            cands.append(rng.choice(lv.valid_idx, size=(hh * ww, n_random)).astype(np.int32))
        cand = np.concatenate(cands, axis=1)  # (n_sub, 9k [+ n_random])
        new = np.empty(len(cand), dtype=np.int32)
        k = syn.k
        for s in range(0, len(cand), chunk):
            cc_ = cand[s:s + chunk]
            qq = q[s:s + chunk]
            G = lv.F[cc_]  # (c, M, d)
            dist = lv.F2[cc_] - 2.0 * np.einsum("cmd,cd->cm", G, qq)
            if coherence > 0:
                # Image-analogies-style coherence (Hertzmann et al. 2001), counted
                # per candidate: a candidate that continues the patches of more
                # neighbours is preferred, so seam zones collapse to clean seams.
                dist += np.einsum("cd,cd->c", qq, qq)[:, None]
                np.maximum(dist, 0.0, out=dist)
                coh = cc_[:, 0::k]
                agree = (cc_[:, :, None] == coh[:, None, :]).sum(axis=2)
                dist *= 1.0 + coherence * (len(_NBR3) - agree) / len(_NBR3)
            col = _pick(dist, rng, eps)
            new[s:s + chunk] = cc_[np.arange(len(cc_)), col]
        S[a::2, b::2] = new.reshape(hh, ww)


def quilt_init(lv: Level, shape, rng, *, block: int, overlap: int, tileable: bool, periodic_ex: bool,
               eps: float) -> np.ndarray:
    """Coarse coordinate map tiled with exemplar blocks chosen to agree on their overlaps.

    Blocks are placed in raster order; each is drawn at random among the
    exemplar blocks whose sum of squared differences over the already-filled
    part of its footprint is within ``(1 + eps)`` of the best, and fills only
    the still-empty pixels.  With ``tileable`` the footprints wrap, so the
    last blocks of a row/column are matched against the first ones too.
    """
    E = lv.E
    n_r, n_c = E.shape
    h, w = shape
    B = int(max(2, min(block, n_r - 2 * lv.valid_lo if not periodic_ex else n_r,
                       n_c - 2 * lv.valid_lo if not periodic_ex else n_c)))
    O = int(min(overlap, B - 1))
    step = B - O
    if periodic_ex:
        orr, occ = np.meshgrid(np.arange(n_r), np.arange(n_c), indexing="ij")
    else:
        orr, occ = np.meshgrid(np.arange(lv.valid_lo, max(lv.valid_lo, lv.valid_hi_r - B + 1) + 1),
                               np.arange(lv.valid_lo, max(lv.valid_lo, lv.valid_hi_c - B + 1) + 1),
                               indexing="ij")
    orr, occ = orr.ravel(), occ.ravel()
    d = np.arange(B)
    pr = orr[:, None, None] + d[None, :, None]
    pc = occ[:, None, None] + d[None, None, :]
    pidx = clamp_flat(pr, pc, lv, periodic_ex, n_r, n_c)  # (n_cand, B, B) flat exemplar indices
    pval = E.ravel()[pidx]
    S = np.zeros((h, w), dtype=np.int64)
    filled = np.zeros((h, w), dtype=bool)
    ys = range(0, h, step) if tileable else range(0, max(h - O, 1), step)
    xs = range(0, w, step) if tileable else range(0, max(w - O, 1), step)
    for y0 in ys:
        for x0 in xs:
            if tileable:
                rows, cols = (y0 + d) % h, (x0 + d) % w
            else:
                rows, cols = d[d + y0 < h] + y0, d[d + x0 < w] + x0
            bh, bw = len(rows), len(cols)
            m = filled[np.ix_(rows, cols)]
            if m.any():
                tgt = E.ravel()[S[np.ix_(rows, cols)][m]]
                err = ((pval[:, :bh, :bw][:, m] - tgt) ** 2).sum(axis=1)
                best = err.min()
                ok = np.flatnonzero(err <= best * (1.0 + eps) + 1e-9)
                pick = ok[rng.integers(len(ok))]
            else:
                pick = rng.integers(len(orr))
            sub = S[np.ix_(rows, cols)]
            sub[~m] = pidx[pick, :bh, :bw][~m]
            S[np.ix_(rows, cols)] = sub
            filled[np.ix_(rows, cols)] = True
    return S.astype(np.int32)


def synthesize_coords(syn: Synthesizer, out_shape, rng: np.random.Generator, *, tileable: bool,
                      passes, coarse_passes: int, jitter, eps_coarse: float, eps: float,
                      chunk: int, timings: dict, block: int = 12, n_random: int = 2, eps_quilt: float = 0.3, coherence: float = 0.0, debug=None) -> np.ndarray:
    """Synthesize the flat exemplar index of every output pixel at the finest level."""
    L = len(syn.levels)
    shapes = level_shapes(out_shape, L)
    mode = "wrap" if tileable else "reflect"
    periodic_ex = syn.periodic_ex
    # ---- coarsest level: a patch-based start (image quilting without the
    # cut, Efros & Freeman 2001) so that the map is coherent from the start,
    # then the same correction as on the finer levels.
    t0 = time.perf_counter()
    lv = syn.levels[0]
    S = quilt_init(lv, shapes[0], rng, block=block, overlap=max(1, block // 4), tileable=tileable,
                   periodic_ex=periodic_ex, eps=eps_quilt)
    syn.knn_table(0)
    T = syn.shifted_tables(0, _NBR3)
    for _ in range(coarse_passes):
        _correct(syn, 0, S, None, T, rng, mode, eps_coarse, chunk, n_random, coherence)
    timings["level0"] = time.perf_counter() - t0
    if debug is not None:
        debug.append((lv.E.ravel()[S].copy(), S.copy(), lv.E.shape))
    # ---- finer levels: coordinate upsampling, then k-coherence correction.
    for l in range(1, L):
        t0 = time.perf_counter()
        lv, pc = syn.levels[l], syn.levels[l - 1]
        n_r, n_c = lv.E.shape
        h, w = shapes[l]
        pr, pcc = np.divmod(S, pc.E.shape[1])
        ii, jj = np.arange(h), np.arange(w)
        # Child (2i+a, 2j+b) of coarse pixel (i, j) copies its parent's exemplar
        # coordinate scaled ×2 plus the same offset: patches stay coherent.
        R = 2 * pr[ii // 2][:, jj // 2] + (ii % 2)[:, None]
        C = 2 * pcc[ii // 2][:, jj // 2] + (jj % 2)[None, :]
        amp = jitter[l] if l < len(jitter) else 0
        if amp > 0:
            R = R + np.rint(rng.uniform(-amp, amp, size=R.shape)).astype(R.dtype)
            C = C + np.rint(rng.uniform(-amp, amp, size=C.shape)).astype(C.dtype)
        coarse_img = pc.E.ravel()[S]
        S = clamp_flat(R, C, lv, periodic_ex, n_r, n_c).astype(np.int32)
        Gs = upsample2(coarse_img, (h, w), tileable)
        g = window_offsets(syn.guide_radius, 2)
        gstack = _shifted_stack(Gs, g, 2 * syn.guide_radius, mode).reshape(len(g), -1)
        d = lv.Pc.shape[1]
        Gq = (lv.Pg.T @ gstack).reshape(d, h, w) - lv.mu_p[:, None, None]
        t1 = time.perf_counter()
        if l == L - 1 and L > 2:
            syn.inherit_table(l)
        else:
            syn.knn_table(l)
        T = syn.shifted_tables(l, _NBR3)
        timings[f"level{l}_knn"] = time.perf_counter() - t1
        n_pass = passes[l] if l < len(passes) else passes[-1]
        for _ in range(n_pass):
            _correct(syn, l, S, Gq, T, rng, mode, eps, chunk, 0, coherence)
        timings[f"level{l}"] = time.perf_counter() - t0
        if debug is not None:
            debug.append((lv.E.ravel()[S].copy(), S.copy(), lv.E.shape))
    return S
