"""Precomputed candidate sets for exact render-time Eq. 8 (numpy, no Mitsuba).

Searching all stored settings per shading point is too slow, so the angle
space is cut into cells, and each cell stores every stored item that can be
among the M nearest of *some* query inside the cell.  At render time the
kernel computes the query's distances to its cell's candidates and keeps the
M smallest: the neighbour set and its Eq. 8 weights are then the query's own,
exactly as a search over all settings gives them, in a fixed number of
gathers (:attr:`CandidateTable.k`).

The bound
---------
Each distance here is a weighted Euclidean one over angle coordinates, some
of which wrap around (azimuths).  For a cell (a box of half-widths ``h``)
and a stored point ``s``, ``lo(s)`` and ``hi(s)`` are the smallest and
largest distance from ``s`` to a point of the box.  With ``U`` the M-th
smallest ``hi`` over all points, every query of the cell has M points within
``U``, so its M nearest all have ``lo <= U``: those are the candidates.

Three tables
------------
* **Product sets** (every stored view with every stored light, as UBO's
  81 × 81 and the project's grids): Eq. 6 is ``sqrt(dv² + β dl²)``, so the M
  nearest settings are among the M nearest views paired with the M nearest
  lights (were a view not among its M nearest, M closer views with the same
  light would come first).  One 2-D table per hemisphere over ``(θ, φ)``;
  the kernel keeps M views and M lights, then the M best of their M² pairs.
* **Other sets** (CUReT's 205): one 4-D table over ``(θv, φv, θl, φl)``.
* **Isotropic BTFs** (Eq. 7) are looked up in a *canonical frame*: the
  setting is rotated about the normal so that the light azimuth is 0 and
  reflected so that the view azimuth lies in [0°, 180°]; Eq. 7 is then the
  Euclidean distance over ``(θv, √(β/(1+β)) φv, √β θl)`` (the closed form of
  :func:`~mitsuba_btf.directions.isotropic_distance`, reflection folded in):
  one 3-D table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..directions import ANGLE_DECIMALS, isotropic_distance, setting_distance, wrap_deg

#: Slack added to every bound (radians): float32 queries on a cell border may land in the
#: neighbouring cell, and the kernel's float32 distances differ from numpy's float64 ones.
_SLACK = 1e-4

#: θ of the sentinel point padding candidate rows, degrees: far from every query, so never picked.
_FAR_DEG = 1.0e4

#: Elements of a (cells × points) block of the bound computation.
_CHUNK = 4_000_000


def canonicalize(settings: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Canonical isotropic settings, their rotation (degrees) and reflection flags.

    Returns ``canon`` ``(N, 4)`` with light azimuth 0 and view azimuth in
    [0, 180], ``rot_deg`` (the light azimuth removed) and ``reflected``.
    """
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    rel = wrap_deg(s[:, 1] - s[:, 3])
    refl = rel < 0
    canon = np.column_stack([s[:, 0], np.abs(rel), s[:, 2], np.zeros(len(s))])
    return canon, s[:, 3].copy(), refl


