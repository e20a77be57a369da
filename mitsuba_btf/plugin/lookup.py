"""Precomputed neighbour candidates for render-time Eq. 8 (numpy, no Mitsuba).

Searching all stored settings per shading point is too slow, so the
(view, light) space is cut into cells on a (θ, φ) grid per hemisphere and
each cell stores a fixed number ``K`` of *candidate* settings, as the
Bonn/UTIA renderers precompute neighbours on a parameterization of the
hemispheres.  At render time the true Eq. 6 (or Eq. 7) distances to the K
candidates are computed and the M nearest are blended with the Eq. 8
weights, so the result is exact Eq. 8 whenever the candidate list is
complete.  Completeness follows from the triangle inequality: for any query
q in a cell with centre c and radius r (the largest distance from c to a
point of the cell), its M nearest settings lie within ``d_M(c) + 2 r`` of c;
the table keeps every setting within that bound (up to ``k_max``, nearest
first, and reports how many cells were cut).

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
    """Cell grid and per-cell candidate indices.

    ``cand`` has shape ``(cells, k)``; unused slots hold ``n_settings`` (a
    sentinel the renderer places infinitely far away).
    """

    n_theta: int
    n_phi_view: int
    n_phi_light: int
    phi_view_range: tuple
    isotropic: bool
    cand: np.ndarray
    k: int
    truncated_cells: int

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


def build_candidate_table(settings, m: int = 4, beta: float = 1.0, isotropic: bool = False,
                          n_theta: int = 9, n_phi: int = 18, k_max: int = 16) -> CandidateTable:
    """Candidate settings per cell (see the module doc).

    Parameters
    ----------
    settings : array_like ``(N, 4)``
        Stored settings, degrees.
    m : int
        Neighbours the renderer will blend.
    n_theta, n_phi : int
        Cells per hemisphere: polar bins over [0, 90°], azimuth bins over 360°
        (over [0, 180°] for the canonical view azimuth when isotropic; the light
        azimuth then has one bin).
    k_max : int
        Most candidates kept per cell.
    """
    s = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
    n = len(s)
    m = int(min(m, n))
    if isotropic:
        ref = canonicalize(s)[0]
        npv, npl, pvr = max(1, n_phi // 2), 1, (0.0, 180.0)

        def distances(c):  # Eq. 7; its relative-azimuth weight beta/(1+beta) < 1 keeps the radius a bound
            return isotropic_distance(c[:, None, :], ref[None, :, :], beta)[0]
    else:
        ref = s
        npv, npl, pvr = n_phi, n_phi, (-180.0, 180.0)

        def distances(c):
            return setting_distance(c[:, None, :], ref[None, :, :], beta)
    centres, radius = _cell_centres_and_radius(n_theta, npv, npl, pvr, beta)
    kk = int(min(k_max, n))
    cand = np.full((len(centres), kk), n, dtype=np.int32)
    truncated = 0
    k_used = m
    chunk = max(1, 4_000_000 // max(n, 1))
    for a in range(0, len(centres), chunk):
        d = distances(centres[a:a + chunk])
        part = np.argpartition(d, kk - 1, axis=1)[:, :kk] if kk < n else np.tile(np.arange(n), (len(d), 1))
        dp = np.take_along_axis(d, part, axis=1)
        o = np.argsort(dp, axis=1, kind="stable")
        part, dp = np.take_along_axis(part, o, axis=1), np.take_along_axis(dp, o, axis=1)
        bound = dp[:, m - 1] + 2.0 * radius
        inside = (d <= bound[:, None] + 1e-12).sum(axis=1)
        truncated += int((inside > kk).sum())
        keep = np.maximum(np.minimum(inside, kk), m)
        k_used = max(k_used, int(keep.max()))
        cand[a:a + chunk] = np.where(np.arange(kk)[None, :] < keep[:, None], part, n)
    cand = np.ascontiguousarray(cand[:, :k_used])
    return CandidateTable(n_theta, npv, npl, pvr, isotropic, cand, k_used, truncated)
