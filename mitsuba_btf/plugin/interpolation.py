"""Interpolation modes of the ``btf`` plugin: from a query's view and light to stored settings and weights.

Each mode is one :class:`Lookup` subclass in :data:`LOOKUPS`, keyed by the
plugin's ``interpolation`` value.  A lookup gets the query's angles (radians,
the BTF frame) and returns ``[(j, w, xf), ...]``: stored setting ``j``, its
weight ``w`` (the weights sum to 1) and ``xf``, the uv transform of Eq. 7's
texel rotation (``None``: the texture stays in place).  Adding a mode means
one class here, registered in :data:`LOOKUPS`, and its test.

* ``eq8`` (:class:`Eq8Lookup`): the M nearest stored settings by Eq. 6 (or
  Eq. 7 for reduced, isotropic BTFs), picked among a precomputed cell's
  candidates (:mod:`mitsuba_btf.plugin.candidates`: exactly the query's own M
  nearest), weighted by Eq. 8 with the query's true distances.
* ``nearest`` (:class:`NearestLookup`): ``eq8`` with M = 1.
* ``quadrilinear`` (:class:`QuadrilinearLookup`): the 16 grid nodes around
  the query on a full regular grid BTF, weights linear in each angle.
"""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ..directions import regular_grid_order
from .backend import Backend
from .candidates import ProductTable, build_neighbour_table, canonicalize

_DEG = 180.0 / math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(a):
    """An angle difference wrapped into [-π, π] (radians)."""
    return a - _TWO_PI * dr.round(a / _TWO_PI)


class Lookup:
    """One interpolation mode (see the module doc).

    Parameters
    ----------
    settings : ndarray ``(N, 4)``
        The BTF's settings, degrees.
    options : dict
        Every property the plugin parses (``m``, ``beta``, ``gamma``, ``isotropic``,
        ``rotate_texels``, ``table_theta``, ``table_phi``, ``exact``), all present: their
        defaults are the plugin's (:class:`mitsuba_btf.plugin.btf_bsdf.BTFBSDF`), in one place.
    backend : Backend
    """

    #: Parameters exposed through ``mi.traverse`` (name -> attribute).
    traversed: dict = {}

    def __init__(self, settings: np.ndarray, options: dict, backend: Backend):
        self.b = backend
        self.N = len(settings)

    def neighbours(self, tv, pv, tl, pl, active=True) -> list:
        """``[(j, w, xf), ...]`` for the query ``(θv, φv, θl, φl)``, radians.

        ``active``: the lanes whose result is used; a lookup may skip work on
        the others (their ``j`` and ``w`` are then arbitrary but in range).
        """
        raise NotImplementedError

    def nbytes(self) -> int:
        """Bytes of the mode's tables."""
        return 0

    def describe(self) -> str:
        return type(self).__name__


#: Squared distance of an empty slot of the kernel's M best: larger than any real one.
_EMPTY = 1.0e30


def _keep_best(best: list, item: tuple) -> list:
    """``best`` (tuples ``(d, *payload)``, increasing ``d``) with ``item`` inserted and the largest dropped.

    One pass of selects: strict ``<``, so among equal distances the earlier
    item stays first (candidates come in increasing index, as a stable sort).
    """
    out = []
    cur = item
    for b in best:
        swap = cur[0] < b[0]
        out.append(tuple(dr.select(swap, c, x) for c, x in zip(cur, b)))
        cur = tuple(dr.select(swap, x, c) for c, x in zip(cur, b))
    return out