@dataclass
class CandidateTable:
    """Cells on a regular grid over ``D`` angle coordinates, each with its candidate points.

    Attributes
    ----------
    lo, hi : ndarray ``(D,)``
        Range of each coordinate, degrees.
    n : ndarray ``(D,)`` of int
        Cells along each coordinate.
    periodic : ndarray ``(D,)`` of bool
        Coordinates that wrap around (with period ``hi - lo`` = 360°).
    weights : ndarray ``(D,)``
        Weight of each coordinate's squared difference (radians²) in the distance.
    points : ndarray ``(P, D)``
        The stored points, degrees.
    cand : ndarray ``(cells, k)`` of int32
        Each row: the cell's candidates in increasing order (ties between
        equal distances then go to the lower index, as a stable sort of all
        points does), padded with ``P``, the sentinel.
    m : int
        Neighbours picked per query.
    exact : bool
        Whether the rows hold every possible neighbour (else the ``m``
        nearest the cell's centre).
    """

    lo: np.ndarray
    hi: np.ndarray
    n: np.ndarray
    periodic: np.ndarray
    weights: np.ndarray
    points: np.ndarray
    cand: np.ndarray
    m: int
    exact: bool = True

    @property
    def k(self) -> int:
        """Candidates per cell (the kernel's gathers per query)."""
        return int(self.cand.shape[1])

    def cell_index(self, coords) -> np.ndarray:
        """Cell of each row of ``coords`` ``(Q, D)``, degrees — the same arithmetic the kernel does."""
        c = np.asarray(coords, np.float64).reshape(-1, len(self.n))
        idx = np.zeros(len(c), np.int64)
        for d in range(len(self.n)):
            f = np.floor((c[:, d] - self.lo[d]) / (self.hi[d] - self.lo[d]) * self.n[d])
            f = np.mod(f, self.n[d]) if self.periodic[d] else np.clip(f, 0, self.n[d] - 1)
            idx = idx * int(self.n[d]) + f.astype(np.int64)
        return idx

    def distances(self, coords, index) -> np.ndarray:
        """Distance (radians) from each query ``coords`` ``(Q, D)`` to points ``index`` ``(Q, j)``; inf at the sentinel."""
        c = np.asarray(coords, np.float64).reshape(-1, len(self.n))[:, None, :]
        p = self.points[np.minimum(index, len(self.points) - 1)]
        diff = c - p
        diff = np.where(self.periodic, wrap_deg(diff), diff)
        d = np.sqrt(np.sum(self.weights * np.radians(diff) ** 2, axis=-1))
        return np.where(index < len(self.points), d, np.inf)

    def nearest(self, coords) -> np.ndarray:
        """The ``m`` points nearest each query, picked among its cell's candidates as the kernel does."""
        cand = self.cand[self.cell_index(coords)]
        d = self.distances(coords, cand)
        order = np.argsort(d, axis=1, kind="stable")[:, :self.m]
        return np.take_along_axis(cand, order, axis=1)

    def kernel_points(self) -> np.ndarray:
        """``points`` in radians with the sentinel row appended, ``(P + 1, D)`` float32 (the kernel's table)."""
        far = np.full((1, self.points.shape[1]), _FAR_DEG)
        return np.radians(np.vstack([self.points, far])).astype(np.float32)


