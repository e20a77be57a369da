"""Numerical core of the height-field synthesizer (see the package docstring).

Everything here works on a *normalized* exemplar (zero mean, unit std) and on
flat exemplar indices ``u = row * n_cols + col``; the public wrapper in
:mod:`mitsuba_btf.heightsynth` validates input and maps back to exemplar units.
Level 0 is the coarsest pyramid level throughout.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import faiss
import numpy as np
from scipy import ndimage

# Binomial 5-tap kernel (Burt & Adelson 1983): the usual Gaussian-pyramid filter.
_BINOMIAL5 = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0


@dataclass(frozen=True)
class Params:
    """Resolved tuning parameters: every field is required, the defaults live in ``DEFAULT_OPTIONS``
    of the package (:func:`mitsuba_btf.heightsynth.synthesize_height` resolves them)."""

    levels: int
    passes: tuple[int, ...]   # correction passes per level, coarsest first (len == levels)
    radius: int
    coarse_radius: int
    guide_radius: int
    guide_weight: float
    k: int
    block: int
    eps_quilt: float
    eps: float
    n_random: int
    coherence: float
    usage: float
    pca_var: float
    pca_max: int
    knn_exclude: int
    inherit_from: int | None
    exemplar_periodic: bool
    margin: int | None
    window_sigma: float | None
    tol: float
    chunk: int
    finest_k: int             # k on the finest level (1: coherent candidates only)


# ---------------------------------------------------------------------- image helpers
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

    The same operator makes the exemplar's and the output's "guide" (coarser
    level seen at this level's resolution), so the two are comparable.
    """
    out = img
    for axis, n in ((0, shape[0]), (1, shape[1])):
        m = out.shape[axis]
        x = np.arange(n) / 2.0
        i0 = np.floor(x).astype(np.intp)
        t = (x - i0).astype(np.float32)
        i1 = i0 + 1
        if periodic:
            i0, i1 = i0 % m, i1 % m
        else:
            i0, i1 = np.clip(i0, 0, m - 1), np.clip(i1, 0, m - 1)
        a, b = np.take(out, i0, axis=axis), np.take(out, i1, axis=axis)
        out = a + (b - a) * (t[:, None] if axis == 0 else t[None, :])
    return np.ascontiguousarray(out, dtype=np.float32)


def window_offsets(radius: int, step: int = 1) -> list[tuple[int, int]]:
    """Offsets ``(dy, dx)`` of a square window, row-major, spaced by ``step``."""
    r = range(-radius, radius + 1)
    return [(dy * step, dx * step) for dy in r for dx in r]


def _shifted_stack(img: np.ndarray, offsets, pad: int, mode: str, parity=None) -> np.ndarray:
    """Stack ``img[p + δ]`` for every offset δ: shape ``(len(offsets), h', w')``.

    With ``parity=(a, b)`` only pixels with ``row % 2 == a`` and ``col % 2 == b``
    are taken (one sub-pass of the 2×2 interleaved correction).
    """
    h, w = img.shape
    P = np.pad(img, pad, mode=mode)
    if parity is None:
        a, b, s, hh, ww = 0, 0, 1, h, w
    else:
        a, b = parity
        s, hh, ww = 2, (h - a + 1) // 2, (w - b + 1) // 2
    out = np.empty((len(offsets), hh, ww), dtype=np.float32)
    for k, (dy, dx) in enumerate(offsets):
        r0, c0 = pad + a + dy, pad + b + dx
        out[k] = P[r0:r0 + s * (hh - 1) + 1:s, c0:c0 + s * (ww - 1) + 1:s]
    return out


