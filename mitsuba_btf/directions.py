"""The material frame, directions, settings, grids and setting distances.

Convention (used by every module of the package)
-------------------------------------------------
The material's local frame has **z = surface normal**, **x = image columns
increasing (right)** and **y = image rows decreasing (up)**.  A direction is
``(theta, phi)``: ``theta`` the polar angle from +z, ``phi`` the azimuth
measured from +x toward +y.  Directions point *away* from the surface (toward
the camera for the view, toward the source for the light).

Angles are in **degrees** at every public boundary (files, CLI, the functions
of this module unless a name ends in ``_rad``).  Setting distances (Eq. 6 /
Eq. 7) are computed on angles in **radians**, so the ``gamma`` of Eq. 8 is
per radian.

A *setting* is ``(view_theta, view_phi, light_theta, light_phi)`` in degrees;
arrays of settings have shape ``(N, 4)``.

Names used across the package
-----------------------------
``m``
    The ``M`` of Eq. 8: how many nearest stored settings a blend uses
    (:func:`eq8_weights`, :func:`~mitsuba_btf.synthesis.choose_references`,
    ``BTF.image``, the ``btf`` plugin's ``m``).
``refs``
    The synthesis option (:class:`~mitsuba_btf.synthesis.SynthesisOptions`)
    giving that ``m`` for the *sample* references copied into each
    synthesized image.  It is independent of the plugin's ``m``, which blends
    the *stored* images at render time.
``k``
    A candidate-table cell's capacity (``plugin.candidates``), not a neighbour count.
``isotropic``
    Eq. 7 distances instead of Eq. 6.  The formulas (:func:`eq8_weights`,
    :func:`~mitsuba_btf.synthesis.choose_references`) default to False, the plain
    Eq. 6, and so does the plugin unless the BTF is marked isotropic and does not
    cover the azimuths (a reduced set); the material-level choices default to True, the
    paper's isotropic materials: the synthesis option, the baselines that stand
    in for the synthesis (``synthesis.baselines``) and the per-material
    calibration (``compress.calibrate_btf``).  A BTF's ``isotropic`` mark is
    what its synthesis used.
"""

from __future__ import annotations

import csv
import importlib.resources

import numpy as np

__all__ = [
    "angles_to_vector", "vector_to_angles", "wrap_deg", "curet_conditions",
    "regular_grid", "hemisphere_grid", "setting_distance", "isotropic_distance",
    "rotate_setting", "reflect_setting", "parse_grid", "eq8_weights", "covers_azimuths",
    "regular_grid_order", "quadrilinear_weights", "INTERPOLATIONS", "resolve_interpolation",
]


def wrap_deg(a):
    """Wrap angles in degrees to ``(-180, 180]``."""
    a = np.asarray(a, dtype=np.float64)
    w = np.mod(a + 180.0, 360.0) - 180.0
    return np.where(w == -180.0, 180.0, w)


def _wrap_rad(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def angles_to_vector(theta_deg, phi_deg) -> np.ndarray:
    """Unit vectors from polar/azimuth angles in degrees.

    Parameters
    ----------
    theta_deg, phi_deg : array_like
        Polar angle from +z and azimuth from +x toward +y, degrees; broadcast together.

    Returns
    -------
    ndarray, shape ``(..., 3)``
    """
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    p = np.radians(np.asarray(phi_deg, dtype=np.float64))
    st = np.sin(t)
    return np.stack(np.broadcast_arrays(st * np.cos(p), st * np.sin(p), np.cos(t)), axis=-1)


def vector_to_angles(v) -> tuple[np.ndarray, np.ndarray]:
    """Polar and azimuth angles in degrees of vectors of shape ``(..., 3)`` (need not be unit).

    The azimuth of a vector along ±z is 0.  Azimuths lie in ``(-180, 180]``.
    """
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1)
    if np.any(n == 0):
        raise ValueError("zero-length direction vector")
    z = np.clip(v[..., 2] / n, -1.0, 1.0)
    theta = np.degrees(np.arccos(z))
    rho = np.hypot(v[..., 0], v[..., 1])
    phi = np.where(rho > 1e-12 * n, np.degrees(np.arctan2(v[..., 1], v[..., 0])), 0.0)
    return theta, wrap_deg(phi)