def build_candidate_table(points, m: int, lo, hi, n, periodic, weights, exact: bool = True) -> CandidateTable:
    """The candidate table of ``points`` ``(P, D)`` (degrees) on the given cell grid (see the module doc).

    ``exact=False`` keeps only the ``m`` points nearest each cell's centre:
    ``k = m`` gathers, but a query near a cell's border may get another set
    than its own M nearest.
    """
    pts = np.asarray(points, np.float64).reshape(len(points), -1).copy()
    lo, hi, n = (np.asarray(v, np.float64) for v in (lo, hi, n))
    periodic, w = np.asarray(periodic, bool), np.asarray(weights, np.float64)
    # Azimuths into (-180, 180], as the cell centres are: the bound below takes |wrapped
    # difference| as min(d, 360 - d), which holds only for differences within one turn.
    pts[:, periodic] = wrap_deg(pts[:, periodic])
    P, D = pts.shape
    m = int(min(max(m, 1), P))
    axes = [lo[d] + (np.arange(int(n[d])) + 0.5) * (hi[d] - lo[d]) / n[d] for d in range(D)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, D)
    half = 0.5 * (hi - lo) / n
    cap = np.where(periodic, 180.0, np.inf)  # no two points are further apart than half a turn
    rows = []
    step = max(1, _CHUNK // max(P * D, 1))
    wr = (w * np.radians(1.0) ** 2).astype(np.float32)  # squared degrees to weighted squared radians
    p32, half32, cap32 = pts.astype(np.float32), half.astype(np.float32), cap.astype(np.float32)
    for a in range(0, len(centres), step):
        diff = np.abs(centres[a:a + step, None, :].astype(np.float32) - p32[None, :, :])
        diff = np.where(periodic, np.minimum(diff, 360.0 - diff), diff)  # |wrapped difference|
        if exact:
            lo2 = (np.maximum(diff - half32, 0.0) ** 2) @ wr
            hi2 = (np.minimum(diff + half32, cap32) ** 2) @ wr
            bound = np.partition(hi2, m - 1, axis=1)[:, m - 1:m] if m < P else hi2.max(axis=1, keepdims=True)
            rows.append(np.sqrt(lo2) <= np.sqrt(bound) + _SLACK)
        else:
            d2 = (diff ** 2) @ wr
            near = np.argpartition(d2, m - 1, axis=1)[:, :m] if m < P else np.tile(np.arange(P), (len(d2), 1))
            sel = np.zeros(d2.shape, bool)
            np.put_along_axis(sel, near, True, axis=1)
            rows.append(sel)
    inside = np.concatenate(rows)
    counts = inside.sum(axis=1)
    k = int(max(counts.max(), m))
    cand = np.full((len(centres), k), P, np.int32)
    r, c = np.nonzero(inside)  # row-major: each row's points in increasing order
    cand[r, np.arange(len(r)) - np.repeat(np.cumsum(counts) - counts, counts)] = c
    return CandidateTable(lo, hi, n.astype(np.int64), periodic, w, pts, cand, m, bool(exact))


@dataclass
class ProductTable:
    """Exact Eq. 6 lookup of a product set: a view table, a light table and the pair index.

    ``pair[v * L + l]`` is the setting of view ``v`` and light ``l``.
    """

    views: CandidateTable
    lights: CandidateTable
    pair: np.ndarray
    beta: float
    m: int

    @property
    def k(self) -> int:
        return self.views.k + self.lights.k


@dataclass
class SettingTable:
    """Exact lookup over whole settings: a 4-D table (Eq. 6) or a canonical 3-D one (Eq. 7)."""

    table: CandidateTable
    isotropic: bool
    beta: float
    m: int

    @property
    def k(self) -> int:
        return self.table.k


def product_structure(settings) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(views, lights, pair)`` when the settings hold every view with every light once, else None.

    ``views`` ``(V, 2)`` and ``lights`` ``(L, 2)`` are the distinct directions
    (degrees, the same to :data:`~mitsuba_btf.directions.ANGLE_DECIMALS`); ``pair``
    ``(V * L,)`` the setting index of each pair.
    """
    s = np.asarray(settings, np.float64).reshape(-1, 4)
    key = np.round(s, ANGLE_DECIMALS)
    key[:, [1, 3]] = np.round(wrap_deg(key[:, [1, 3]]), ANGLE_DECIMALS)
    views, vi = np.unique(key[:, :2], axis=0, return_inverse=True)
    lights, li = np.unique(key[:, 2:], axis=0, return_inverse=True)
    V, L = len(views), len(lights)
    if V * L != len(s):
        return None
    pair = np.full(V * L, -1, np.int64)
    pair[vi.ravel() * L + li.ravel()] = np.arange(len(s))
    if np.any(pair < 0):
        return None
    return views, lights, pair.astype(np.int32)


def _hemisphere_table(directions, m, n_theta, n_phi) -> CandidateTable:
    return build_candidate_table(directions, m, (0.0, -180.0), (90.0, 180.0), (n_theta, n_phi),
                                 (False, True), (1.0, 1.0))


def canonical_coords(settings) -> np.ndarray:
    """``(θv, |relative azimuth|, θl)`` of settings ``(N, 4)``, degrees: the 3-D table's coordinates."""
    c = canonicalize(settings)[0]
    return c[:, :3]


def build_neighbour_table(settings, m: int = 4, beta: float = 1.0, isotropic: bool = False,
                          n_theta: int = 12, n_phi: int = 24, product: bool | None = None,
                          exact: bool | None = None):
    """The exact lookup table of a BTF's settings (see the module doc).

    Parameters
    ----------
    settings : array_like ``(N, 4)``
        Stored settings, degrees.
    m : int
        Neighbours per query (clipped to N).
    beta : float
        Eq. 6's light weight.
    isotropic : bool
        Eq. 7 distances (the canonical 3-D table).
    n_theta, n_phi : int
        Cells per hemisphere of the 4-D and 3-D tables: polar bins over
        [0, 90°], azimuth bins over 360° (over [0, 180°] for the canonical
        view azimuth).  The product tables, 2-D and so cheap, use four times
        as many along each.
    product : bool, optional
        Use the product decomposition; default: whenever the settings are a
        product set and ``isotropic`` is False.  It is always exact.
    exact : bool, optional
        The 4-D and 3-D tables: exact candidate sets (True) or the M settings
        nearest each cell's centre (False: ``k = M``, but a query near a
        cell's border may get another set than its own).  Default: exact when
        the bound costs at most :data:`EXACT_BUILD_LIMIT` (cells × settings)
        and gives at most :data:`EXACT_MAX_K` candidates per cell.

    Returns
    -------
    ProductTable or SettingTable
    """
    s = np.asarray(settings, np.float64).reshape(-1, 4)
    m = int(min(max(m, 1), len(s)))
    if isotropic:
        grid = dict(lo=(0.0, 0.0, 0.0), hi=(90.0, 180.0, 90.0), n=(n_theta, max(1, n_phi // 2), n_theta),
                    periodic=(False, False, False), weights=(1.0, beta / (1.0 + beta), beta))
        return SettingTable(_setting_table(canonical_coords(s), m, grid, exact), True, float(beta), m)
    ps = product_structure(s) if product in (None, True) else None
    if product and ps is None:
        raise ValueError("the settings are not every view with every light")
    if ps is not None:
        views, lights, pair = ps
        mv, ml = min(m, len(views)), min(m, len(lights))
        return ProductTable(_hemisphere_table(views, mv, 4 * n_theta, 4 * n_phi),
                            _hemisphere_table(lights, ml, 4 * n_theta, 4 * n_phi), pair, float(beta), m)
    grid = dict(lo=(0.0, -180.0, 0.0, -180.0), hi=(90.0, 180.0, 90.0, 180.0), n=(n_theta, n_phi, n_theta, n_phi),
                periodic=(False, True, False, True), weights=(1.0, 1.0, beta, beta))
    return SettingTable(_setting_table(s, m, grid, exact), False, float(beta), m)


#: Largest cells × settings for which :func:`build_neighbour_table` builds an exact 4-D or 3-D table
#: by default (about a second here; CUReT's 205 settings on the default 4-D grid are 1.7e7).
EXACT_BUILD_LIMIT = 2.0e7

#: Largest candidates per cell of a default exact 4-D or 3-D table (the kernel's gathers per query).
EXACT_MAX_K = 160


def _setting_table(points, m, grid, exact) -> CandidateTable:
    cells = int(np.prod(grid["n"]))
    if exact is None:
        if cells * len(points) <= EXACT_BUILD_LIMIT:
            t = build_candidate_table(points, m, **grid, exact=True)
            if t.k <= EXACT_MAX_K:
                return t
        return build_candidate_table(points, m, **grid, exact=False)
    return build_candidate_table(points, m, **grid, exact=bool(exact))


def table_neighbours(table, queries) -> np.ndarray:
    """The M neighbours ``(Q, m)`` of each query (degrees) from ``table``, nearest first, as the kernel finds them."""
    q = np.asarray(queries, np.float64).reshape(-1, 4)
    if isinstance(table, SettingTable):
        return table.table.nearest(canonical_coords(q) if table.isotropic else q)
    v = table.views.nearest(q[:, :2])
    lt = table.lights.nearest(q[:, 2:])
    dv = table.views.distances(q[:, :2], v)
    dl = table.lights.distances(q[:, 2:], lt)
    d2 = (dv[:, :, None] ** 2 + table.beta * dl[:, None, :] ** 2).reshape(len(q), -1)
    L = len(table.lights.points)
    j = table.pair[(v[:, :, None] * L + lt[:, None, :]).reshape(len(q), -1)]
    # Ties between equal distances go to the lower setting index, as in a stable sort of all settings.
    order = _stable_by(d2, j)[:, :table.m]
    return np.take_along_axis(j, order, axis=1)


def _stable_by(d: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per row, the order of increasing ``d``, ties broken by increasing ``index``."""
    first = np.argsort(index, axis=1, kind="stable")
    second = np.argsort(np.take_along_axis(d, first, axis=1), axis=1, kind="stable")
    return np.take_along_axis(first, second, axis=1)


def brute_force_neighbours(settings, queries, m: int, beta: float = 1.0, isotropic: bool = False) -> np.ndarray:
    """The M nearest settings of each query by a search over all of them (the reference of the tables).

    Not :func:`~mitsuba_btf.directions.eq8_weights`: Eq. 7 is computed here on
    canonical settings, as the tables do, so that the rotated copies of one
    setting tie exactly and ties go to the lower index in both (on raw
    settings their distances differ in the last bits).
    """
    s = np.asarray(settings, np.float64).reshape(-1, 4)
    q = np.asarray(queries, np.float64).reshape(-1, 4)
    if isotropic:
        d = isotropic_distance(canonicalize(q)[0][:, None, :], canonicalize(s)[0][None, :, :], beta)[0]
    else:
        d = setting_distance(q[:, None, :], s[None, :, :], beta)
    return np.argsort(d, axis=1, kind="stable")[:, :m]


def neighbour_recall(table, settings, queries, beta: float = 1.0) -> float:
    """Fraction of queries whose M neighbours from ``table`` are their own M nearest settings (1 when exact)."""
    iso = isinstance(table, SettingTable) and table.isotropic
    true = np.sort(brute_force_neighbours(settings, queries, table.m, beta, iso), axis=1)
    got = np.sort(table_neighbours(table, queries), axis=1)
    return float(np.mean(np.all(true == got, axis=1)))