class _KernelTable:
    """A :class:`~mitsuba_btf.plugin.candidates.CandidateTable` on the kernel side: its cell and its M nearest."""

    def __init__(self, table, backend: Backend):
        self.t = table
        self.b = backend
        self.dim = len(table.n)
        self.points = backend.array(table.kernel_points().reshape(-1))
        self.cand = backend.array(table.cand.reshape(-1).astype(np.int32), np.int32)
        self.counts = backend.array((table.cand < len(table.points)).sum(axis=1).astype(np.int32), np.int32)

    def nbytes(self) -> int:
        return int(self.t.cand.nbytes + 4 * (self.t.points.size + self.dim + len(self.t.cand)))

    def cell(self, coords):
        """Cell index of ``coords`` (radians), as :meth:`CandidateTable.cell_index` computes it."""
        t = self.t
        idx = 0.0 * coords[0]
        for d in range(self.dim):
            f = dr.floor((coords[d] * _DEG - float(t.lo[d])) / float(t.hi[d] - t.lo[d]) * float(t.n[d]))
            n = float(t.n[d])
            f = f - n * dr.floor(f / n) if t.periodic[d] else dr.clip(f, 0.0, n - 1.0)
            idx = idx * n + f
        return self.b.index(idx)

    def point(self, j) -> tuple:
        """Kernel coordinates of table point ``j`` (adjacent reads)."""
        return self.b.gather_vector(self.points, j, self.dim)

    def nearest(self, coords, m: int, active=True) -> list:
        """``[(d², j), ...]``: the ``m`` nearest points of the query among its cell's candidates.

        A loop over the cell's own candidates (:func:`drjit.while_loop`): the
        kernel's size does not grow with the table's ``k``, and each lane
        visits only as many candidates as its cell holds; inactive lanes
        (``active`` false) visit none.
        """
        t, b = self.t, self.b
        cell = self.cell(coords)
        base, count = cell * t.k, b.gather_index(self.counts, cell)
        state = b.loop_state(cell, (0,) + (float(_EMPTY),) * m + (0,) * m)

        def body(i, *best):
            j = b.gather_index(self.cand, base + i)
            p = self.point(j)
            d2 = 0.0
            for d in range(self.dim):
                diff = coords[d] - p[d]
                if t.periodic[d]:
                    diff = _wrap(diff)
                d2 = d2 + float(t.weights[d]) * diff * diff
            kept = _keep_best(list(zip(best[:m], best[m:])), (d2, j))
            return (i + 1,) + tuple(x[0] for x in kept) + tuple(x[1] for x in kept)

        out = dr.while_loop(state, lambda i, *best: (i < count) & active, body)
        return list(zip(out[1:1 + m], out[1 + m:]))


class Eq8Lookup(Lookup):
    """The M nearest stored settings, weighted by Eq. 8 (see the module doc).

    Options: ``m`` (4), ``beta`` (1.0, Eq. 6's light weight), ``gamma`` (8.0,
    Eq. 8's falloff per radian), ``isotropic`` (Eq. 7 distances),
    ``rotate_texels`` (Eq. 7 applied to the texture, with ``isotropic``),
    ``table_theta`` and ``table_phi`` (12, 24: cells per hemisphere of the
    candidate tables), ``exact`` (None = automatic; see
    :func:`~mitsuba_btf.plugin.candidates.build_neighbour_table`).
    """

    traversed = {"gamma": "gamma"}

    def __init__(self, settings, options, backend):
        super().__init__(settings, options, backend)
        # Every option is given: the plugin's properties hold the defaults, in one place.
        self.beta = float(options["beta"])
        # Opaque: a traversed parameter, so a change does not recompile the kernels.
        self.gamma = backend.opaque(float(options["gamma"]))
        self.isotropic = bool(options["isotropic"])
        self.rotate_texels = bool(options["rotate_texels"]) and self.isotropic
        s = np.asarray(settings, np.float64)
        self.table = build_neighbour_table(s, int(options["m"]), self.beta, self.isotropic,
                                           int(options["table_theta"]), int(options["table_phi"]),
                                           exact=options["exact"])
        self.m = self.table.m
        b = backend
        if isinstance(self.table, ProductTable):
            self.views = _KernelTable(self.table.views, b)
            self.lights = _KernelTable(self.table.lights, b)
            self.pair = b.array(self.table.pair.astype(np.int32), np.int32)
            self.n_lights = len(self.table.lights.points)
        else:
            self.settings = _KernelTable(self.table.table, b)
        if self.rotate_texels:
            _, rot, refl = canonicalize(s)
            self.s_rot = b.array(np.radians(rot))
            self.s_refl = b.array(refl.astype(np.float32))

    def nbytes(self) -> int:
        if isinstance(self.table, ProductTable):
            return self.views.nbytes() + self.lights.nbytes() + int(self.table.pair.nbytes)
        return self.settings.nbytes() + (8 * self.N if self.rotate_texels else 0)

    def _nearest(self, tv, pv, tl, pl, active=True) -> list:
        """``[(d², j), ...]``, the query's M nearest settings, nearest first."""
        if not isinstance(self.table, ProductTable):
            if self.isotropic:
                return self.settings.nearest((tv, dr.abs(_wrap(pv - pl)), tl), self.m, active)
            return self.settings.nearest((tv, pv, tl, pl), self.m, active)
        views = self.views.nearest((tv, pv), min(self.m, len(self.table.views.points)), active)
        lights = self.lights.nearest((tl, pl), min(self.m, len(self.table.lights.points)), active)
        best = [(_EMPTY, 0, 0)] * self.m
        # Both lists are sorted, so a pair (a, b) among the M nearest has the a·b pairs (a' <= a,
        # b' <= b) before it: only pairs with (a + 1)(b + 1) <= M can be (8 of 16 for M = 4).
        for a, (dv2, v) in enumerate(views):
            for b, (dl2, lt) in enumerate(lights):
                if (a + 1) * (b + 1) <= self.m:
                    best = _keep_best(best, (dv2 + self.beta * dl2, v, lt))
        return [(d2, self.b.gather_index(self.pair, v * self.n_lights + lt)) for d2, v, lt in best]

    def neighbours(self, tv, pv, tl, pl, active=True) -> list:
        chosen = [(dr.sqrt(d2), j) for d2, j in self._nearest(tv, pv, tl, pl, active)]
        dmin = chosen[0][0]  # nearest first
        ws = [dr.exp(-self.gamma * (d - dmin)) for d, _ in chosen]
        total = ws[0]
        for w in ws[1:]:
            total = total + w  # not +=: that would alter ws[0] in place
        out = []
        for (d, j), w in zip(chosen, ws):
            xf = None
            if self.rotate_texels:
                # query uv → canonical (rotate by -φl, mirror if the query was reflected) → image j's frame.
                mir = dr.select(_wrap(pv - pl) < 0.0, 1.0, 0.0)
                xf = (-pl, mir, self.b.gather(self.s_rot, j), self.b.gather(self.s_refl, j))
            out.append((j, w / total, xf))
        return out

    def describe(self) -> str:
        kind = "product" if isinstance(self.table, ProductTable) else \
            ("exact" if self.table.table.exact else "approximate") + (" 3-D" if self.isotropic else " 4-D")
        return (f"eq8, m={self.m}, isotropic={self.isotropic}, rotate_texels={self.rotate_texels}, "
                f"table={kind} ({self.table.k} gathers)")