def level_shapes(out_shape: tuple[int, int], levels: int) -> list[tuple[int, int]]:
    """Output shape at each level, coarsest first (each coarser level halves, rounding up)."""
    shapes = [tuple(out_shape)]
    for _ in range(levels - 1):
        h, w = shapes[-1]
        shapes.append(((h + 1) // 2, (w + 1) // 2))
    return shapes[::-1]


# ---------------------------------------------------------------------- exemplar side
@dataclass
class Level:
    """Exemplar-side data of one pyramid level."""

    E: np.ndarray              # (n_r, n_c) float32 exemplar values
    guide: np.ndarray | None   # (n_r, n_c) coarser level upsampled to this one; None at level 0
    lo: int                    # valid positions: rows lo..hi_r, cols lo..hi_c
    hi_r: int
    hi_c: int
    valid_idx: np.ndarray = None  # flat indices of the valid positions
    F: np.ndarray = None       # (n_r * n_c, d) PCA features of every position
    F2: np.ndarray = None      # (n_r * n_c,) their squared norms
    Pc: np.ndarray = None      # (n_cur, d) projection of the raw current-level window
    Pg: np.ndarray = None      # (n_guide, d) projection of the raw guide window
    mu_p: np.ndarray = None    # (d,) projected mean, subtracted from every feature
    K: np.ndarray = None       # (n_r * n_c, k) int32 k-coherence table, column 0 = self


class ExemplarPyramid:
    """Gaussian pyramid of the exemplar with neighbourhood features and similarity sets."""

    def __init__(self, exemplar: np.ndarray, p: Params):
        self.p = p
        per = p.exemplar_periodic
        pyr = [np.ascontiguousarray(exemplar, dtype=np.float32)]
        for _ in range(p.levels - 1):
            pyr.append(pyramid_down(pyr[-1], per))
        pyr = pyr[::-1]
        self.levels: list[Level] = []
        for l, E in enumerate(pyr):
            guide = None if l == 0 else upsample2(pyr[l - 1], E.shape, per)
            n_r, n_c = E.shape
            if per:
                lo, hr, hc = 0, n_r - 1, n_c - 1
            else:
                # By default every position is a candidate (features near the
                # border see a mirrored neighbourhood): excluding a border ring
                # at each level would leave the exemplar's rim unused and bias
                # the output histogram.
                reach = max(self.cur_radius(l), 2 * p.guide_radius if l else 0)
                if p.margin is not None:
                    reach = min(reach, int(p.margin))
                reach = max(0, min(reach, (min(n_r, n_c) - 2) // 2))
                lo, hr, hc = reach, n_r - 1 - reach, n_c - 1 - reach
            self.levels.append(Level(E=E, guide=guide, lo=lo, hi_r=hr, hi_c=hc))
        for l in range(len(self.levels)):
            self._features(l)

    def cur_radius(self, l: int) -> int:
        return self.p.coarse_radius if l == 0 else self.p.radius

    def offsets(self, l: int):
        """(current-level window, guide window) offsets at level ``l``."""
        cur = window_offsets(self.cur_radius(l))
        g = window_offsets(self.p.guide_radius, 2) if l > 0 else []
        return cur, g

    def clamp(self, l: int, rows, cols) -> np.ndarray:
        """Flat index of (rows, cols): wrapped for a periodic exemplar, else clamped to the valid region."""
        lv = self.levels[l]
        n_r, n_c = lv.E.shape
        if self.p.exemplar_periodic:
            return (rows % n_r) * n_c + (cols % n_c)
        return np.clip(rows, lv.lo, lv.hi_r) * n_c + np.clip(cols, lv.lo, lv.hi_c)

    def _features(self, l: int) -> None:
        """PCA-projected neighbourhood vectors (Wei & Levoy 2000) of every position at level ``l``.

        The vector is the current level's window plus the coarser level's
        (upsampled, step-2) window, so a match agrees on both scales.
        """
        p, lv = self.p, self.levels[l]
        mode = "wrap" if p.exemplar_periodic else "reflect"
        cur, g = self.offsets(l)
        n_c = lv.E.shape[1]
        pad = max([abs(v) for o in cur + g for v in o] + [1])
        wc = np.ones(len(cur))
        if p.window_sigma:
            # Efros & Leung's Gaussian fall-off: pixels near the centre count most.
            wc = np.exp(-np.array([dy * dy + dx * dx for dy, dx in cur]) / (2.0 * p.window_sigma ** 2))
            wc *= len(cur) / wc.sum()
        sw = np.sqrt(np.concatenate([wc, np.full(len(g), p.guide_weight ** 2)])).astype(np.float32)[:, None]
        blocks = [_shifted_stack(lv.E, cur, pad, mode).reshape(len(cur), -1)]
        if g:
            blocks.append(_shifted_stack(lv.guide, g, pad, mode).reshape(len(g), -1))
        raw = np.concatenate(blocks, axis=0) * sw  # (D, n), weighted
        rr, cc = np.meshgrid(np.arange(lv.lo, lv.hi_r + 1), np.arange(lv.lo, lv.hi_c + 1), indexing="ij")
        lv.valid_idx = (rr * n_c + cc).ravel()
        # A few thousand positions pin down a <= 50×50 covariance; all of them
        # would only make the (BLAS-thread-bound) product slower.
        sub = lv.valid_idx[::max(1, len(lv.valid_idx) // 8192)]
        X = raw[:, sub].astype(np.float64)
        mu = X.mean(axis=1)
        Xc = X - mu[:, None]
        cov = np.einsum("in,jn->ij", Xc, Xc) / max(X.shape[1] - 1, 1)
        evals, evecs = np.linalg.eigh(cov)
        evals, evecs = evals[::-1], evecs[:, ::-1]
        frac = np.cumsum(evals) / max(float(evals.sum()), 1e-30)
        d = int(np.searchsorted(frac, p.pca_var) + 1)
        d = max(1, min(d, p.pca_max, raw.shape[0]))
        P = evecs[:, :d].astype(np.float32)  # (D, d)
        mu_p = (mu @ P).astype(np.float32)
        lv.F = np.ascontiguousarray(np.einsum("Dd,Dn->nd", P, raw) - mu_p, dtype=np.float32)
        lv.F2 = np.einsum("nd,nd->n", lv.F, lv.F)
        # P acts on *weighted* values; fold the weights in so that the output
        # side can project raw values.
        Pw = P * sw
        lv.Pc = np.ascontiguousarray(Pw[:len(cur)])
        lv.Pg = np.ascontiguousarray(Pw[len(cur):]) if g else None
        lv.mu_p = mu_p

    def knn_table(self, l: int) -> None:
        """k-coherence table (Tong et al. 2002): each position's k-1 most similar others.

        Exact nearest neighbours of the PCA features (faiss flat search — on
        the coarse level this runs on, brute force beats any tree).  Matches
        within ``knn_exclude`` px of the position are its own shifted copies,
        not new candidates, and are skipped.
        """
        p, lv = self.p, self.levels[l]
        n = lv.E.size
        K = np.repeat(np.arange(n, dtype=np.int32)[:, None], p.k, axis=1)
        if p.k > 1 and len(lv.valid_idx) > 1:
            vi = lv.valid_idx
            Fv = np.ascontiguousarray(lv.F[vi])
            index = faiss.IndexFlatL2(Fv.shape[1])
            index.add(Fv)
            kk = min(len(vi), 4 * p.k + 8)
            nthreads = faiss.omp_get_max_threads()
            faiss.omp_set_num_threads(1)  # tiny search: threads only add contention
            try:
                _, I = index.search(Fv, kk)
            finally:
                faiss.omp_set_num_threads(nthreads)
            n_r, n_c = lv.E.shape
            cand = vi[np.clip(I, 0, None)]
            dr = np.abs(cand // n_c - (vi // n_c)[:, None])
            dc = np.abs(cand % n_c - (vi % n_c)[:, None])
            if p.exemplar_periodic:
                dr, dc = np.minimum(dr, n_r - dr), np.minimum(dc, n_c - dc)
            ok = (np.maximum(dr, dc) > p.knn_exclude) & (I >= 0)
            rank = np.cumsum(ok, axis=1)
            for j in range(1, p.k):
                sel = ok & (rank == j)
                has = sel.any(axis=1)
                K[vi[has], j] = cand[has, np.argmax(sel, axis=1)[has]]
        lv.K = K

    def inherit_table(self, l: int) -> None:
        """k-coherence table of level ``l`` refined from level ``l-1`` without a search.

        A parent's similar positions, moved ×2 plus the child's offset, are good
        candidates for the child; this replaces the costly all-pairs searches
        on the large levels.
        """
        lv, pc = self.levels[l], self.levels[l - 1]
        n_r, n_c = lv.E.shape
        pn_r, pn_c = pc.E.shape
        rr, cc = np.divmod(np.arange(n_r * n_c), n_c)
        par = pc.K[np.minimum(rr // 2, pn_r - 1) * pn_c + np.minimum(cc // 2, pn_c - 1)]  # (n, k)
        qr, qc = np.divmod(par, pn_c)
        K = self.clamp(l, 2 * qr + (rr % 2)[:, None], 2 * qc + (cc % 2)[:, None])
        K[:, 0] = np.arange(n_r * n_c)
        lv.K = K.astype(np.int32)

    def shifted_tables(self, l: int, nbr) -> list[np.ndarray]:
        """``T[j][u, i]`` = flat index of ``K[u, i] - nbr[j]``: what neighbour ``j`` proposes."""
        lv = self.levels[l]
        kr, kc = np.divmod(lv.K, lv.E.shape[1])
        return [self.clamp(l, kr - dy, kc - dx).astype(np.int32) for dy, dx in nbr]


# ---------------------------------------------------------------------- output side
# 3×3 neighbours whose coherent / k-coherent matches become candidates.
_NBR3 = window_offsets(1)


def _subpass_query(pyr: ExemplarPyramid, l: int, cur_img: np.ndarray, Gq, parity, mode: str) -> np.ndarray:
    """PCA features of the output pixels of one sub-pass, ``(n_sub, d)`` float32."""
    lv = pyr.levels[l]
    cur, _ = pyr.offsets(l)
    stack = _shifted_stack(cur_img, cur, pyr.cur_radius(l), mode, parity=parity)
    q = np.einsum("Dd,Dn->dn", lv.Pc, stack.reshape(len(cur), -1))
    if Gq is not None:
        a, b = parity
        q += Gq[:, a::2, b::2].reshape(q.shape[0], -1)
    else:
        q -= lv.mu_p[:, None]
    return np.ascontiguousarray(q.T)


def _pick(dist: np.ndarray, rng: np.random.Generator, eps: float) -> np.ndarray:
    """Column of the best candidate per row; with ``eps > 0`` a uniformly random one
    among those within ``(1 + eps)`` of the best (Efros & Leung 1999)."""
    if eps <= 0:
        return np.argmin(dist, axis=1)
    best = dist.min(axis=1, keepdims=True)
    ok = dist <= best + eps * np.abs(best) + 1e-6
    return np.argmax(rng.random(dist.shape, dtype=np.float32) * ok, axis=1)


def correct_pass(pyr: ExemplarPyramid, l: int, S: np.ndarray, Gq, T, rng: np.random.Generator,
                 mode: str, n_random: int = 0) -> dict:
    """One correction pass (4 interleaved sub-passes, Lefebvre & Hoppe 2005), in place on ``S``.

    Each pixel picks, among the k-coherence candidates proposed by its 3×3
    neighbours (plus ``n_random`` random positions), the one whose exemplar
    neighbourhood is nearest to the pixel's current neighbourhood, with
    multiplicative penalties:

    * coherence (after Hertzmann et al.'s image analogies, counted per
      candidate): a candidate that continues the patches of fewer of the 9
      neighbours costs more, so seam zones collapse to clean seams instead of
      a mosaic of single pixels;
    * usage: exemplar positions already used more than their uniform share
      (smoothed over 5×5) cost more, which keeps the output histogram close to
      the exemplar's and discourages copying one region over and over.

    Pixels whose 3×3 neighbours all continue their patch and whose
    neighbourhood already matches (squared distance <= ``tol`` × mean feature
    energy) are skipped: they would pick themselves.

    Returns
    -------
    dict
        ``pixels``, ``active`` (evaluated) and ``changed`` counts.
    """
    p, lv = pyr.p, pyr.levels[l]
    h, w = S.shape
    # On the finest level the coherent candidates win ~99 % of the time, so the
    # similar-set ones may be skipped there (half the candidate evaluations).
    k = min(p.k, p.finest_k) if l == len(pyr.levels) - 1 and len(pyr.levels) > 1 else p.k
    n_nb = len(_NBR3)
    tau = p.tol * float(lv.F2.mean())
    share = S.size / max(len(lv.valid_idx), 1)
    stats = {"active": 0, "changed": 0, "pixels": 0}
    for parity in rng.permutation(4):
        a, b = int(parity) // 2, int(parity) % 2
        hh, ww = (h - a + 1) // 2, (w - b + 1) // 2
        if hh <= 0 or ww <= 0:
            continue
        q = _subpass_query(pyr, l, lv.E.ravel()[S], Gq, (a, b), mode)
        Sp = np.pad(S, 1, mode=mode)
        cur = S[a::2, b::2].ravel()
        nbr = np.empty((n_nb, len(cur)), dtype=np.int32)
        coh = np.empty((n_nb, len(cur)), dtype=np.int32)
        for j, (dy, dx) in enumerate(_NBR3):
            r0, c0 = 1 + a + dy, 1 + b + dx
            nbr[j] = Sp[r0:r0 + 2 * (hh - 1) + 1:2, c0:c0 + 2 * (ww - 1) + 1:2].ravel()
            coh[j] = T[j][nbr[j], 0]
        diff = lv.F[cur] - q
        ds = np.einsum("nd,nd->n", diff, diff)
        act = np.flatnonzero(~(coh == cur).all(axis=0) | (ds > tau))
        stats["pixels"] += len(cur)
        stats["active"] += len(act)
        if len(act) == 0:
            continue
        nbr_a = nbr[:, act]
        cand = np.concatenate([T[j][nbr_a[j], :k] for j in range(n_nb)], axis=1)  # (n_act, 9k)
        if n_random > 0:
            rnd = rng.choice(lv.valid_idx, size=(len(act), n_random)).astype(np.int32)
            cand = np.concatenate([cand, rnd], axis=1)
        qa = q[act]
        pen = None
        if p.coherence > 0:
            ca = coh[:, act].T  # (n_act, 9)
            agree = (ca[:, :, None] == ca[:, None, :]).sum(axis=2, dtype=np.int16)
            # Similar-set and random candidates continue no neighbour: full penalty.
            pen = np.full(cand.shape, 1.0 + p.coherence, dtype=np.float32)
            pen[:, 0:n_nb * k:k] = 1.0 + p.coherence * (n_nb - agree) / n_nb
        over = None
        if p.usage > 0:
            cnt = np.bincount(S.ravel(), minlength=lv.E.size).reshape(lv.E.shape).astype(np.float32)
            cnt = ndimage.uniform_filter(cnt, 5, mode="constant")
            over = (1.0 + p.usage * np.maximum(cnt.ravel() / share - 1.0, 0.0)).astype(np.float32)
        new = np.empty(len(act), dtype=np.int32)
        for s0 in range(0, len(act), p.chunk):
            cc_ = cand[s0:s0 + p.chunk]
            qq = qa[s0:s0 + p.chunk]
            # ||F - q||^2 = |F|^2 - 2 F.q + |q|^2; the last term matters only
            # for the multiplicative penalties below.
            dist = lv.F2[cc_] - 2.0 * np.einsum("cmd,cd->cm", lv.F[cc_], qq)
            if pen is not None or over is not None:
                dist += np.einsum("cd,cd->c", qq, qq)[:, None]
                np.maximum(dist, 0.0, out=dist)
                if pen is not None:
                    dist *= pen[s0:s0 + p.chunk]
                if over is not None:
                    dist *= over[cc_]
            col = _pick(dist, rng, p.eps)
            new[s0:s0 + p.chunk] = cc_[np.arange(len(cc_)), col]
        stats["changed"] += int(np.count_nonzero(new != cur[act]))
        cur[act] = new
        S[a::2, b::2] = cur.reshape(hh, ww)
    return stats


def quilt_init(pyr: ExemplarPyramid, shape, rng: np.random.Generator, tileable: bool) -> np.ndarray:
    """Coarsest-level map tiled with exemplar blocks that agree on their overlaps.

    Image quilting without the cut (Efros & Freeman 2001): blocks are placed
    in raster order; each is drawn at random among the exemplar blocks whose
    squared difference over the already-filled part of its footprint is
    within ``(1 + eps_quilt)`` of the best, and fills only the empty pixels.
    With ``tileable`` the footprints wrap, so the last blocks of a row/column
    are matched against the first ones too.  This gives the coarse map the
    coherent patches that Lefebvre & Hoppe get from jittered upsampling of a
    Gaussian *stack*, which a pyramid's tiny coarsest exemplar cannot offer.
    """
    p, lv = pyr.p, pyr.levels[0]
    E = lv.E
    n_r, n_c = E.shape
    h, w = shape
    per = p.exemplar_periodic
    span_r = n_r if per else lv.hi_r - lv.lo + 1
    span_c = n_c if per else lv.hi_c - lv.lo + 1
    B = int(max(2, min(p.block, span_r, span_c)))
    O = int(min(max(1, B // 4), B - 1))
    step = B - O
    if per:
        orr, occ = np.meshgrid(np.arange(n_r), np.arange(n_c), indexing="ij")
    else:
        orr, occ = np.meshgrid(np.arange(lv.lo, lv.hi_r - B + 2), np.arange(lv.lo, lv.hi_c - B + 2), indexing="ij")
    orr, occ = orr.ravel(), occ.ravel()
    d = np.arange(B)
    pidx = pyr.clamp(0, orr[:, None, None] + d[None, :, None], occ[:, None, None] + d[None, None, :])
    pval = E.ravel()[pidx]  # (n_cand, B, B)
    S = np.zeros((h, w), dtype=np.int64)
    filled = np.zeros((h, w), dtype=bool)
    ys = list(range(0, h, step)) if tileable else list(range(0, max(h - O, 1), step))
    xs = list(range(0, w, step)) if tileable else list(range(0, max(w - O, 1), step))
    placed: dict[tuple[int, int], int] = {}
    for bi, y0 in enumerate(ys):
        for bj, x0 in enumerate(xs):
            if tileable:
                rows, cols = (y0 + d) % h, (x0 + d) % w
            else:
                rows, cols = y0 + d[d + y0 < h], x0 + d[d + x0 < w]
            bh, bw = len(rows), len(cols)
            ix = np.ix_(rows, cols)
            m = filled[ix]
            # The best overlap match is usually the exemplar's own continuation
            # of a neighbouring block; always taking it would re-assemble the
            # exemplar (verbatim tiling), so blocks near such continuations are
            # excluded.
            allowed = np.ones(len(orr), dtype=bool)
            for di, dj in ((0, -1), (-1, 0), (0, 1), (1, 0)):
                key = (bi + di, bj + dj)
                if tileable:
                    key = (key[0] % len(ys), key[1] % len(xs))
                if key in placed and key != (bi, bj):
                    nb = placed[key]
                    dr = np.abs(orr - (orr[nb] - di * step))
                    dc = np.abs(occ - (occ[nb] - dj * step))
                    if per:
                        dr, dc = np.minimum(dr, n_r - dr), np.minimum(dc, n_c - dc)
                    allowed &= np.maximum(dr, dc) >= B // 2
            if not allowed.any():
                allowed[:] = True
            if m.any():
                tgt = E.ravel()[S[ix][m]]
                err = ((pval[:, :bh, :bw][:, m] - tgt) ** 2).sum(axis=1)
                err[~allowed] = np.inf
                ok = np.flatnonzero(err <= err.min() * (1.0 + p.eps_quilt) + 1e-9)
            else:
                ok = np.flatnonzero(allowed)
            pick = int(ok[rng.integers(len(ok))])
            placed[(bi, bj)] = pick
            sub = S[ix]
            sub[~m] = pidx[pick, :bh, :bw][~m]
            S[ix] = sub
            filled[ix] = True
    return S.astype(np.int32)


def upsample_coords(pyr: ExemplarPyramid, l: int, S: np.ndarray, shape) -> np.ndarray:
    """Coherent coordinate upsampling (Lefebvre & Hoppe 2005, Sec. 3.1), pyramid form.

    Child ``(2i + a, 2j + b)`` of coarse pixel ``(i, j)`` takes the parent's
    exemplar coordinate ×2 plus the same offset, so patches stay patches.
    """
    pr, pc = np.divmod(S, pyr.levels[l - 1].E.shape[1])
    ii, jj = np.arange(shape[0]), np.arange(shape[1])
    R = 2 * pr[ii // 2][:, jj // 2] + (ii % 2)[:, None]
    C = 2 * pc[ii // 2][:, jj // 2] + (jj % 2)[None, :]
    return pyr.clamp(l, R, C).astype(np.int32)


def synthesize(pyr: ExemplarPyramid, out_shape, rng: np.random.Generator, tileable: bool,
               timings: dict) -> np.ndarray:
    """Flat exemplar index of every output pixel at the finest level, ``(h, w)`` int32."""
    p = pyr.p
    L = len(pyr.levels)
    shapes = level_shapes(out_shape, L)
    mode = "wrap" if tileable else "reflect"
    activity = []
    S = None
    for l in range(L):
        t0 = time.perf_counter()
        lv = pyr.levels[l]
        h, w = shapes[l]
        if l == 0:
            S = quilt_init(pyr, (h, w), rng, tileable)
            Gq = None
        else:
            coarse_img = pyr.levels[l - 1].E.ravel()[S]
            S = upsample_coords(pyr, l, S, (h, w))
            # The coarser level's *result* guides this level; its projection
            # is fixed during the level's passes, so it is computed once.
            g = window_offsets(p.guide_radius, 2)
            Gs = upsample2(coarse_img, (h, w), tileable)
            gstack = _shifted_stack(Gs, g, 2 * p.guide_radius, mode).reshape(len(g), -1)
            Gq = np.einsum("Dd,Dn->dn", lv.Pg, gstack).reshape(-1, h, w) - lv.mu_p[:, None, None]
        t1 = time.perf_counter()
        if l > 0 and p.inherit_from is not None and l >= p.inherit_from:
            pyr.inherit_table(l)
        else:
            pyr.knn_table(l)
        T = pyr.shifted_tables(l, _NBR3)
        timings[f"level{l}_tables"] = time.perf_counter() - t1
        for _ in range(p.passes[l]):
            st = correct_pass(pyr, l, S, Gq, T, rng, mode, n_random=p.n_random if l == 0 else 0)
            activity.append((l, st["active"] / max(st["pixels"], 1), st["changed"] / max(st["pixels"], 1)))
        timings[f"level{l}"] = time.perf_counter() - t0
    timings["activity"] = activity
    return S


def seam_pixels(coords: np.ndarray) -> np.ndarray:
    """Pixels next to a seam: a 4-neighbour that does not continue their patch.

    Inside a patch the right neighbour's source is one column on and the
    lower one's one row down.  Both pixels of a broken pair are marked.  The
    image border is not a seam, and neither is the wrap of a tileable output
    (pad ``coords`` periodically first to see those).

    Parameters
    ----------
    coords : ndarray (h, w, 2) int, ``(row, col)`` of each pixel's source

    Returns
    -------
    ndarray (h, w) bool
    """
    R, C = coords[..., 0], coords[..., 1]
    brk_h = (R[:, 1:] != R[:, :-1]) | (C[:, 1:] != C[:, :-1] + 1)
    brk_v = (R[1:, :] != R[:-1, :] + 1) | (C[1:, :] != C[:-1, :])
    seam = np.zeros(R.shape, dtype=bool)
    seam[:, 1:] |= brk_h
    seam[:, :-1] |= brk_h
    seam[1:, :] |= brk_v
    seam[:-1, :] |= brk_v
    return seam


def seam_blend(ex: np.ndarray, coords: np.ndarray, radius: int, range_sigma: float,
               tileable: bool, periodic_ex: bool = False) -> np.ndarray:
    """Heights with seams softened by a range-weighted vote of the overlapping patches.

    Each pixel's value becomes a weighted mean, over its ``(2 r + 1)²``
    neighbours ``q = p + δ``, of the value that ``q``'s patch predicts at
    ``p`` — ``ex[coords[q] - δ]`` — with weights
    ``exp(-(v - ex[coords[p]])² / (2 range_sigma²))`` (the averaging step of
    Kwatra et al.'s texture optimization, made edge-preserving like a
    bilateral filter).  Inside a patch every prediction equals the copied
    value, so only seam pixels change.

    Parameters
    ----------
    ex : ndarray (H, W), exemplar in its own units
    coords : ndarray (h, w, 2) int, ``(row, col)`` into ``ex``
    radius : int, vote window radius, px
    range_sigma : float, in the units of ``ex``
    tileable : bool, wrap the vote window around the output borders
    periodic_ex : bool, wrap predictions around the exemplar borders (else clamp)

    Returns
    -------
    ndarray (h, w) float32
    """
    h, w = coords.shape[:2]
    n_r, n_c = ex.shape
    mode = "wrap" if tileable else "edge"
    R = np.pad(coords[..., 0].astype(np.int64), radius, mode=mode)
    C = np.pad(coords[..., 1].astype(np.int64), radius, mode=mode)
    x = ex.astype(np.float32)
    out = x[coords[..., 0], coords[..., 1]]
    # Only pixels within ``radius`` of a seam (a neighbour pair that does not
    # continue one patch) can change; the vote runs on those alone.
    seam = seam_pixels(np.pad(coords, ((1, 1), (1, 1), (0, 0)), mode=mode))
    seam = ndimage.maximum_filter(seam, size=2 * radius + 1, mode="wrap" if tileable else "constant")
    ii, jj = np.nonzero(seam[1:-1, 1:-1])
    if len(ii) == 0:
        return out
    v0 = out[ii, jj]
    inv = np.float32(1.0 / (2.0 * range_sigma ** 2)) if range_sigma > 0 else np.float32(0.0)
    acc = np.zeros(len(ii), dtype=np.float32)
    wsum = np.zeros(len(ii), dtype=np.float32)
    Wp = w + 2 * radius
    base = (ii + radius) * Wp + (jj + radius)
    Rf, Cf, xf = R.ravel(), C.ravel(), x.ravel()
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            f = base + (dy * Wp + dx)
            rr, cc = Rf[f] - dy, Cf[f] - dx
            if periodic_ex:
                rr, cc = rr % n_r, cc % n_c
            else:
                np.clip(rr, 0, n_r - 1, out=rr)
                np.clip(cc, 0, n_c - 1, out=cc)
            v = xf[rr * n_c + cc]
            dv = v - v0
            wt = np.exp(-np.square(dv) * inv)
            # Accumulate offsets from the copied value, so a pixel whose
            # predictions all agree keeps it bit for bit.
            acc += wt * dv
            wsum += wt
    out[ii, jj] = v0 + acc / wsum
    return out


def seam_gradient_fix(ex: np.ndarray, coords: np.ndarray, height: np.ndarray, mu: float, tileable: bool,
                      periodic_ex: bool = False) -> np.ndarray:
    """Heights whose differences follow the copied patches' own, seams included (screened Poisson).

    Every pair of adjacent output pixels gets a target difference: the mean of
    what the two pixels' source patches say it is (``ex`` differenced at each
    pixel's source, towards the other pixel).  Inside a patch both agree with
    the copy; across a seam they continue each side's slope instead of the
    step between unrelated patches.  The result minimizes
    ``Σ (h_q - h_p - g_pq)² + μ Σ (h - height)²`` (gradient-domain stitching,
    Pérez et al. 2003, screened so the low frequencies stay those of
    ``height``); solved exactly with a DCT (Neumann borders) or, for tileable
    output, an FFT (periodic).

    Parameters
    ----------
    ex : ndarray (H, W), exemplar, its own units
    coords : ndarray (h, w, 2) int, ``(row, col)`` into ``ex``
    height : ndarray (h, w), the heights to correct (copies, or seam-voted)
    mu : float, screening weight per pixel (larger: closer to ``height``)
    tileable : bool, output wraps around
    periodic_ex : bool, exemplar wraps around (else differences are clamped at its border)

    Returns
    -------
    ndarray (h, w) float32, clipped to the exemplar's range (integration may
    otherwise overshoot it slightly).
    """
    from scipy import fft

    n_r, n_c = ex.shape
    x = ex.astype(np.float64)
    r, c = coords[..., 0].astype(np.int64), coords[..., 1].astype(np.int64)

    def source_diff(rr, cc, dr, dc):
        # ex[s + d] - ex[s] at source s; at a non-periodic border the one-sided difference inward.
        if periodic_ex:
            return x[(rr + dr) % n_r, (cc + dc) % n_c] - x[rr % n_r, cc % n_c]
        r1, c1 = np.clip(rr, 0, n_r - 1 - dr), np.clip(cc, 0, n_c - 1 - dc)
        return x[r1 + dr, c1 + dc] - x[r1, c1]

    h0 = height.astype(np.float64)
    if tileable:
        def roll(a, ax):
            return np.roll(a, -1, axis=ax)

        # Edge p → p + 1 for every p (wrapping): the last column/row pairs with the first.
        gx = 0.5 * (source_diff(r, c, 0, 1) + source_diff(roll(r, 1), roll(c, 1) - 1, 0, 1))
        gy = 0.5 * (source_diff(r, c, 1, 0) + source_diff(roll(r, 0) - 1, roll(c, 0), 1, 0))
        rx = gx - (roll(h0, 1) - h0)
        ry = gy - (roll(h0, 0) - h0)
        b = np.roll(rx, 1, axis=1) - rx + np.roll(ry, 1, axis=0) - ry
        ky = 2 - 2 * np.cos(2 * np.pi * np.fft.fftfreq(h0.shape[0]))
        kx = 2 - 2 * np.cos(2 * np.pi * np.fft.rfftfreq(h0.shape[1]))
        d = np.fft.irfft2(np.fft.rfft2(b) / (mu + ky[:, None] + kx[None, :]), s=h0.shape)
    else:
        gx = 0.5 * (source_diff(r[:, :-1], c[:, :-1], 0, 1) + source_diff(r[:, 1:], c[:, 1:] - 1, 0, 1))
        gy = 0.5 * (source_diff(r[:-1], c[:-1], 1, 0) + source_diff(r[1:] - 1, c[1:], 1, 0))
        rx = gx - np.diff(h0, axis=1)
        ry = gy - np.diff(h0, axis=0)
        b = np.zeros_like(h0)
        b[:, 1:] += rx
        b[:, :-1] -= rx
        b[1:] += ry
        b[:-1] -= ry
        H, W = h0.shape
        ky = 2 - 2 * np.cos(np.pi * np.arange(H) / H)
        kx = 2 - 2 * np.cos(np.pi * np.arange(W) / W)
        d = fft.idctn(fft.dctn(b, type=2, norm="ortho") / (mu + ky[:, None] + kx[None, :]), type=2, norm="ortho")
    return np.clip(h0 + d, x.min(), x.max()).astype(np.float32)


# Output margin (px) of the curvature fix's border continuation: the bend of its
# artificial border decays like exp(-d μ^(1/4) / sqrt 2), < 1 % at 24 px for μ = 0.01.
_CURVATURE_PAD = 24


def _mirror4(a: np.ndarray, odd_rows: bool, odd_cols: bool) -> np.ndarray:
    """Whole-sample symmetric extension to ``(2h, 2w)``, the mirrored copies negated where odd.

    An operator with Neumann-like borders on ``a`` becomes a periodic one on
    the extension, so an FFT diagonalizes it exactly.
    """
    top = np.concatenate([a, (-1.0 if odd_cols else 1.0) * a[:, ::-1]], axis=1)
    return np.concatenate([top, (-1.0 if odd_rows else 1.0) * top[::-1]], axis=0)


def _shift_periodic(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``a[p + (dy, dx)]``, wrapping around."""
    return np.roll(a, (-dy, -dx), axis=(0, 1))


def _shift_edge(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``a[p + (dy, dx)]`` for ``|dy|, |dx| <= 1``, the border value repeated outside."""
    P = np.pad(a, 1, mode="edge")
    return P[1 + dy:1 + dy + a.shape[0], 1 + dx:1 + dx + a.shape[1]]


# Centred second-difference stencils {offset (dy, dx): coefficient}; each is its own adjoint.
_STENCILS = {
    "xx": {(0, -1): 1.0, (0, 0): -2.0, (0, 1): 1.0},
    "yy": {(-1, 0): 1.0, (0, 0): -2.0, (1, 0): 1.0},
    "xy": {(1, 1): 0.25, (1, -1): -0.25, (-1, 1): -0.25, (-1, -1): 0.25},
}


def _apply_stencil(kind: str, a: np.ndarray, shift) -> np.ndarray:
    """Stencil ``kind`` of ``a``, where ``shift(a, dy, dx)`` reads ``a[p + (dy, dx)]``."""
    return sum(k * shift(a, dy, dx) for (dy, dx), k in _STENCILS[kind].items())


def seam_curvature_fix(ex: np.ndarray, coords: np.ndarray, height: np.ndarray, mu: float, tileable: bool,
                       periodic_ex: bool = False) -> np.ndarray:
    """Heights whose second differences are each pixel's source's own (screened, curvature domain).

    Every output pixel p gets target second differences ``∂xx, ∂yy, ∂xy``
    (centred 3×3 stencils) read at its source ``coords[p]`` in the exemplar,
    so the local shape of every pixel — the thing LBP and shading see — is a
    real exemplar shape, also on seams; unlike a gradient-domain fix no two
    sources need to be averaged.  The heights minimize
    ``Σ (∂xx h - t_xx)² + (∂yy h - t_yy)² + 2 (∂xy h - t_xy)² + μ Σ (h - height)²``,
    a steps-free stitching whose low frequencies stay those of ``height``
    (the screening reaches ~``μ^(-1/4)`` px); solved exactly by FFT, on the
    mirror-extended output (symmetric borders) or periodic for tileable
    output.

    Parameters
    ----------
    ex : ndarray (H, W), exemplar, its own units
    coords : ndarray (h, w, 2) int, ``(row, col)`` into ``ex``
    height : ndarray (h, w), the heights to correct (copies, or seam-voted)
    mu : float, screening weight per pixel (larger: closer to ``height``)
    tileable : bool, output wraps around
    periodic_ex : bool, exemplar wraps around (else a source on its border
        reads the stencil of the nearest interior pixel)

    Returns
    -------
    ndarray (h, w) float32, clipped to the exemplar's range.
    """
    n_r, n_c = ex.shape
    x = ex.astype(np.float64)
    h, w = height.shape
    r, c = coords[..., 0].astype(np.int64), coords[..., 1].astype(np.int64)
    h0 = height.astype(np.float64)
    if not periodic_ex:
        r, c = np.clip(r, 1, max(n_r - 2, 1)), np.clip(c, 1, max(n_c - 2, 1))

    def at_source(a, dy, dx):  # `a` is the exemplar; read at each output pixel's source + (dy, dx)
        return a[(r + dy) % n_r, (c + dx) % n_c]

    t_xx, t_yy, t_xy = (_apply_stencil(k, x, at_source) for k in ("xx", "yy", "xy"))
    if not tileable:
        # The mirror extension below imposes zero slope on its border.  Move
        # that border out: continue the heights by point reflection (slope
        # kept, no kink) with targets equal to their own differences there,
        # so the bend of the artificial border decays before the output.
        pad = _CURVATURE_PAD
        h0 = np.pad(h0, pad, mode="reflect", reflect_type="odd")
        own = [_apply_stencil(k, h0, _shift_edge) for k in ("xx", "yy", "xy")]
        targets = []
        for t, o in zip((t_xx, t_yy, t_xy), own):
            o[pad:pad + h, pad:pad + w] = t
            targets.append(o)
        h0 = _mirror4(h0, False, False)
        t_xx, t_yy = _mirror4(targets[0], False, False), _mirror4(targets[1], False, False)
        t_xy = _mirror4(targets[2], True, True)
    else:
        pad = 0
    # Normal equations (Σ w_k A_kᵀ A_k + μ) h = Σ w_k A_kᵀ t_k + μ h0: the
    # right-hand side in the (periodic) spatial domain, so one forward FFT
    # suffices; the left-hand side is diagonal in Fourier space, with the
    # (real) symbols of the _STENCILS written out (cheaper than summing them).
    rhs = (_apply_stencil("xx", t_xx, _shift_periodic) + _apply_stencil("yy", t_yy, _shift_periodic)
           + 2.0 * _apply_stencil("xy", t_xy, _shift_periodic) + mu * h0)
    fy = 2.0 * np.pi * np.fft.fftfreq(h0.shape[0])[:, None]
    fx = 2.0 * np.pi * np.fft.rfftfreq(h0.shape[1])[None, :]
    den = (2.0 * np.cos(fx) - 2.0) ** 2 + (2.0 * np.cos(fy) - 2.0) ** 2 + 2.0 * (np.sin(fx) * np.sin(fy)) ** 2 + mu
    out = np.fft.irfft2(np.fft.rfft2(rhs) / den, s=h0.shape)[pad:pad + h, pad:pad + w]
    return np.clip(out, x.min(), x.max()).astype(np.float32)


def match_histogram(height: np.ndarray, ex: np.ndarray) -> np.ndarray:
    """Monotone remap of ``height`` onto the exemplar's value distribution (Heeger & Bergen 1995).

    The k-th smallest of the ``n`` output values becomes the exemplar's
    ``(k + 0.5) / n`` quantile (linear interpolation between its sorted
    values).  Ranks are stable, so the map is deterministic; being monotone
    it leaves every ordinal statistic (LBP codes, extrema) of ``height``
    unchanged while undoing the selection's and the seam fix's drift of the
    value distribution.

    Returns
    -------
    ndarray, shape of ``height``, float32.
    """
    q = np.sort(ex.astype(np.float64).ravel())
    flat = height.ravel()
    order = np.argsort(flat, kind="stable")
    pos = (np.arange(flat.size) + 0.5) * (q.size / flat.size) - 0.5
    out = np.empty(flat.size, dtype=np.float64)
    out[order] = np.interp(pos, np.arange(q.size), q)
    return out.reshape(height.shape).astype(np.float32)