def curet_conditions(kept92_only: bool = False) -> np.ndarray:
    """The 205 imaging conditions of CUReT as an ``(205, 4)`` array of settings, degrees.

    Row ``k - 1`` is CUReT condition ``k`` (the ``kkk`` of ``NN-kkk.bmp``).

    Source: K. J. Dana, B. van Ginneken, S. K. Nayar, J. J. Koenderink,
    "Reflectance and Texture of Real-World Surfaces", ACM TOG 18(1), 1999
    (the Columbia-Utrecht Reflectance and Texture database).  The table ships
    as ``mitsuba_btf/data/curet_conditions.csv``.

    Parameters
    ----------
    kept92_only : bool
        Return only the 92 conditions of the widely used cropped grey subset.
    """
    rows = []
    ref = importlib.resources.files("mitsuba_btf") / "data" / "curet_conditions.csv"
    with ref.open("r") as f:
        for r in csv.DictReader(f):
            rows.append([float(r["theta_view_deg"]), float(r["phi_view_deg"]),
                         float(r["theta_light_deg"]), float(r["phi_light_deg"]),
                         int(r["in_curetgrey92"])])
    a = np.array(rows)
    if kept92_only:
        a = a[a[:, 4] == 1]
    return a[:, :4].copy()


def hemisphere_grid(n_theta: int, n_phi: int) -> np.ndarray:
    """Directions on a regular hemisphere grid, ``(n_theta * n_phi, 2)`` [theta, phi] in degrees.

    Polar angles are the centres of ``n_theta`` equal bins of [0°, 90°]
    (for 5: 9, 27, 45, 63, 81°); azimuths are ``360 * j / n_phi`` wrapped to (-180, 180].
    """
    if n_theta < 1 or n_phi < 1:
        raise ValueError("grid sizes must be positive")
    th = (np.arange(n_theta) + 0.5) * 90.0 / n_theta
    ph = wrap_deg(np.arange(n_phi) * 360.0 / n_phi)
    t, p = np.meshgrid(th, ph, indexing="ij")
    return np.stack([t.ravel(), p.ravel()], axis=1)


def regular_grid(n_theta: int = 5, n_phi: int = 12) -> np.ndarray:
    """All view × light combinations of :func:`hemisphere_grid` (the paper's 5×12×5×12 = 3600).

    Returns
    -------
    ndarray, shape ``((n_theta*n_phi)**2, 4)``; the light index varies fastest.
    """
    d = hemisphere_grid(n_theta, n_phi)
    n = len(d)
    v = np.repeat(d, n, axis=0)
    l = np.tile(d, (n, 1))
    return np.concatenate([v, l], axis=1)


#: The interpolation modes of a BTF lookup (the ``btf`` plugin's and :meth:`~mitsuba_btf.io.btf.BTF.image`'s).
INTERPOLATIONS = ("auto", "eq8", "nearest", "quadrilinear")


def resolve_interpolation(mode: str, settings, grid=False) -> str:
    """The lookup ``mode`` stands for on a BTF of ``settings`` (degrees ``(N, 4)``).

    ``"auto"`` is ``"quadrilinear"`` on a full regular grid (:func:`regular_grid_order`) and
    ``"eq8"`` on any other set: on a grid, weights linear in each angle between the 16
    surrounding nodes follow the grid's cells, where Eq. 8's M nearest settings mix nodes
    from either side of the query (``scripts/eval_grid.py`` measures both against the
    material).  Any other mode is returned as it is.  ``grid``: the settings'
    :func:`regular_grid_order` where the caller has it already (None: not a grid); by
    default it is found here.

    Raises
    ------
    ValueError
        ``mode`` is not one of :data:`INTERPOLATIONS`.
    """
    if mode not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be {', '.join(INTERPOLATIONS)}, got {mode!r}")
    if mode != "auto":
        return mode
    if grid is False:
        grid = regular_grid_order(settings)
    return "quadrilinear" if grid is not None else "eq8"


#: Decimals of a degree to which two directions are the same one when settings are matched
#: (grid and product structure tests): 1e-4°, far below any measured angle's precision.
ANGLE_DECIMALS = 4


