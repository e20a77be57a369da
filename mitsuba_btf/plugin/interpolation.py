"""Interpolation modes of the ``btf`` plugin: from a query's view and light to stored settings and weights.

Each mode is one :class:`Lookup` subclass in :data:`LOOKUPS`, keyed by the
plugin's ``interpolation`` value.  A lookup gets the query's angles (radians,
the BTF frame) and returns ``[(j, w, xf), ...]``: stored setting ``j``, its
weight ``w`` (the weights sum to 1) and ``xf``, the uv transform of Eq. 7's
texel rotation (``None``: the texture stays in place).  Adding a mode means
one class here, registered in :data:`LOOKUPS`, and its test.

* ``eq8`` (:class:`Eq8Lookup`): the M nearest stored settings by Eq. 6 (or
  Eq. 7 for reduced, isotropic BTFs), found through a precomputed candidate
  table (:mod:`mitsuba_btf.plugin.lookup`), weighted by Eq. 8 with the
  query's true distances.
* ``nearest`` (:class:`NearestLookup`): ``eq8`` with M = 1.
* ``quadrilinear`` (:class:`QuadrilinearLookup`): the 16 grid nodes around
  the query on a full regular grid BTF, weights linear in each angle.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..directions import regular_grid_order
from .backend import Backend
from .lookup import build_neighbour_table, canonicalize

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
        The plugin's properties this mode reads (``m``, ``beta``, ``gamma``, ...).
    backend : Backend
    """

    #: Parameters exposed through ``mi.traverse`` (name -> attribute).
    traversed: dict = {}

    def __init__(self, settings: np.ndarray, options: dict, backend: Backend):
        self.b = backend
        self.N = len(settings)

    def neighbours(self, tv, pv, tl, pl) -> list:
        """``[(j, w, xf), ...]`` for the query ``(θv, φv, θl, φl)``, radians."""
        raise NotImplementedError

    def nbytes(self) -> int:
        """Bytes of the mode's tables."""
        return 0

    def describe(self) -> str:
        return type(self).__name__


class Eq8Lookup(Lookup):
    """The M nearest stored settings, weighted by Eq. 8 (see the module doc).

    Options: ``m`` (4), ``beta`` (1.0, Eq. 6's light weight), ``gamma`` (8.0,
    Eq. 8's falloff per radian), ``isotropic`` (Eq. 7 distances),
    ``rotate_texels`` (Eq. 7 applied to the texture, with ``isotropic``),
    ``table_theta`` and ``table_phi`` (12, 24: cells of the candidate table).
    """

    traversed = {"gamma": "gamma"}

    def __init__(self, settings, options, backend):
        super().__init__(settings, options, backend)
        self.m = int(options.get("m", 4))
        self.beta = float(options.get("beta", 1.0))
        gamma = float(options.get("gamma", 8.0))
        # Opaque: a traversed parameter, so a change does not recompile the kernels.
        self.gamma = gamma if backend.scalar else dr.opaque(mi.Float, gamma)
        self.isotropic = bool(options.get("isotropic", False))
        self.rotate_texels = bool(options.get("rotate_texels", False)) and self.isotropic
        s = np.asarray(settings, np.float64)
        if self.isotropic:
            ref, rot, refl = canonicalize(s)
        else:
            ref, rot, refl = s, np.zeros(len(s)), np.zeros(len(s), bool)
        self.table = build_neighbour_table(s, self.m, self.beta, self.isotropic,
                                           int(options.get("table_theta", 12)), int(options.get("table_phi", 24)))
        self.m = self.table.k
        b = backend
        # The four angles of each stored setting side by side: one packet gather per neighbour.
        self.s_angles = b.array(np.radians(ref).astype(np.float32).reshape(-1))
        self.s_rot = b.array(np.radians(rot))
        self.s_refl = b.array(refl.astype(np.float32))
        self.cand = b.array(self.table.cand.reshape(-1).astype(np.int32), np.int32)

    def nbytes(self) -> int:
        return int(self.table.cand.nbytes + 7 * 4 * self.N)

    def _cell(self, tv, qpv, tl, qlp):
        """The candidate-table cell of a (canonical, for Eq. 7) query."""
        t = self.table
        itv = dr.clip(dr.floor(tv * (_DEG / 90.0 * t.n_theta)), 0, t.n_theta - 1)
        itl = dr.clip(dr.floor(tl * (_DEG / 90.0 * t.n_theta)), 0, t.n_theta - 1)
        lo, hi = t.phi_view_range
        fv = dr.floor((qpv * _DEG - lo) / (hi - lo) * t.n_phi_view)
        ipv = dr.clip(fv, 0, t.n_phi_view - 1) if self.isotropic else fv - t.n_phi_view * dr.floor(fv / t.n_phi_view)
        fl = dr.floor((qlp * _DEG + 180.0) / 360.0 * t.n_phi_light)
        ipl = fl - t.n_phi_light * dr.floor(fl / t.n_phi_light)
        return self.b.index(((itv * t.n_phi_view + ipv) * t.n_theta + itl) * t.n_phi_light + ipl)

    def _setting(self, j):
        if self.b.scalar:
            return tuple(float(x) for x in self.s_angles[4 * j:4 * j + 4])
        a = dr.gather(mi.Vector4f, self.s_angles, j)
        return a.x, a.y, a.z, a.w

    def neighbours(self, tv, pv, tl, pl) -> list:
        if self.isotropic:
            rel = _wrap(pv - pl)
            q_refl = rel < 0.0
            qpv, qlp = dr.abs(rel), 0.0 * pl
        else:
            qpv, qlp = pv, pl
        cell = self._cell(tv, qpv, tl, qlp)
        k_fac = self.beta / (1.0 + self.beta)
        chosen = []
        for k in range(self.m):
            j = self.b.gather_index(self.cand, cell * self.m + k)
            svt, svp, slt, slp = self._setting(j)
            dth = (tv - svt) ** 2 + self.beta * (tl - slt) ** 2
            if self.isotropic:
                # Eq. 7 on canonical settings: relative azimuths, with the reflected option.
                d0 = _wrap(qpv - svp)
                d1 = _wrap(-qpv - svp)
                use1 = dr.abs(d1) < dr.abs(d0)
                dd = dr.select(use1, d1, d0)
                chosen.append((dr.sqrt(dth + k_fac * dd * dd), j, use1))
            else:
                dv = _wrap(pv - svp)
                dl = _wrap(pl - slp)
                chosen.append((dr.sqrt(dth + dv * dv + self.beta * dl * dl), j, False))
        dmin = chosen[0][0]
        for d, _, _ in chosen[1:]:
            dmin = dr.minimum(dmin, d)
        ws = [dr.exp(-self.gamma * (d - dmin)) for d, _, _ in chosen]
        total = ws[0]
        for w in ws[1:]:
            total = total + w  # not +=: that would alter ws[0] in place
        out = []
        for (d, j, reflected), w in zip(chosen, ws):
            xf = None
            if self.rotate_texels:
                # query uv → canonical (rotate by -φl, mirror if reflected) → image j's frame.
                mir = dr.select(q_refl, 1.0, 0.0)
                mir = dr.select(reflected, 1.0 - mir, mir)
                xf = (-pl, mir, self.b.gather(self.s_rot, j), self.b.gather(self.s_refl, j))
            out.append((j, w / total, xf))
        return out

    def describe(self) -> str:
        return f"eq8, m={self.m}, isotropic={self.isotropic}, rotate_texels={self.rotate_texels}"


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

    def neighbours(self, tv, pv, tl, pl) -> list:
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
