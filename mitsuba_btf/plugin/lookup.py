"""Precomputed neighbour sets for render-time Eq. 8 (numpy, no Mitsuba).

Searching all stored settings per shading point is too slow, so the
(view, light) space is cut into cells on a (θ, φ) grid per hemisphere and
each cell stores the M stored settings nearest to its centre (Eq. 6, or
Eq. 7 when isotropic), as the Bonn/UTIA renderers precompute neighbours on
a parameterization of the hemispheres.  At render time the kernel gathers
those M indices and computes the true distances from the query to them, so
the Eq. 8 weights are exact for that neighbour set and vary continuously
inside a cell; only the *set* is piecewise constant at the table's
resolution (``recall`` measures how often it equals the query's own M
nearest).

Isotropic BTFs are looked up in a *canonical frame*: the setting is rotated
about the normal so that the light azimuth is 0 and reflected so that the
view azimuth lies in [0°, 180°].  Eq. 7 depends only on the view azimuth
relative to the light, so canonical settings carry all it needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..directions import isotropic_distance, setting_distance, wrap_deg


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
    """Cell grid and per-cell neighbour indices ``cand`` of shape ``(cells, k)``, nearest first."""

    n_theta: int
    n_phi_view: int
    n_phi_light: int
    phi_view_range: tuple
    isotropic: bool
    cand: np.ndarray
    k: int

    def cell_index(self, vt, vp, lt, lp) -> np.ndarray:
        """Cell of (canonical, when isotropic) settings in degrees — the same arithmetic the kernel does."""
        it_v = np.clip(np.floor(np.asarray(vt) / 90.0 * self.n_theta), 0, self.n_theta - 1)
        it_l = np.clip(np.floor(np.asarray(lt) / 90.0 * self.n_theta), 0, self.n_theta - 1)
        lo, hi = self.phi_view_range
        fv = (np.asarray(vp) - lo) / (hi - lo) * self.n_phi_view
        ip_v = np.clip(np.floor(fv), 0, self.n_phi_view - 1) if self.isotropic else np.mod(np.floor(fv), self.n_phi_view)
        ip_l = np.mod(np.floor((np.asarray(lp) + 180.0) / 360.0 * self.n_phi_light), self.n_phi_light)
        return (((it_v * self.n_phi_view + ip_v) * self.n_theta + it_l) * self.n_phi_light + ip_l).astype(np.int64)


def _cell_centres_and_radius(n_theta, n_phi_view, n_phi_light, phi_view_range, beta):
    th = (np.arange(n_theta) + 0.5) * 90.0 / n_theta
    lo, hi = phi_view_range
    pv = lo + (np.arange(n_phi_view) + 0.5) * (hi - lo) / n_phi_view
    pl = -180.0 + (np.arange(n_phi_light) + 0.5) * 360.0 / n_phi_light
    grid = np.stack(np.meshgrid(th, pv, th, pl, indexing="ij"), -1).reshape(-1, 4)
    half = np.radians([45.0 / n_theta, 0.5 * (hi - lo) / n_phi_view, 45.0 / n_theta, 180.0 / n_phi_light])
    if n_phi_light == 1:
        half[3] = 0.0
    radius = float(np.sqrt(half[0] ** 2 + half[1] ** 2 + beta * (half[2] ** 2 + half[3] ** 2)))
    return grid, radius


def build_neighbour_table(settings, m: int = 4, beta: float = 1.0, isotropic: bool = False,
                          n_theta: int = 12, n_phi: int = 24) -> CandidateTable:
    """The M stored settings nearest to each cell centre (see the module doc).

    Parameters
    ----------
    settings : array_like ``(N, 4)``
        Stored settings, degrees.
    m : int
        Neighbours per cell (clipped to N), nearest first.
    n_theta, n_phi : int
        Cells per hemisphere: polar bins over [0, 90°], azimuth bins over 360°
        (over [0, 180°] for the canonical view azimuth when isotropic; the
        light azimuth then has one bin).
    """
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    n = len(s)
    m = int(min(max(m, 1), n))
    if isotropic:
        ref = canonicalize(s)[0]
        npv, npl, pvr = max(1, n_phi // 2), 1, (0.0, 180.0)
    else:
        ref = s
        npv, npl, pvr = n_phi, n_phi, (-180.0, 180.0)
    centres, _ = _cell_centres_and_radius(n_theta, npv, npl, pvr, beta)
    cand = np.empty((len(centres), m), dtype=np.int32)
    chunk = max(1, 8_000_000 // max(n, 1))
    for a in range(0, len(centres), chunk):
        c = centres[a:a + chunk]
        if isotropic:
            d = isotropic_distance(c[:, None, :], ref[None, :, :], beta)[0]
        else:
            d = setting_distance(c[:, None, :], ref[None, :, :], beta)
        part = np.argpartition(d, m - 1, axis=1)[:, :m] if m < n else np.tile(np.arange(n), (len(c), 1))
        order = np.argsort(np.take_along_axis(d, part, axis=1), axis=1, kind="stable")
        cand[a:a + chunk] = np.take_along_axis(part, order, axis=1)
    return CandidateTable(n_theta, npv, npl, pvr, isotropic, cand, m)


def neighbour_recall(table: CandidateTable, settings, queries, beta: float = 1.0) -> float:
    """Fraction of queries whose table neighbour set equals their own M nearest settings."""
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 4)
    if table.isotropic:
        s, q = canonicalize(s)[0], canonicalize(q)[0]
        d = isotropic_distance(q[:, None, :], s[None, :, :], beta)[0]
    else:
        d = setting_distance(q[:, None, :], s[None, :, :], beta)
    true = np.sort(np.argsort(d, axis=1, kind="stable")[:, :table.k], axis=1)
    got = np.sort(table.cand[table.cell_index(*q.T)], axis=1)
    return float(np.mean(np.all(true == got, axis=1)))