def regular_grid_order(settings) -> tuple[int, int, np.ndarray] | None:
    """``(n_theta, n_phi, order)`` when ``settings`` are a full :func:`regular_grid` in any order, else None.

    ``order[g]`` is the index in ``settings`` of grid setting ``g`` (grid order:
    view θ, view φ, light θ, light φ, light fastest).  Angles match to 1e-4°,
    azimuths modulo 360°.  The one grid test of the package: the plugin's
    quadrilinear lookup and the synthesis' quadrilinear references use it.
    """
    s = _as_settings(settings).reshape(-1, 4)
    dec = ANGLE_DECIMALS
    key = lambda a: tuple(np.round([a[0], a[1] % 360.0, a[2], a[3] % 360.0], dec) % [1e9, 360.0, 1e9, 360.0])  # noqa: E731
    nt = len(np.unique(np.round(s[:, [0, 2]], dec)))
    nphi = len(np.unique(np.round(np.mod(s[:, [1, 3]], 360.0), dec) % 360.0))
    if nt < 1 or nphi < 1 or (nt * nphi) ** 2 != len(s):
        return None
    where = {key(c): k for k, c in enumerate(s)}
    order = np.array([where.get(key(g), -1) for g in regular_grid(nt, nphi)], dtype=np.int64)
    if (order < 0).any() or len(set(order.tolist())) != len(order):
        return None
    return nt, nphi, order