class NearestLookup(Eq8Lookup):
    """The one nearest stored setting (``m`` is accepted and ignored, so a scene can switch modes alone)."""

    def __init__(self, settings, options, backend):
        super().__init__(settings, {**options, "m": 1}, backend)

    def describe(self) -> str:
        return f"nearest, isotropic={self.isotropic}"


class QuadrilinearLookup(Lookup):
    """Linear in each of the four angles between the 16 surrounding nodes of a full regular grid BTF."""

    def __init__(self, settings, options, backend):
        super().__init__(settings, options, backend)
        g = regular_grid_order(settings)
        if g is None:
            raise ValueError("btf: quadrilinear interpolation needs a BTF on a full regular grid")
        self.n_theta, self.n_phi, order = g
        self._order_np = order
        self.order = backend.array(order.astype(np.int32), np.int32)

    def nbytes(self) -> int:
        return int(self._order_np.nbytes // 2)

    def _theta(self, t):
        f = t * (_DEG / 90.0 * self.n_theta) - 0.5
        i0 = dr.clip(dr.floor(f), 0, self.n_theta - 1)
        i1 = dr.minimum(i0 + 1, self.n_theta - 1)
        w = dr.clip(f - i0, 0.0, 1.0)
        return ((i0, 1.0 - w), (i1, w))

    def _phi(self, p):
        npf = self.n_phi
        f = (p * _DEG) / (360.0 / npf)
        fl = dr.floor(f)
        w = f - fl
        i0 = fl - npf * dr.floor(fl / npf)
        i1 = dr.select(i0 + 1 >= npf, 0.0 * i0, i0 + 1)
        return ((i0, 1.0 - w), (i1, w))

    def neighbours(self, tv, pv, tl, pl, active=True) -> list:  # a fixed 16 gathers: nothing to skip
        nt, npf = self.n_theta, self.n_phi
        out = []
        for a, wa in self._theta(tv):
            for b, wb in self._phi(pv):
                for c, wc in self._theta(tl):
                    for d, wd in self._phi(pl):
                        g = self.b.index(((a * npf + b) * nt + c) * npf + d)
                        out.append((self.b.gather_index(self.order, g), wa * wb * wc * wd, None))
        return out

    def describe(self) -> str:
        return "quadrilinear"


#: The interpolation modes, by the plugin's ``interpolation`` value.
LOOKUPS: dict = {"eq8": Eq8Lookup, "nearest": NearestLookup, "quadrilinear": QuadrilinearLookup}
