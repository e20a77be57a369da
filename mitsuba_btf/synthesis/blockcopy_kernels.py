"""The block copy's per-pixel loops, compiled (numba): the greedy block order, pasting, hole fronts.

:mod:`.blockcopy` keeps the algorithm and its k-d tree searches; what is left
of an image's work is bookkeeping over its pixels, which in numpy costs a
dozen whole-image passes (filters, summed-area tables, fancy indexing) per
greedy round.  Here each is one loop.  The kernels release the GIL, run
without ``fastmath`` (the block order must not depend on the machine's
vector width) and are cached beside the module (numba's ``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["greedy_rounds", "paste_blocks", "hole_front"]

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

_NEVER = np.int32(2 ** 31 - 1)


@njit(**_JIT)
def greedy_rounds(order: np.ndarray, height: int, width: int, reach: int) -> np.ndarray:
    """The round of the parallel greedy order in which each pixel is decided, ``(H·W,)`` int32.

    Pixels are block centres; two conflict when their Chebyshev distance is
    at most ``reach`` (``n − 1`` for n×n blocks: their blocks overlap).  In a
    round every undecided pixel whose rank is the highest among its undecided
    conflicting pixels is *selected* and its undecided neighbours are
    *removed* — the passes of :func:`.blockcopy.block_copy`.  Walking the
    pixels once in descending rank gives the same decisions and rounds: a
    pixel with a selected higher neighbour is removed in the earliest such
    neighbour's round; otherwise it is selected one round after the last of
    its (removed) higher neighbours is decided.

    Parameters
    ----------
    order : ndarray ``(H·W,)`` int
        Flat pixel indices, highest rank first.

    Returns
    -------
    ndarray ``(H·W,)`` int32: ``r > 0`` selected in round ``r``; ``−r`` removed in round ``r``.
    """
    n = height * width
    rounds = np.zeros(n, np.int32)
    done = np.zeros(n, np.bool_)
    # The earliest round of a selected pixel within reach: its neighbours
    # stamp it when they are selected, so only the selected scan their reach.
    removal = np.full(n, _NEVER, np.int32)
    for k in range(n):
        v = order[k]
        done[v] = True
        if removal[v] != _NEVER:
            rounds[v] = -removal[v]
            continue
        y, x = v // width, v % width
        y0, y1, x0, x1 = max(0, y - reach), min(height, y + reach + 1), max(0, x - reach), min(width, x + reach + 1)
        decided = 0
        for yy in range(y0, y1):
            for xx in range(x0, x1):
                u = yy * width + xx
                if done[u]:  # v itself is done with round 0
                    decided = max(decided, -rounds[u])
        r = decided + 1
        rounds[v] = r
        for yy in range(y0, y1):
            for xx in range(x0, x1):
                u = yy * width + xx
                if not done[u]:
                    removal[u] = min(removal[u], r)
    return rounds


@njit(**_JIT)
def paste_blocks(image, covered, source, size_map, colour_pad, pad: int, dst, src, n: int, label: int,
                 only_holes: bool) -> None:
    """Copy n×n blocks centred at reference pixels ``src`` to output centres ``dst`` (both ``(q, 2)``), in place.

    ``colour_pad`` is the reference padded by ``pad``; output pixels outside
    the image are skipped, and with ``only_holes`` so are covered ones.
    ``source`` records the reference pixel (wrapped into the reference),
    ``size_map`` records ``label``.
    """
    H, W = covered.shape
    Hr, Wr = colour_pad.shape[0] - 2 * pad, colour_pad.shape[1] - 2 * pad
    h = n // 2
    for i in range(dst.shape[0]):
        for a in range(-h, h + 1):
            r = dst[i, 0] + a
            if r < 0 or r >= H:
                continue
            for b in range(-h, h + 1):
                c = dst[i, 1] + b
                if c < 0 or c >= W or (only_holes and covered[r, c]):
                    continue
                sr, sc = src[i, 0] + a, src[i, 1] + b
                for ch in range(image.shape[2]):
                    image[r, c, ch] = colour_pad[sr + pad, sc + pad, ch]
                source[r, c, 0] = sr % Hr
                source[r, c, 1] = sc % Wr
                size_map[r, c] = label
                covered[r, c] = True


@njit(**_JIT)
def _cost(tpl_pad, tp: int, y: int, x: int, gray_pad, rp: int, cy: int, cx: int, n: int) -> float:
    """Normalized SSD of the n×n template block at ``(y, x)`` and the reference block at ``(cy, cx)``."""
    h = n // 2
    s = 0.0
    for a in range(n):
        for b in range(n):
            d = float(gray_pad[cy + rp - h + a, cx + rp - h + b]) - float(tpl_pad[y + tp - h + a, x + tp - h + b])
            s += d * d
    return s / (n * n)


@njit(**_JIT)
def hole_front(covered, source, tpl_pad, tp: int, gray_pad, rp: int, periodic: bool, block_ok, n: int,
               spatial: float, target, colour: float, ref_chroma, tgt_chroma):
    """One front of hole filling: every hole pixel next to a copied one, and its best continuation.

    A hole pixel's candidates are the sources of its copied 4-neighbours
    shifted by their offsets; the one of least exact cost (normalized SSD of
    n×n blocks, ``+ spatial²·|Δposition|²`` toward ``target`` wrapped on a
    periodic reference, ``+ colour²·|Δ block chroma|²``) wins.  A candidate
    off a non-periodic reference, or whose block leaves its valid content
    (``block_ok``), is not offered.

    Parameters
    ----------
    tpl_pad, gray_pad : ndarray
        The equalized template and reference, padded by ``tp`` and ``rp``.
    target : ndarray ``(H, W, 2)`` float64
        Where the spatial term wants each pixel's source (used if ``spatial > 0``).
    ref_chroma, tgt_chroma : ndarray ``(Hr, Wr, 2)``, ``(H, W, 2)``
        Block-mean chromaticities (used if ``colour > 0``).

    Returns
    -------
    centres : ndarray ``(q, 2)`` int32, in row-major order
    sources : ndarray ``(q, 2)`` int32
    lost : ndarray ``(q,)`` bool — no candidate was offered (the caller searches).
    """
    H, W = covered.shape
    Hr, Wr = gray_pad.shape[0] - 2 * rp, gray_pad.shape[1] - 2 * rp
    front = np.zeros((H, W), np.bool_)
    q = 0
    for y in range(H):
        for x in range(W):
            if not covered[y, x] and ((y > 0 and covered[y - 1, x]) or (y + 1 < H and covered[y + 1, x])
                                      or (x > 0 and covered[y, x - 1]) or (x + 1 < W and covered[y, x + 1])):
                front[y, x] = True
                q += 1
    centres = np.empty((q, 2), np.int32)
    sources = np.zeros((q, 2), np.int32)
    lost = np.zeros(q, np.bool_)
    offs = ((-1, 0), (1, 0), (0, -1), (0, 1))
    i = 0
    for y in range(H):
        for x in range(W):
            if not front[y, x]:
                continue
            centres[i, 0], centres[i, 1] = y, x
            best = np.inf
            for k in range(4):
                dy, dx = offs[k]
                ny, nx = y + dy, x + dx
                if ny < 0 or ny >= H or nx < 0 or nx >= W or not covered[ny, nx]:
                    continue
                cy, cx = source[ny, nx, 0] - dy, source[ny, nx, 1] - dx
                if periodic:
                    cy, cx = cy % Hr, cx % Wr
                elif cy < 0 or cy >= Hr or cx < 0 or cx >= Wr or not block_ok[cy, cx]:
                    continue
                c = _cost(tpl_pad, tp, y, x, gray_pad, rp, cy, cx, n)
                if spatial > 0:
                    d0, d1 = cy - target[y, x, 0], cx - target[y, x, 1]
                    if periodic:
                        d0 = (d0 + Hr / 2) % Hr - Hr / 2
                        d1 = (d1 + Wr / 2) % Wr - Wr / 2
                    c += spatial * spatial * (d0 * d0 + d1 * d1)
                if colour > 0:
                    e0 = ref_chroma[cy, cx, 0] - tgt_chroma[y, x, 0]
                    e1 = ref_chroma[cy, cx, 1] - tgt_chroma[y, x, 1]
                    c += colour * colour * (e0 * e0 + e1 * e1)
                if c < best:
                    best = c
                    sources[i, 0], sources[i, 1] = cy, cx
            lost[i] = best == np.inf
            i += 1
    return centres, sources, lost
