"""Local appearance preserving block copy (paper Sec. 6.1): template + real reference → BTF image.

The template (a gray rendering of the height field at the target setting)
says *where* shadows, occlusions and highlights are; the reference (a real
sample image warped to the target setting, :mod:`.reference`) says what they
*look* like.  Every output pixel is copied from the reference.

Steps, as in the paper:

1. **Equalization.**  The gray template and the gray reference are each
   mapped through their own empirical CDF (histogram equalization, values in
   [0, 1]), so that features which differ in contrast between a rendering
   and a photograph can be compared.  Ties (e.g. black shadow pixels) get
   their mid-rank, so equal values stay equal.
2. **Feature ordering.**  Harris corner response of the equalized template
   (``skimage.feature.corner_harris``); higher response = higher priority.
   By default the response is cut into ``priority_levels`` quantile levels
   with a seeded random order inside a level (ties of a smooth response
   would otherwise chain the passes below).
3. **Feature matching.**  At a high-priority uncovered pixel, N×N blocks of
   each predefined size centred there (only sizes whose block covers no
   copied pixel yet) are matched against the equalized reference by SSD;
   the SSDs are divided by N² so sizes compete fairly, and the least
   normalized SSD picks the size and the source block.
4. **Block copying.**  The chosen block is copied from the *colour*
   reference.  Blocks do not overlap; when no uncovered pixel can host the
   smallest block any more (or after ``max_passes``), the remaining holes
   are filled with small ``hole_size`` blocks that may overlap the copied
   ones (:func:`_fill_holes`).

Batching (why the greedy order runs as passes)
----------------------------------------------
A Python loop over 65k pixels with one search each cannot reach ~0.1 s per
256² image, so the greedy "highest priority uncovered pixel first" order runs
as passes.  In a pass, the *proposals* are the candidate pixels whose rank
is the highest within ``min(sizes) - 1`` pixels; each is matched at every
size that fits there, in one batched query per size; then, of any two
proposals whose chosen blocks would overlap, the lower-ranked is dropped
(it may come back in a later pass) and all the others are copied at once.
So a block is never placed before a higher-priority block it would collide
with — the property the sequential order guarantees; as in the
"parallel greedy MIS" of Blelloch, Fineman & Shun (SPAA 2012) the result is
close to the sequential one and is reached in a few passes (~7 for 256²).
A (pixel, size) match never changes, so it is searched at most once.

Search
------
Blocks are compared through their lowest ``basis``×``basis`` 2-D DCT-II
coefficients divided by N (orthonormal basis: squared distances are the
normalized SSD of the blocks' low-pass part, by Parseval).  A k-d tree per
size (scipy ``cKDTree``, the paper's [26]) over the reference positions
(subsampled to at most ``max_positions``) returns ``candidates``
approximate nearest neighbours (``eps``), which are re-ranked by the exact
normalized SSD of the full blocks.  The reference's features are computed
once by separable filtering (:class:`ReferenceIndex`, reusable for every
template that uses that reference).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import maximum_filter

from .blockcopy_kernels import greedy_rounds, hole_front, paste_blocks

__all__ = ["BlockCopyParams", "BlockCopyResult", "ReferenceIndex", "block_copy", "equalize",
           "priority_ranks", "dct_basis", "chromaticity", "block_means", "PreparedTemplate"]


@dataclass(frozen=True)
class BlockCopyParams:
    """Tuning of :func:`block_copy` (all sizes in pixels).

    The defaults were chosen on simulated captures (``scripts/eval_btf.py``
    and the *tune* materials of ``scripts/eval_scene.py``): with the paper's
    normalized-SSD rule 3×3 blocks win about 99 % of the blocks even when
    9×9 and 5×5 compete (larger blocks pay a larger normalized SSD for the
    same misalignment), and offering the larger sizes too changes the
    synthesized BTF in a scene by less than the seeds' spread while it
    doubles the per-reference index build; so ``sizes`` is ``(3,)``, and
    larger sizes stay available.  ``candidates=2, eps=3`` keep a 256² image
    near 0.1 s with no measurable loss.

    Attributes
    ----------
    sizes : tuple of int
        Odd sides N of the predefined N×N blocks of the non-overlapping phase.
    hole_size : int
        Odd side of the hole-filling blocks.
    basis : int
        DCT coefficients kept per axis for the search (feature dimension basis²).
    candidates : int
        Nearest neighbours per query in the reduced space, re-ranked by exact SSD.
    max_positions : int
        Upper bound on the reference positions indexed per block size; the
        position grid is subsampled by the smallest stride that stays below it.
    priority_levels : int
        0: order pixels by the exact Harris response.  ``k > 0``: quantize the
        response into ``k`` quantile levels and order randomly (seeded) inside
        a level, which breaks the long monotone chains of a smooth response
        into fewer passes.
    harris_sigma : float
        Gaussian scale of the Harris detector, pixels.
    prefer_large : float
        Relative tolerance: the largest size whose normalized SSD is within
        ``(1 + prefer_large)`` of the best wins (0 = the paper's rule).
    max_passes : int
        Passes of the non-overlapping phase; what is left is hole filling.
    eps : float
        Approximation factor of the k-d tree search (scipy ``cKDTree.query``):
        returned neighbours are within ``(1 + eps)`` of the true distances.
    spatial_weight : float
        λ of an optional spatial term ``λ²·|source − target position|²``
        (pixels) added to the normalized SSD, for references registered with
        the height field (Sec. 6.1's closing remark); 0 = off (the paper's
        block matching).
    colour_weight : float
        λ_c of an optional colour term ``λ_c²·|chroma(source) − chroma(target)|²``
        on the blocks' mean chromaticity (:func:`chromaticity`), for a target
        whose colours are known (the albedo map): blocks then come from sample
        points of the same colour, not only the same brightness; 0 = off.
    """

    sizes: tuple = (3,)
    hole_size: int = 3
    basis: int = 3
    candidates: int = 2
    max_positions: int = 16384
    priority_levels: int = 32
    harris_sigma: float = 1.0
    prefer_large: float = 0.0
    max_passes: int = 64
    eps: float = 3.0
    spatial_weight: float = 0.0
    colour_weight: float = 0.0

    def __post_init__(self):
        sizes = tuple(sorted({int(s) for s in self.sizes}, reverse=True))
        if not sizes or any(s < 1 or s % 2 == 0 for s in sizes):
            raise ValueError(f"block sizes must be odd and positive, got {self.sizes}")
        if self.hole_size < 1 or self.hole_size % 2 == 0:
            raise ValueError(f"hole_size must be odd and positive, got {self.hole_size}")
        if self.basis < 1 or self.candidates < 1 or self.max_positions < 1 or self.max_passes < 0:
            raise ValueError("basis, candidates, max_positions must be positive, max_passes >= 0")
        if self.eps < 0 or self.spatial_weight < 0 or self.prefer_large < 0 or self.colour_weight < 0:
            raise ValueError("eps, spatial_weight, colour_weight and prefer_large must be >= 0")
        object.__setattr__(self, "sizes", sizes)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["sizes"] = list(d["sizes"])
        return d


@dataclass
class BlockCopyResult:
    """Output of :func:`block_copy`.

    Attributes
    ----------
    image : ndarray ``(H, W, C)`` float32
        The synthesized image; every pixel equals a reference pixel.
    source : ndarray ``(H, W, 2)`` int32
        ``(row, col)`` of the reference pixel each output pixel was copied from.
    size_map : ndarray ``(H, W)`` int16
        Side of the block that supplied each pixel (hole-filling blocks included).
    stages : dict
        With ``trace=True``: ``"priority"`` (after the first pass),
        ``"blocks"`` (before hole filling), ``"hole_filling"`` (after the
        first hole pass), ``"final"``; each ``(H, W, C)`` with uncovered
        pixels set to NaN.
    stats : dict
        ``passes``, ``hole_passes``, ``blocks`` per size, ``hole_blocks``,
        ``covered_before_holes`` (fraction), ``mean_cost`` (mean matching cost of the chosen blocks).
    """

    image: np.ndarray
    source: np.ndarray
    size_map: np.ndarray
    stages: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- preprocessing
def chromaticity(img: np.ndarray) -> np.ndarray:
    """Chromaticity ``(r, g) / (r + g + b) − 1/3`` of an RGB image ``(H, W, 3)``: ``(H, W, 2)``, 0 for gray.

    Independent of brightness, so a shadowed and a lit point of one colour
    agree; black pixels count as gray.
    """
    a = np.asarray(img, dtype=np.float32)
    total = a.sum(-1, keepdims=True)
    c = np.where(total > 1e-6, a[..., :2] / np.maximum(total, 1e-6), 1.0 / 3.0) - 1.0 / 3.0
    return c.astype(np.float32)


def block_means(img: np.ndarray, n: int, periodic: bool) -> np.ndarray:
    """Mean of each channel over the ``n``×``n`` block centred on every pixel of ``(H, W, C)``."""
    from scipy.ndimage import uniform_filter
    return uniform_filter(img, size=(n, n, 1), mode="wrap" if periodic else "nearest")


def equalize(img: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Histogram equalization: each value → its mid-rank empirical CDF in [0, 1].

    Parameters
    ----------
    img : ndarray ``(H, W)``
        Gray values, any units.
    mask : ndarray ``(H, W)`` of bool, optional
        Pixels that define the distribution (others are mapped through it too).

    Returns
    -------
    ndarray ``(H, W)`` float32
    """
    a = np.asarray(img, dtype=np.float32)
    v = a.ravel()
    if mask is not None:
        ref = np.sort(v[np.asarray(mask).ravel()])
        if len(ref) == 0:
            return np.zeros_like(a)
        mid = np.searchsorted(ref, v, side="left") + np.searchsorted(ref, v, side="right")
        return (mid * (0.5 / len(ref))).astype(np.float32).reshape(a.shape)
    order = np.argsort(v)
    sv = v[order]
    # Mid-rank of each run of equal values (shadows are exactly 0): equal stays equal.
    start = np.flatnonzero(np.concatenate([[True], sv[1:] != sv[:-1]]))
    length = np.diff(np.append(start, len(sv)))
    mid = np.repeat(start + 0.5 * length, length)
    out = np.empty(v.size, np.float32)
    out[order] = mid / len(sv)
    return out.reshape(a.shape)


def priority_ranks(template_eq: np.ndarray, params: BlockCopyParams, rng: np.random.Generator) -> np.ndarray:
    """Unique priority ranks ``(H, W)`` int32 (higher = earlier) from the Harris response.

    Ties (and, with ``priority_levels``, whole levels) are broken by a
    seeded random permutation, so the order is a deterministic function of
    the template and the generator.
    """
    resp, level = _harris_levels(template_eq, params)
    return _ranks(resp, level, rng).reshape(template_eq.shape)


def _harris_levels(template_eq: np.ndarray, params: BlockCopyParams) -> tuple[np.ndarray, np.ndarray | None]:
    """The Harris response ``(H·W,)`` of an equalized template and its quantile level (None: exact order)."""
    from skimage.feature import corner_harris
    resp = corner_harris(template_eq.astype(np.float64), sigma=params.harris_sigma).ravel()
    if params.priority_levels <= 0:
        return resp, None
    N = resp.size
    level = np.empty(N, np.int64)
    level[np.argsort(resp)] = np.arange(N) * params.priority_levels // N  # quantile levels
    return resp, level


def _ranks(resp: np.ndarray, level: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
    """Ranks ``(H·W,)`` int32 of :func:`_harris_levels`' order, ties broken by ``rng``."""
    N = resp.size
    tie = rng.permutation(N).astype(np.int64)
    order = np.argsort(level * N + tie) if level is not None else np.lexsort((tie, resp))  # last = highest
    ranks = np.empty(N, dtype=np.int32)
    ranks[order] = np.arange(N, dtype=np.int32)
    return ranks


class PreparedTemplate:
    """The template's side of :func:`block_copy`, computed once for every reference of one image.

    An image blends several references (Eq. 8), each block-copied against the
    same template: its equalization, Harris response and priority levels, padded
    blocks and the target's block chromaticities do not depend on the reference.

    Parameters
    ----------
    template : ndarray ``(H, W)``
        Gray template, any units.
    params : BlockCopyParams
        Its block sizes, Harris scale and priority levels are used.
    periodic : bool
        Template blocks that cross the border wrap around (else are mirrored).
    chroma : ndarray ``(H, W, 2)``, optional
        The target's chromaticity, for references that match colour.
    """

    def __init__(self, template: np.ndarray, params: BlockCopyParams, periodic: bool = True,
                 chroma: np.ndarray | None = None):
        self.equalized = equalize(np.asarray(template, dtype=np.float32))
        self.shape = self.equalized.shape
        self.key = _template_key(params)
        self.sizes = self.key[0]
        self.response, self.level = _harris_levels(self.equalized, params)
        self.pad = P = self.sizes[0] // 2
        self.padded = np.pad(self.equalized, P, mode="wrap" if periodic else "reflect")
        self._windows = {n: sliding_window_view(self.padded, (n, n)) for n in self.sizes}
        self.chroma_means = None
        if chroma is not None:
            chroma = np.asarray(chroma, dtype=np.float32)
            if chroma.shape != self.shape + (2,):
                raise ValueError(f"chroma must have shape {self.shape + (2,)}, got {chroma.shape}")
            self.chroma_means = {n: block_means(chroma, n, periodic) for n in self.sizes}

    def ranks(self, rng: np.random.Generator) -> np.ndarray:
        """:func:`priority_ranks` of the template with ``rng``'s tie-breaking, ``(H, W)``."""
        return _ranks(self.response, self.level, rng).reshape(self.shape)

    def blocks_at(self, n: int, ctr: np.ndarray) -> np.ndarray:
        """Equalized n×n blocks ``(q, n, n)`` centred at pixels ``ctr (q, 2)``."""
        P = self.pad
        return self._windows[n][ctr[:, 0] + P - n // 2, ctr[:, 1] + P - n // 2]

    def hue(self, n: int, ctr: np.ndarray) -> np.ndarray | None:
        """The target blocks' mean chromaticity ``(q, 2)`` (None without a chroma)."""
        return None if self.chroma_means is None else self.chroma_means[n][ctr[:, 0], ctr[:, 1]]


def _template_key(params: BlockCopyParams) -> tuple:
    """What a :class:`PreparedTemplate` depends on in ``params``: its sizes (descending), Harris scale, levels."""
    return (tuple(sorted(set(params.sizes) | {params.hole_size}, reverse=True)), params.harris_sigma,
            params.priority_levels)


def dct_basis(n: int, k: int) -> np.ndarray:
    """Orthonormal DCT-II basis vectors ``(n, min(k, n))``: column ``u`` is frequency ``u``."""
    k = min(k, n)
    x = np.arange(n) + 0.5
    B = np.cos(np.pi * np.outer(x, np.arange(k)) / n) * math.sqrt(2.0 / n)
    B[:, 0] = 1.0 / math.sqrt(n)
    return B.astype(np.float32)


def _box_counts(mask: np.ndarray, n: int) -> np.ndarray:
    """Number of True pixels in the n×n window centred on every pixel (outside = False)."""
    h = n // 2
    p = np.pad(mask.astype(np.int32), ((h + 1, h), (h + 1, h)))
    c = p.cumsum(0).cumsum(1)
    return c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]


# ----------------------------------------------------------------------------- reference side
class ReferenceIndex:
    """A reference prepared for matching: equalized gray, colour, and a k-d tree per block size.

    Parameters
    ----------
    reference : ndarray ``(Hr, Wr)`` or ``(Hr, Wr, C)``
        The (warped) colour reference, linear values.
    valid : ndarray ``(Hr, Wr)`` of bool, optional
        Pixels that hold reference content (e.g. not the empty corners of a
        rotated non-periodic image); blocks are only taken from inside it.
    params : BlockCopyParams
    periodic : bool
        The reference wraps at its borders (simulated captures of periodic
        materials): blocks may straddle its edges.
    gray : ndarray ``(Hr, Wr)``, optional
        Gray version of ``reference`` (default: Rec. 709 luminance).

    Notes
    -----
    A tree holds the reduced features of the blocks centred on a grid of
    reference pixels (stride chosen so that at most ``max_positions`` are
    indexed); the features are scaled by ``1/N`` so that squared distances
    approximate the *normalized* SSD, the quantity that decides between
    sizes.  With ``spatial_weight`` λ > 0 each feature also carries λ times
    the block's position (periodic references: λ·W/2π·(cos, sin) of the
    phase, so distances wrap), and the search minimizes
    ``SSD/N² + λ²·|Δposition|²``.
    """

    def __init__(self, reference: np.ndarray, valid: np.ndarray | None = None,
                 params: BlockCopyParams | None = None, periodic: bool = False,
                 gray: np.ndarray | None = None):
        from ..io.images import to_gray
        self.params = params or BlockCopyParams()
        ref = np.asarray(reference, dtype=np.float32)
        self.colour = ref if ref.ndim == 3 else ref[..., None]
        self.shape = self.colour.shape[:2]
        g = to_gray(ref) if gray is None else np.asarray(gray, dtype=np.float32)
        self.valid = None if valid is None else np.asarray(valid, dtype=bool)
        if self.valid is not None and not self.valid.any():
            raise ValueError("reference has no valid pixel")
        self.gray_eq = equalize(g, self.valid)
        self.periodic = bool(periodic)
        self.sizes = tuple(sorted(set(self.params.sizes) | {self.params.hole_size}, reverse=True))
        # One padding by the largest half-size serves every block size: periodic
        # references wrap; others repeat the edge, but no block is taken there.
        self.pad = P = self.sizes[0] // 2
        mode = "wrap" if self.periodic else "edge"
        self.gray_pad = np.pad(self.gray_eq, P, mode=mode)
        self.colour_pad = np.pad(self.colour, ((P, P), (P, P), (0, 0)), mode=mode)
        inside = np.ones(self.shape, bool) if self.valid is None else self.valid
        vpad = np.pad(inside, P, mode="wrap") if self.periodic else np.pad(inside, P)
        self._windows = {n: sliding_window_view(self.gray_pad, (n, n)) for n in self.sizes}
        #: Per size, True where the block centred on that pixel lies entirely on valid content.
        self.block_ok = {n: (np.ones(self.shape, bool) if self.periodic and self.valid is None else
                             _box_counts(~vpad, n)[P:P + self.shape[0], P:P + self.shape[1]] == 0)
                         for n in self.sizes}
        self.trees, self.positions = {}, {}
        # vec(block) @ kron(B, B) / n = the block's coefficients in _build's order.
        self._kron = {n: np.kron(dct_basis(n, self.params.basis), dct_basis(n, self.params.basis)) / n
                      for n in self.params.sizes}
        #: Per size, the block-mean chromaticity at every pixel (colour term only).
        self.chroma = {}
        if self.params.colour_weight > 0:
            if self.colour.shape[2] != 3:
                raise ValueError("colour_weight needs an RGB reference")
            c = chromaticity(self.colour)
            self.chroma = {n: block_means(c, n, self.periodic) for n in self.sizes}
        for n in self.params.sizes:
            self._build(n)

    def position_features(self, centres: np.ndarray) -> np.ndarray:
        """Spatial feature columns ``(q, 2 or 4)`` of pixel positions ``(q, 2)`` (λ-scaled)."""
        lam = self.params.spatial_weight
        c = centres.astype(np.float64)
        if not self.periodic:
            return lam * c
        H, W = self.shape
        a, b = 2 * np.pi * c[:, 0] / H, 2 * np.pi * c[:, 1] / W
        return lam * np.stack([H / (2 * np.pi) * np.cos(a), H / (2 * np.pi) * np.sin(a),
                               W / (2 * np.pi) * np.cos(b), W / (2 * np.pi) * np.sin(b)], 1)

    def _build(self, n: int) -> None:
        from scipy.ndimage import correlate1d
        from scipy.spatial import cKDTree
        h = n // 2
        Hr, Wr = self.shape
        lo = 0 if self.periodic else h
        ny, nx = Hr - 2 * lo, Wr - 2 * lo
        if ny <= 0 or nx <= 0:
            raise ValueError(f"reference {Wr}x{Hr} too small for {n}x{n} blocks")
        stride = max(1, math.ceil(math.sqrt(ny * nx / self.params.max_positions)))
        rows = np.arange(lo, lo + ny, stride)
        cols = np.arange(lo, lo + nx, stride)
        # Separable filtering with the DCT basis gives the coefficients of all
        # blocks centred on the position grid (correlate1d's default origin
        # centres the window); the grid is subsampled between the two passes.
        B = dct_basis(n, self.params.basis)
        k = B.shape[1]
        mode = "wrap" if self.periodic else "nearest"
        F = np.empty((len(rows), len(cols), k, k), np.float32)
        for u in range(k):
            fu = correlate1d(self.gray_eq, B[:, u], axis=1, mode=mode)[:, cols]
            for v in range(k):
                F[:, :, v, u] = correlate1d(fu, B[:, v], axis=0, mode=mode)[rows]
        F = F.reshape(-1, k * k) / n
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        pos = np.stack([rr.ravel(), cc.ravel()], 1).astype(np.int32)
        ok = self.block_ok[n][pos[:, 0], pos[:, 1]]
        pos, F = pos[ok], F[ok]
        if len(pos) == 0:
            raise ValueError(f"no valid {n}x{n} block in the reference")
        if self.chroma:
            F = np.concatenate([F, self.params.colour_weight * self.chroma[n][pos[:, 0], pos[:, 1]]], 1)
        if self.params.spatial_weight > 0:
            F = np.concatenate([F, self.position_features(pos)], 1)
        self.trees[n] = cKDTree(F, balanced_tree=False, compact_nodes=False)
        self.positions[n] = pos

    def ref_blocks(self, n: int, centres: np.ndarray) -> np.ndarray:
        """Equalized gray blocks ``(..., n, n)`` centred at reference pixels ``centres (..., 2)``."""
        P, h = self.pad, n // 2
        return self._windows[n][centres[..., 0] + P - h, centres[..., 1] + P - h]

    def spatial_cost(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``λ²·|a − b|²`` for positions ``(..., 2)`` (wrapped for periodic references)."""
        lam = self.params.spatial_weight
        if lam <= 0:
            return np.zeros(np.broadcast_shapes(a.shape, b.shape)[:-1])
        d = (a - b).astype(np.float64)
        if self.periodic:
            H, W = self.shape
            d[..., 0] = (d[..., 0] + H / 2) % H - H / 2
            d[..., 1] = (d[..., 1] + W / 2) % W - W / 2
        return lam * lam * (d ** 2).sum(-1)

    def colour_cost(self, n: int, cand: np.ndarray, chroma: np.ndarray | None) -> np.ndarray | float:
        """``λ_c²·|mean chroma(candidate block) − chroma|²`` for candidates ``(q, k, 2)``, targets ``(q, 2)``."""
        if not self.chroma:
            return 0.0
        if chroma is None:
            raise ValueError("this reference matches colour (colour_weight > 0): give the target's chroma")
        d = self.chroma[n][cand[..., 0], cand[..., 1]] - chroma[:, None]
        return self.params.colour_weight ** 2 * (d ** 2).sum(-1)

    def score(self, n: int, blocks: np.ndarray, where: np.ndarray, cand: np.ndarray,
              chroma: np.ndarray | None = None) -> np.ndarray:
        """Exact matching cost ``SSD/N² (+ spatial and colour terms)`` of template blocks against candidates.

        Parameters
        ----------
        blocks : ndarray ``(q, n, n)``
            Equalized template blocks centred at output pixels ``where (q, 2)``.
        cand : ndarray ``(q, k, 2)``
            Candidate reference centres.
        chroma : ndarray ``(q, 2)``, optional
            The target blocks' mean chromaticity (with ``colour_weight``).
        """
        d = self.ref_blocks(n, cand) - blocks[:, None]
        return (np.einsum("qkij,qkij->qk", d, d) / (n * n) + self.spatial_cost(cand, where[:, None])
                + self.colour_cost(n, cand, chroma))

    def search(self, n: int, blocks: np.ndarray, where: np.ndarray,
               chroma: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Best reference block for each template block: exact cost among the tree's candidates.

        Parameters
        ----------
        blocks : ndarray ``(q, n, n)``
            Equalized template blocks centred at output pixels ``where (q, 2)``.

        Returns
        -------
        centres : ndarray ``(q, 2)`` int32 — reference pixel at the chosen block's centre.
        cost : ndarray ``(q,)`` — its normalized SSD (plus the spatial term).
        """
        q = len(blocks)
        feats = blocks.reshape(q, n * n) @ self._kron[n]
        if self.chroma:
            if chroma is None:
                raise ValueError("this reference matches colour (colour_weight > 0): give the target's chroma")
            feats = np.concatenate([feats, self.params.colour_weight * chroma], 1)
        if self.params.spatial_weight > 0:
            feats = np.concatenate([feats, self.position_features(where)], 1)
        k = min(self.params.candidates, len(self.positions[n]))
        _, I = self.trees[n].query(feats, k=k, eps=self.params.eps)
        cand = self.positions[n][np.asarray(I).reshape(q, k)]            # (q, k, 2)
        cost = self.score(n, blocks, where, cand, chroma)
        j = np.argmin(cost, axis=1)
        return cand[np.arange(q), j], cost[np.arange(q), j]

    def pixels(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Colour of reference pixels (indices may leave the image by up to the padding)."""
        return self.colour_pad[rows + self.pad, cols + self.pad]


# ----------------------------------------------------------------------------- synthesis
class _Integral:
    """Summed-area table of the coverage mask: copied-pixel counts of centred windows."""

    def __init__(self, covered: np.ndarray, hmax: int):
        self.h = hmax
        self.c = np.pad(covered.astype(np.int32), ((hmax + 1, hmax), (hmax + 1, hmax))).cumsum(0).cumsum(1)
        self.shape = covered.shape

    def dense(self, n: int) -> np.ndarray:
        """Counts ``(H, W)`` in the n×n window centred on every pixel (outside the image = 0)."""
        H, W = self.shape
        a, b = self.h - n // 2, self.h + n // 2 + 1
        c = self.c
        return c[b:b + H, b:b + W] - c[a:a + H, b:b + W] - c[b:b + H, a:a + W] + c[a:a + H, a:a + W]

    def at(self, n: int, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
        """Counts in the n×n windows centred on pixels ``(ys, xs)``."""
        a, b = self.h - n // 2, self.h + n // 2 + 1
        c = self.c
        return c[ys + b, xs + b] - c[ys + a, xs + b] - c[ys + b, xs + a] + c[ys + a, xs + a]


def _local_maxima(ranks: np.ndarray, cand: np.ndarray, radius: int) -> np.ndarray:
    """Candidates whose rank is the highest among the candidates within Chebyshev ``radius``."""
    masked = np.where(cand, ranks, -1)
    mx = maximum_filter(masked, size=2 * int(radius) + 1, mode="constant", cval=-1)
    return cand & (masked >= mx)


def _resolve_conflicts(ctr: np.ndarray, size: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """Keep the proposals whose block overlaps no higher-ranked proposal's block.

    Blocks of sides ``a`` and ``b`` centred at Chebyshev distance ``d``
    overlap iff ``d <= (a + b)/2 - 1``; of each overlapping pair the lower
    rank is dropped (it may come back in the next pass).
    """
    from scipy.spatial import cKDTree
    keep = np.ones(len(ctr), bool)
    if len(ctr) < 2:
        return keep
    pairs = cKDTree(ctr).query_pairs(r=float(size.max() - 1), p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return keep
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.abs(ctr[i] - ctr[j]).max(axis=1)
    hit = d <= (size[i] + size[j]) // 2 - 1
    i, j = i[hit], j[hit]
    keep[np.where(rank[i] < rank[j], i, j)] = False
    return keep


class _Canvas:
    """The output being built: colour, coverage, source coordinates and block sizes."""

    def __init__(self, shape, channels):
        self.image = np.full(shape + (channels,), np.nan, np.float32)
        self.covered = np.zeros(shape, bool)
        self.source = np.full(shape + (2,), -1, np.int32)
        self.size_map = np.zeros(shape, np.int16)

    def paste(self, ref: ReferenceIndex, n: int, dst: np.ndarray, src: np.ndarray, only_holes: bool,
              label: int | None = None) -> None:
        """Copy n×n blocks centred at reference pixels ``src`` to output centres ``dst`` (both ``(q, 2)``).

        ``label`` is what :attr:`size_map` records (default ``n``).
        """
        paste_blocks(self.image, self.covered, self.source, self.size_map, ref.colour_pad, ref.pad,
                     np.ascontiguousarray(dst, np.int64), np.ascontiguousarray(src, np.int64), int(n),
                     int(n if label is None else label), bool(only_holes))


def block_copy(template, reference: ReferenceIndex, params: BlockCopyParams | None = None,
               rng: np.random.Generator | None = None, trace: bool = False,
               template_periodic: bool = True, anchor: np.ndarray | None = None,
               chroma: np.ndarray | None = None) -> BlockCopyResult:
    """Synthesize one image from a gray template and a prepared reference (paper Sec. 6.1).

    Parameters
    ----------
    template : ndarray ``(H, W)`` or PreparedTemplate
        Gray rendering of the height field at the target setting, any units,
        or its :class:`PreparedTemplate` (shared by an image's references; it
        carries its own ``template_periodic`` and ``chroma``).
        With ``spatial_weight > 0`` it must lie on the reference's pixel grid.
    reference : ReferenceIndex
        The warped reference, prepared with the same ``params``.
    params : BlockCopyParams, optional
        Default: the reference's.
    rng : numpy Generator, optional
        Breaks priority ties; seed it per setting for reproducible output.
    trace : bool
        Keep the Fig. 5 stages (see :class:`BlockCopyResult`).
    template_periodic : bool
        Template blocks that cross the border wrap around (templates of
        :class:`~mitsuba_btf.render.HeightFieldRenderer` are: it extends the
        height field periodically); else they are mirrored.
    anchor : ndarray ``(H, W, 2)``, optional
        The reference pixel ``(row, col)`` each template pixel would copy if
        appearance did not matter (e.g. the geometry synthesis' coordinate
        map): the spatial term then pulls each block toward its centre's
        anchor instead of toward the same position, so images of one height
        field copy the same sample points at every setting.  Needs
        ``spatial_weight > 0`` to have an effect.
    chroma : ndarray ``(H, W, 2)``, optional
        The target's chromaticity (:func:`chromaticity` of its albedo map),
        for a reference prepared with ``colour_weight > 0``.

    Returns
    -------
    BlockCopyResult
    """
    params = params or reference.params
    rng = rng if rng is not None else np.random.default_rng(0)
    if isinstance(template, PreparedTemplate):
        prep = template
        if prep.key != _template_key(params):
            raise ValueError("the prepared template was made with other block sizes, Harris scale or levels")
    else:
        prep = PreparedTemplate(template, params, template_periodic, chroma)
    H, W = prep.shape
    if anchor is not None:
        anchor = np.asarray(anchor, dtype=np.float64)
        if anchor.shape != (H, W, 2):
            raise ValueError(f"anchor must have shape {(H, W, 2)}, got {anchor.shape}")
    elif params.spatial_weight > 0 and (H, W) != reference.shape:
        raise ValueError(f"spatial_weight needs template and reference on one grid, got {prep.shape} "
                         f"and {reference.shape}")

    def target(ctr):  # where the spatial term wants the source of blocks centred at ctr
        return ctr if anchor is None else anchor[ctr[:, 0], ctr[:, 1]]

    hue, blocks_at = prep.hue, prep.blocks_at
    ranks = prep.ranks(rng)

    canvas = _Canvas((H, W), reference.colour.shape[2])
    stages: dict = {}
    stats = {"passes": 0, "hole_passes": 0, "blocks": {int(n): 0 for n in params.sizes}, "hole_blocks": 0,
             "hole_searches": 0, "searches": 0}
    phase = _greedy_phase if len(params.sizes) == 1 else _pass_phase
    chosen_costs = phase(canvas, prep, reference, params, ranks, target, stats, stages if trace else None)
    stats["covered_before_holes"] = float(canvas.covered.mean())
    if trace:
        stages["blocks"] = canvas.image.copy()
    if not canvas.covered.any():
        # No block pass ran (max_passes=0): seed with the highest-priority pixel's best block.
        smin = params.sizes[-1]
        top = np.array([np.unravel_index(int(np.argmax(ranks)), (H, W))], np.int32)
        src, _ = reference.search(smin, blocks_at(smin, top), target(top), hue(smin, top))
        canvas.paste(reference, smin, top, src, only_holes=False)
    _fill_holes(canvas, reference, params, prep, target, stats, stages if trace else None)
    if trace:
        stages["final"] = canvas.image.copy()
    stats["mean_cost"] = float(np.concatenate(chosen_costs).mean()) if chosen_costs else float("nan")
    return BlockCopyResult(image=canvas.image, source=canvas.source, size_map=canvas.size_map,
                           stages=stages, stats=stats)


def _pass_phase(canvas: _Canvas, prep: PreparedTemplate, reference: ReferenceIndex, params: BlockCopyParams,
                ranks: np.ndarray, target, stats: dict, stages: dict | None) -> list:
    """The non-overlapping phase as batched passes (any block sizes): the chosen blocks' costs, per pass."""
    H, W = prep.shape
    hue, blocks_at = prep.hue, prep.blocks_at
    sizes = params.sizes  # descending
    smin = sizes[-1]
    # A pixel's match for a size never changes (the template and reference
    # are fixed), so each (pixel, size) is searched at most once.
    cache_cost = {n: np.full((H, W), np.nan, np.float32) for n in sizes}
    cache_src = {n: np.zeros((H, W, 2), np.int32) for n in sizes}
    tol = 1.0 + params.prefer_large
    chosen_costs = []
    while stats["passes"] < params.max_passes:
        integ = _Integral(canvas.covered, sizes[0] // 2)
        cand = integ.dense(smin) == 0
        if not cand.any():
            break
        # Proposals at least smin apart: blocks of the smallest size never
        # collide among them; larger chosen sizes are resolved below.
        ys, xs = np.nonzero(_local_maxima(ranks, cand, smin - 1))
        ctr = np.stack([ys, xs], 1).astype(np.int32)
        best_n = np.full(len(ctr), smin, np.int32)
        best = np.full(len(ctr), np.inf)
        best_src = np.zeros((len(ctr), 2), np.int32)
        for n in sizes:  # largest first, so with prefer_large a larger size keeps a tie
            fits = integ.at(n, ys, xs) == 0 if n != smin else np.ones(len(ctr), bool)
            sel = np.nonzero(fits)[0]
            if len(sel) == 0:
                continue
            todo = sel[np.isnan(cache_cost[n][ys[sel], xs[sel]])]
            if len(todo):
                src, cost = reference.search(n, blocks_at(n, ctr[todo]), target(ctr[todo]), hue(n, ctr[todo]))
                cache_cost[n][ys[todo], xs[todo]] = cost
                cache_src[n][ys[todo], xs[todo]] = src
                stats["searches"] += len(todo)
            cost = cache_cost[n][ys[sel], xs[sel]].astype(np.float64)
            better = cost * tol < best[sel] if params.prefer_large > 0 else cost < best[sel]
            take = sel[better]
            best_n[take], best[take] = n, cost[better]
            best_src[take] = cache_src[n][ys[take], xs[take]]
        keep = _resolve_conflicts(ctr, best_n, ranks[ys, xs])
        for n in sizes:
            g = keep & (best_n == n)
            if g.any():
                canvas.paste(reference, n, ctr[g], best_src[g], only_holes=False)
                stats["blocks"][int(n)] += int(g.sum())
        chosen_costs.append(best[keep])
        stats["passes"] += 1
        if stages is not None and stats["passes"] == 1:
            stages["priority"] = canvas.image.copy()
    return chosen_costs


def _greedy_phase(canvas: _Canvas, prep: PreparedTemplate, reference: ReferenceIndex, params: BlockCopyParams,
                  ranks: np.ndarray, target, stats: dict, stages: dict | None) -> list:
    """The non-overlapping phase for one block size: the passes' blocks found in one walk, searched at once.

    With a single size every proposal of a pass is placed (proposals are
    ``n`` apart), so the passes select the greedy maximal set of
    non-overlapping blocks in rank order, and :func:`.blockcopy_kernels.greedy_rounds`
    gives each block its pass; ``max_passes`` keeps the first passes' blocks.
    The output equals :func:`_pass_phase`'s.
    """
    (n,) = params.sizes
    H, W = prep.shape
    order = np.empty(H * W, np.int64)
    order[H * W - 1 - ranks.ravel()] = np.arange(H * W)  # highest rank first
    rounds = greedy_rounds(order, H, W, n - 1)
    passes = min(int(rounds.max()), params.max_passes)
    flat = np.flatnonzero((rounds > 0) & (rounds <= passes))
    if len(flat) == 0:
        return []
    ctr = np.stack([flat // W, flat % W], 1).astype(np.int32)
    src, cost = reference.search(n, prep.blocks_at(n, ctr), target(ctr), prep.hue(n, ctr))
    stats["searches"] += len(ctr)
    stats["blocks"][int(n)] += len(ctr)
    stats["passes"] = passes
    first = rounds[flat] == 1
    for part in ((first, ~first) if stages is not None else (slice(None),)):
        canvas.paste(reference, n, ctr[part], src[part], only_holes=False)
        if stages is not None and "priority" not in stages:
            stages["priority"] = canvas.image.copy()
    return [cost.astype(np.float64)]


def _fill_holes(canvas: _Canvas, ref: ReferenceIndex, params: BlockCopyParams, prep: PreparedTemplate, target,
                stats: dict, stages: dict | None) -> None:
    """Fill the pixels left between blocks with small blocks that overlap the copied ones.

    Runs as fronts: in one pass every hole pixel next to a copied pixel
    (4-neighbourhood) becomes the centre of a ``hole_size`` block.  Its
    candidates are the continuations of the blocks copied around it (the
    source of each copied neighbour shifted by its offset, as in
    coherence-based synthesis, Ashikhmin 2001); the one of least exact cost
    wins.  Such blocks overlap each other and the copied blocks, so each
    hole pixel keeps only the centre of its own block.  After a complete
    block phase no hole pixel is farther than ``min(sizes) // 2`` from a
    copied pixel (else the smallest block would still fit), which bounds
    the number of fronts.
    """
    n = params.hole_size
    if not canvas.covered.any():
        return
    H, W = canvas.covered.shape
    spatial, colour = float(ref.params.spatial_weight), float(ref.params.colour_weight)
    unused = np.zeros((1, 1, 2))
    goal = unused
    if spatial > 0:  # where the spatial term wants every pixel's source
        goal = target(np.stack(np.indices((H, W)), -1).reshape(-1, 2)).reshape(H, W, 2).astype(np.float64)
    ref_chroma, tgt_chroma = unused, unused
    if colour > 0:
        if prep.chroma_means is None:
            raise ValueError("this reference matches colour (colour_weight > 0): give the target's chroma")
        ref_chroma, tgt_chroma = ref.chroma[n].astype(np.float64), prep.chroma_means[n].astype(np.float64)
    block_ok = ref.block_ok[n]
    while not canvas.covered.all():
        ctr, src, lost = hole_front(canvas.covered, canvas.source, prep.padded, prep.pad, ref.gray_pad, ref.pad,
                                    ref.periodic, block_ok, n, spatial, goal, colour, ref_chroma, tgt_chroma)
        if lost.any():  # no valid continuation (edges of a non-periodic reference): search
            small = min(params.sizes)
            src[lost], _ = ref.search(small, prep.blocks_at(small, ctr[lost]), target(ctr[lost]),
                                      prep.hue(small, ctr[lost]))
            stats["hole_searches"] += int(lost.sum())
        canvas.paste(ref, 1, ctr, src, only_holes=True, label=n)
        stats["hole_blocks"] += len(ctr)
        stats["hole_passes"] += 1
        if stages is not None and stats["hole_passes"] == 1:
            stages["hole_filling"] = canvas.image.copy()
    if stages is not None:
        stages.setdefault("hole_filling", canvas.image.copy())