def quadrilinear_weights(target, n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadrilinear interpolation in ``(θ_v, φ_v, θ_l, φ_l)`` on the :func:`regular_grid` nodes.

    Polar nodes are the bin centres of :func:`hemisphere_grid`, clamped at
    the first and last; azimuth nodes every ``360 / n_phi`` degrees, wrapping.

    Parameters
    ----------
    target : array_like ``(4,)``
        Degrees.

    Returns
    -------
    grid_index : ndarray ``(16,)`` int
        Indices into ``regular_grid(n_theta, n_phi)`` (repeated where clamped).
    weight : ndarray ``(16,)``
        Their weights, summing to 1.
    """
    t = _as_settings(target).reshape(4)

    def theta(x):
        f = float(np.clip(x * n_theta / 90.0 - 0.5, 0.0, n_theta - 1))
        i0 = min(int(np.floor(f)), max(n_theta - 2, 0))
        return (i0, min(i0 + 1, n_theta - 1)), f - i0

    def phi(x):
        f = float(np.mod(x, 360.0)) / (360.0 / n_phi)
        i0 = int(np.floor(f)) % n_phi
        return (i0, (i0 + 1) % n_phi), f - np.floor(f)

    axes = [theta(t[0]), phi(t[1]), theta(t[2]), phi(t[3])]
    idx, w = np.zeros(16, np.int64), np.ones(16)
    for corner in range(16):
        node = []
        for ax, ((i0, i1), f) in enumerate(axes):
            hi = (corner >> ax) & 1
            node.append(i1 if hi else i0)
            w[corner] *= f if hi else 1.0 - f
        a, b, c, d = node
        idx[corner] = ((a * n_phi + b) * n_theta + c) * n_phi + d
    return idx, w


#: Directions a ``NTxNP`` grid may have: a grid is every view × light pair, so
#: 1024 directions are already ~10⁶ settings (the paper's 5x12: 60, i.e. 3600).
MAX_GRID_DIRECTIONS = 1024


def parse_grid(spec: str) -> tuple[int, int]:
    """Parse ``"5x12"`` into ``(5, 12)``."""
    try:
        a, b = spec.lower().split("x")
        nt, npf = int(a), int(b)
    except ValueError:
        raise ValueError(f"grid {spec!r}: expected NTxNP, e.g. 5x12") from None
    if nt < 1 or npf < 1:
        raise ValueError(f"grid {spec!r}: sizes must be positive")
    if nt * npf > MAX_GRID_DIRECTIONS:
        raise ValueError(f"grid {spec!r}: {nt * npf} directions, at most {MAX_GRID_DIRECTIONS} "
                         f"({MAX_GRID_DIRECTIONS ** 2} view × light settings)")
    return nt, npf


def _as_settings(c) -> np.ndarray:
    a = np.asarray(c, dtype=np.float64)
    if a.shape[-1] != 4:
        raise ValueError(f"settings need 4 angles (view θ, φ, light θ, φ), got shape {a.shape}")
    return a


def setting_distance(c1, c2, beta: float = 1.0) -> np.ndarray:
    """Eq. 6: ``sqrt(|V1 - V2|^2 + beta |L1 - L2|^2)`` over (polar, azimuth) angles, in radians.

    Parameters
    ----------
    c1, c2 : array_like, shape ``(..., 4)``
        Settings in degrees; broadcast against each other.
    beta : float
        Relative weight of the light difference.

    Notes
    -----
    Azimuth differences wrap around (350° and 10° are 20° apart).
    """
    a = np.radians(_as_settings(c1))
    b = np.radians(_as_settings(c2))
    d = a - b
    dv = d[..., 0] ** 2 + _wrap_rad(d[..., 1]) ** 2
    dl = d[..., 2] ** 2 + _wrap_rad(d[..., 3]) ** 2
    return np.sqrt(dv + beta * dl)


def direction_distance(c1, c2, beta: float = 1.0) -> np.ndarray:
    """``sqrt(∠(V1, V2)^2 + beta ∠(L1, L2)^2)``: Eq. 6 with the angles between the directions, in radians.

    Eq. 6 measures differences of (polar, azimuth) coordinates, which near
    the normal exaggerate: two lights 6° from the normal on opposite sides
    are 12° apart, but 180° apart in azimuth.  Where the azimuths agree this
    distance equals Eq. 6; everywhere it is true to the directions.

    Parameters
    ----------
    c1, c2 : array_like, shape ``(..., 4)``
        Settings in degrees; broadcast against each other.
    beta : float
        Relative weight of the light difference.
    """
    a, b = _as_settings(c1), _as_settings(c2)

    def angle(x, y):
        u, v = angles_to_vector(x[..., 0], x[..., 1]), angles_to_vector(y[..., 0], y[..., 1])
        return np.arccos(np.clip(np.sum(u * v, axis=-1), -1.0, 1.0))

    return np.sqrt(angle(a[..., :2], b[..., :2]) ** 2 + beta * angle(a[..., 2:], b[..., 2:]) ** 2)


def covers_azimuths(settings, max_gap_deg: float = 90.0, min_theta_deg: float = 1.0) -> bool:
    """Whether the settings sample the whole circle of view and of light azimuths.

    True when, among the directions more than ``min_theta_deg`` from the
    normal, neither the view nor the light azimuths leave a gap wider than
    ``max_gap_deg`` around the circle.  A BTF that covers them holds an image
    near every query; one that does not (a reduced isotropic BTF, e.g. light
    azimuth 0 only) needs the Eq. 7 symmetry to answer most queries.

    Parameters
    ----------
    settings : array_like ``(N, 4)``
        View θ, φ, light θ, φ in degrees.
    """
    s = _as_settings(settings)
    for t, p in ((s[:, 0], s[:, 1]), (s[:, 2], s[:, 3])):
        phi = np.sort(np.mod(p[t > min_theta_deg], 360.0))
        if len(phi) == 0:
            continue  # all along the normal: azimuth is meaningless there
        gaps = np.diff(np.r_[phi, phi[0] + 360.0])
        if gaps.max() > max_gap_deg:
            return False
    return True


def rotate_setting(c, r_deg) -> np.ndarray:
    """Rotate settings about the surface normal by ``r_deg`` degrees (adds to both azimuths)."""
    a = _as_settings(c).copy()
    r = np.asarray(r_deg, dtype=np.float64)
    a[..., 1] = wrap_deg(a[..., 1] + r)
    a[..., 3] = wrap_deg(a[..., 3] + r)
    return a


def reflect_setting(c) -> np.ndarray:
    """Reflect settings about the plane through the normal and their own light direction.

    The light is unchanged; the view azimuth becomes ``2 * light_phi - view_phi``.
    """
    a = _as_settings(c).copy()
    a[..., 1] = wrap_deg(2.0 * a[..., 3] - a[..., 1])
    return a


def isotropic_distance(c1, c2, beta: float = 1.0):
    """Eq. 7: ``min_r min(dist(C1, C2(r)), dist(Ĉ1, C2(r)))`` for isotropic materials.

    ``C2(r)`` is ``C2`` rotated about the normal by ``r``; ``Ĉ1`` is ``C1``
    reflected about its lighting direction.  Only the difference between view
    and light azimuths matters then; the minimum over ``r`` has a closed form:
    with ``a = φv1 - φv2`` and ``b = φl1 - φl2``, the best rotation is
    ``r = a + beta/(1+beta) * wrap(b - a)``, leaving an azimuth cost of
    ``beta/(1+beta) * wrap(b - a)^2``.

    Parameters
    ----------
    c1, c2 : array_like, shape ``(..., 4)``
        Settings in degrees.
    beta : float
        Relative weight of the light difference (Eq. 6).

    Returns
    -------
    dist : ndarray
        Distance in radians.
    r_deg : ndarray
        The rotation of ``C2`` (degrees, (-180, 180]) that attains it:
        ``rotate_setting(c2, r_deg)`` is the setting compared against ``C1``
        (or against ``reflect_setting(c1)`` where ``reflected``).
    reflected : ndarray of bool
        True where the reflected ``Ĉ1`` gave the smaller distance.
    """
    c1 = _as_settings(c1)
    c2 = _as_settings(c2)
    out = []
    for cand in (c1, reflect_setting(c1)):
        a = np.radians(cand)
        b = np.radians(c2)
        dth = (a[..., 0] - b[..., 0]) ** 2 + beta * (a[..., 2] - b[..., 2]) ** 2
        av = a[..., 1] - b[..., 1]
        al = a[..., 3] - b[..., 3]
        w = _wrap_rad(al - av)
        k = beta / (1.0 + beta)
        r = av + k * w
        out.append((np.sqrt(dth + k * w ** 2), np.degrees(r)))
    (d0, r0), (d1, r1) = out
    refl = d1 < d0 - 1e-12
    return np.where(refl, d1, d0), wrap_deg(np.where(refl, r1, r0)), refl


#: The defaults of Eq. 8 wherever it is evaluated (synthesis, ``BTF.image``, the plugin, compression,
#: the viewer): M references, Eq. 6's light weight β and the weights' exponent γ.
EQ8_M = 4
EQ8_BETA = 1.0
EQ8_GAMMA = 8.0


def eq8_weights(target, settings, m: int = EQ8_M, beta: float = EQ8_BETA, gamma: float = EQ8_GAMMA,
                isotropic: bool = False, directions: bool = False):
    """Eq. 8 interpolation weights of the ``m`` stored settings nearest to each target.

    ``w_i = exp(-gamma * dist(C_T, C_i)) / sum_k exp(-gamma * dist(C_T, C_k))``
    over the ``m`` nearest stored settings (Eq. 6 distance, or Eq. 7 when
    ``isotropic``).

    Parameters
    ----------
    target : array_like ``(4,)`` or ``(T, 4)``
        Settings in degrees.
    settings : array_like ``(N, 4)``
        Stored settings in degrees.
    m : int
        Number of neighbours (clipped to N).
    beta : float
        Light weight of Eq. 6.
    gamma : float
        Per radian (distances are in radians).
    isotropic : bool
        Eq. 7 distances (rotations about the normal and reflections) instead of Eq. 6.
    directions : bool
        :func:`direction_distance` (the angles between the directions) instead
        of Eq. 6's coordinate differences; not with ``isotropic``.

    Returns
    -------
    idx : ndarray ``(T, m)`` int — nearest first.
    w : ndarray ``(T, m)`` float — rows sum to 1.
    dist : ndarray ``(T, m)`` float — radians.
    """
    t = np.atleast_2d(_as_settings(target))
    s = _as_settings(settings)
    m = int(min(max(m, 1), len(s)))
    if isotropic and directions:
        raise ValueError("directions distances have no Eq. 7 form: give isotropic or directions, not both")
    if directions:
        d = direction_distance(t[:, None, :], s[None, :, :], beta)
    elif isotropic:
        d = isotropic_distance(t[:, None, :], s[None, :, :], beta)[0]
    else:
        d = setting_distance(t[:, None, :], s[None, :, :], beta)
    idx = np.argsort(d, axis=1, kind="stable")[:, :m]
    dn = np.take_along_axis(d, idx, axis=1)
    # Subtracting the nearest distance leaves the ratios unchanged and avoids underflow.
    e = np.exp(-gamma * (dn - dn[:, :1]))
    return idx, e / e.sum(axis=1, keepdims=True), dn
