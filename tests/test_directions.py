import numpy as np
import pytest

from conftest import random_settings
from mitsuba_btf import directions as d


def test_vector_angle_round_trip():
    rng = np.random.default_rng(1)
    th = rng.uniform(0.5, 89.5, 200)
    ph = rng.uniform(-179.5, 179.5, 200)
    v = d.angles_to_vector(th, ph)
    assert np.allclose(np.linalg.norm(v, axis=-1), 1)
    t2, p2 = d.vector_to_angles(v)
    assert np.allclose(t2, th) and np.allclose(p2, ph)
    assert np.allclose(d.angles_to_vector(t2, p2), v)
    # Vectors need not be unit; on the axes, the azimuth is exact (180 along -x, 0 along ±z).
    t3, p3 = d.vector_to_angles(v * rng.uniform(0.1, 10.0, (200, 1)))
    assert np.allclose(t3, th) and np.allclose(p3, ph)
    t4, p4 = d.vector_to_angles([[-2, 0, 2], [0, -3, 0], [0, 0, 5], [0, 0, -1]])
    assert np.allclose(t4, [45, 90, 0, 180]) and np.allclose(p4, [180, -90, 0, 0])
    with pytest.raises(ValueError, match="zero-length"):
        d.vector_to_angles([[1, 0, 0], [0, 0, 0]])
    assert np.allclose(d.setting_distance([0, 0, 0, 0], [0, 0, 10, 0]),
                       d.setting_distance([0, 0, 0, 0], [0, 0, 10, 0], beta=1.0))  # beta 1 by default


def test_frame_convention():
    assert np.allclose(d.angles_to_vector(0, 123), [0, 0, 1])
    assert np.allclose(d.angles_to_vector(90, 0), [1, 0, 0], atol=1e-12)
    assert np.allclose(d.angles_to_vector(90, 90), [0, 1, 0], atol=1e-12)  # azimuth from +x toward +y
    t, p = d.vector_to_angles([0, 0, 2])
    assert t == 0 and p == 0
    with pytest.raises(ValueError):
        d.vector_to_angles([0, 0, 0])


def test_wrap():
    assert np.allclose(d.wrap_deg([190, -190, 540, -180, 180]), [-170, 170, 180, 180, 180])


def test_curet_table():
    c = d.curet_conditions()
    assert c.shape == (205, 4)
    assert np.allclose(c[1], [56.25, 0.0, 78.75, 0.0])            # condition 2
    assert np.allclose(c[0], [79.6163, -112.8957, 78.75, -90.0])   # condition 1
    assert np.all((c[:, [0, 2]] >= 0) & (c[:, [0, 2]] < 90))
    assert d.curet_conditions(kept92_only=True).shape == (92, 4)


def test_curet_table_matches_radians_table(shared_dir):
    rows = np.loadtxt(shared_dir / "data/curet/table.txt")
    c = d.curet_conditions()
    for r in rows:
        k = int(r[0])
        assert np.allclose(np.radians(c[k - 1]), r[1:], atol=2e-4)


def test_regular_grid():
    g = d.regular_grid(5, 12)
    assert g.shape == (3600, 4)
    assert np.allclose(np.unique(g[:, 0]), [9, 27, 45, 63, 81])
    assert len(np.unique(g[:, 1])) == 12
    assert len(np.unique(g, axis=0)) == 3600
    assert d.regular_grid(2, 3).shape == (36, 4)
    assert d.regular_grid().shape == (3600, 4)  # the paper's grid is the default
    # Azimuths every 360/n_phi degrees, wrapped to (-180, 180]; the light index varies fastest.
    h = d.hemisphere_grid(2, 4)
    assert np.allclose(h, [[22.5, 0], [22.5, 90], [22.5, 180], [22.5, -90],
                           [67.5, 0], [67.5, 90], [67.5, 180], [67.5, -90]])
    assert np.allclose(d.regular_grid(1, 2), [[45, 0, 45, 0], [45, 0, 45, 180], [45, 180, 45, 0],
                                              [45, 180, 45, 180]])
    for bad in ((0, 4), (3, 0)):
        with pytest.raises(ValueError, match="positive"):
            d.hemisphere_grid(*bad)
    assert d.parse_grid("5x12") == (5, 12) and d.parse_grid("3X8") == (3, 8)
    with pytest.raises(ValueError, match="'5by12': expected NTxNP"):
        d.parse_grid("5by12")
    for bad in ("0x4", "3x0", "-1x-2"):
        with pytest.raises(ValueError, match="sizes must be positive"):
            d.parse_grid(bad)
    assert d.parse_grid("32x32") == (32, 32)  # MAX_GRID_DIRECTIONS itself is allowed
    with pytest.raises(ValueError, match="1025 directions, at most 1024"):
        d.parse_grid("25x41")


def test_eq6_symmetry_and_wraparound():
    rng = np.random.default_rng(2)
    a = random_settings(rng, 50)
    b = random_settings(rng, 50)
    assert np.allclose(d.setting_distance(a, b, 2.0), d.setting_distance(b, a, 2.0))
    assert np.allclose(d.setting_distance(a, a), 0)
    # 350° and 10° are 20° apart.
    x = d.setting_distance([30, 350, 40, 0], [30, 10, 40, 0])
    assert np.isclose(x, np.radians(20))
    # beta weights the light term.
    y = d.setting_distance([30, 0, 40, 0], [30, 0, 50, 0], beta=4.0)
    assert np.isclose(y, 2 * np.radians(10))


def _brute_iso(c1, c2, beta):
    rs = np.arange(-180, 180, 0.01)
    best = (np.inf, None, None)
    for refl, cand in ((False, np.asarray(c1)), (True, d.reflect_setting(c1))):
        dist = d.setting_distance(cand[None, :], d.rotate_setting(np.asarray(c2)[None, :].repeat(len(rs), 0), rs), beta)
        k = int(np.argmin(dist))
        if dist[k] < best[0] - 1e-9:
            best = (dist[k], rs[k], refl)
    return best


def test_eq7_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        c1 = [rng.uniform(0, 89), rng.uniform(-180, 180), rng.uniform(0, 89), rng.uniform(-180, 180)]
        c2 = [rng.uniform(0, 89), rng.uniform(-180, 180), rng.uniform(0, 89), rng.uniform(-180, 180)]
        beta = rng.uniform(0.3, 3)
        dist, r, refl = d.isotropic_distance(c1, c2, beta)
        bd, br, brefl = _brute_iso(c1, c2, beta)
        assert abs(dist - bd) < 1e-4
        # The returned rotation attains the distance.
        cand = d.reflect_setting(c1) if refl else np.asarray(c1)
        assert np.isclose(d.setting_distance(cand, d.rotate_setting(c2, r), beta), dist, atol=1e-9)


def test_eq7_rotation_invariance_and_symmetry():
    rng = np.random.default_rng(4)
    for _ in range(20):
        c1 = np.array([rng.uniform(0, 89), rng.uniform(-180, 180), rng.uniform(0, 89), rng.uniform(-180, 180)])
        c2 = np.array([rng.uniform(0, 89), rng.uniform(-180, 180), rng.uniform(0, 89), rng.uniform(-180, 180)])
        base = d.isotropic_distance(c1, c2)[0]
        for r in (17.0, -120.0, 179.0):
            assert np.isclose(d.isotropic_distance(d.rotate_setting(c1, r), c2)[0], base)
            assert np.isclose(d.isotropic_distance(c1, d.rotate_setting(c2, r))[0], base)
        assert np.isclose(d.isotropic_distance(c2, c1)[0], base)
        assert d.isotropic_distance(c1, c2)[0] <= d.setting_distance(c1, c2) + 1e-12


def test_eq7_reflection_case():
    # C2 is the mirror image of C1 about C1's light plane, rotated: only the reflection matches exactly.
    c1 = np.array([40.0, 30.0, 50.0, 80.0])   # view 50° clockwise of the light
    c2 = d.rotate_setting(d.reflect_setting(c1), 65.0)
    dist, r, refl = d.isotropic_distance(c1, c2)
    assert refl and dist < 1e-9
    assert np.isclose(d.wrap_deg(r), -65.0)
    # A plain rotation needs no reflection.
    dist2, r2, refl2 = d.isotropic_distance(c1, d.rotate_setting(c1, 100.0))
    assert not refl2 and dist2 < 1e-9 and np.isclose(r2, -100.0)


def _eq6_reference(c1, c2, beta):
    """Eq. 6 written from its definition, one pair at a time, with math's functions."""
    import math

    def wrap(x):  # the shorter way around the circle, radians
        return (x + math.pi) % (2 * math.pi) - math.pi

    a, b = [math.radians(x) for x in c1], [math.radians(x) for x in c2]
    return math.sqrt((a[0] - b[0]) ** 2 + wrap(a[1] - b[1]) ** 2
                     + beta * ((a[2] - b[2]) ** 2 + wrap(a[3] - b[3]) ** 2))


def _eq8_reference(target, settings, m, beta, gamma, distance):
    dist = [distance(target, s, beta) for s in settings]
    order = sorted(range(len(settings)), key=lambda i: (dist[i], i))[:m]
    e = [np.exp(-gamma * dist[i]) for i in order]
    return order, [x / sum(e) for x in e], [dist[i] for i in order]


def test_eq8_weights_match_the_formula_written_from_its_definition():
    rng = np.random.default_rng(11)
    settings = random_settings(rng, 40)
    for m, beta, gamma in ((4, 1.0, 8.0), (1, 2.5, 3.0), (7, 0.4, 20.0), (40, 1.0, 0.5)):
        targets = random_settings(rng, 5)
        idx, w, dist = d.eq8_weights(targets, settings, m=m, beta=beta, gamma=gamma)
        assert idx.shape == w.shape == dist.shape == (5, m)
        for t, i_row, w_row, d_row in zip(targets, idx, w, dist):
            ri, rw, rd = _eq8_reference(t, settings, m, beta, gamma, _eq6_reference)
            assert list(i_row) == ri
            assert np.allclose(w_row, rw, rtol=1e-12, atol=1e-15) and np.allclose(d_row, rd, rtol=1e-12)
    # The defaults are the paper's M = 4, beta = 1, gamma = 8 per radian and Eq. 6.
    t = settings[3] + [2.0, 5.0, -3.0, 4.0]
    ri, rw, rd = _eq8_reference(t, settings, 4, 1.0, 8.0, _eq6_reference)
    idx, w, dist = d.eq8_weights(t, settings)  # one target of shape (4,): one row
    assert idx.shape == (1, 4) and list(idx[0]) == ri and np.allclose(w[0], rw) and np.allclose(dist[0], rd)


def test_eq8_weights_clip_m_break_ties_low_and_survive_a_large_gamma():
    rng = np.random.default_rng(12)
    settings = random_settings(rng, 6)
    t = settings[2] + 1.0
    assert d.eq8_weights(t, settings, m=0)[0].shape == (1, 1)        # at least one neighbour
    idx, w, _ = d.eq8_weights(t, settings, m=99)                      # at most all of them
    assert idx.shape == (1, 6) and sorted(idx[0]) == list(range(6)) and np.isclose(w.sum(), 1)
    # Equal distances keep the lower index first (a stable order).
    twins = np.vstack([settings[:3], settings[1], settings[1]])
    idx, w, dist = d.eq8_weights(settings[1], twins, m=3)
    assert list(idx[0]) == [1, 3, 4] and np.allclose(w[0], 1 / 3) and np.allclose(dist[0], 0)
    # Far from every stored setting with a huge gamma, exp(-gamma d) underflows to 0 for all: the
    # weights must still be the limit (all on the nearest), not 0/0.
    far = np.array([[80.0, 0.0, 80.0, 0.0], [10.0, 0.0, 10.0, 0.0], [10.0, 1.0, 10.0, 0.0]])
    idx, w, dist = d.eq8_weights([0.0, 0.0, 0.0, 0.0], far, m=3, gamma=5000.0)
    assert np.all(np.isfinite(w)) and list(idx[0]) == [1, 2, 0]
    assert np.isclose(w[0, 0], 1 / (1 + np.exp(-5000.0 * (dist[0, 1] - dist[0, 0]))))


def test_eq8_weights_isotropic_use_eq7_minimised_by_brute_force():
    rng = np.random.default_rng(13)
    settings = random_settings(rng, 10)
    beta = 1.7

    def eq7(c1, c2, b):
        return _brute_iso(c1, c2, b)[0]

    for t in random_settings(rng, 2):
        idx, w, dist = d.eq8_weights(t, settings, m=4, beta=beta, gamma=8.0, isotropic=True)
        ri, rw, rd = _eq8_reference(t, settings, 4, beta, 8.0, eq7)
        assert list(idx[0]) == ri
        assert np.allclose(dist[0], rd, atol=1e-4) and np.allclose(w[0], rw, atol=2e-3)
        # Eq. 7 distances never exceed Eq. 6's, and differ for a generic setting.
        plain = d.eq8_weights(t, settings, m=4, beta=beta)[2]
        assert dist[0, 0] <= plain[0, 0] + 1e-12 and not np.allclose(dist, plain)


def _hat_weights(x, nodes, spacing, period=None):
    """1-D linear interpolation weights: tent functions on the nodes (with periodic images)."""
    shifts = (-period, 0.0, period) if period else (0.0,)
    return np.array([sum(max(0.0, 1.0 - abs(x - c - s) / spacing) for s in shifts) for c in nodes])


def _quadrilinear_reference(target, nt, nphi):
    th_nodes = (np.arange(nt) + 0.5) * 90.0 / nt
    ph_nodes = np.arange(nphi) * 360.0 / nphi
    axes = []
    for k, x in enumerate(target):
        if k % 2 == 0:  # polar: clamped to the first and last bin centres
            axes.append(_hat_weights(np.clip(x, th_nodes[0], th_nodes[-1]), th_nodes, 90.0 / nt))
        else:           # azimuth: periodic
            axes.append(_hat_weights(np.mod(x, 360.0), ph_nodes, 360.0 / nphi, 360.0))
    return np.einsum("a,b,c,d->abcd", *axes).ravel()


def test_quadrilinear_weights_match_tent_functions_between_the_nodes():
    rng = np.random.default_rng(14)
    for nt, nphi in ((5, 12), (3, 4), (1, 1), (2, 1), (1, 3)):
        for _ in range(25):
            # Off the grid nodes, beyond the clamped polar ends and outside [0, 360).
            target = [rng.uniform(-5, 95), rng.uniform(-400, 400), rng.uniform(-5, 95), rng.uniform(-400, 400)]
            idx, w = d.quadrilinear_weights(target, nt, nphi)
            assert idx.shape == w.shape == (16,) and idx.dtype.kind == "i"
            dense = np.zeros((nt * nphi) ** 2)
            np.add.at(dense, idx, w)
            assert np.allclose(dense, _quadrilinear_reference(target, nt, nphi), atol=1e-12)
            assert np.isclose(w.sum(), 1.0)
    # A function linear in each angle inside the grid is reproduced exactly at any point between nodes.
    g = d.regular_grid(5, 12)
    f = lambda s: 2 * s[..., 0] - s[..., 2] + 0.5  # noqa: E731
    target = [31.0, 12.5, 50.0, 100.0]
    idx, w = d.quadrilinear_weights(target, 5, 12)
    assert np.isclose(np.dot(w, f(g[idx])), f(np.array(target)))


def test_regular_grid_order_finds_a_shuffled_grid_and_nothing_else():
    rng = np.random.default_rng(15)
    g = d.regular_grid(3, 4)
    perm = rng.permutation(len(g))
    s = g[perm].copy()
    s[::5, 1] += 360.0          # azimuths match modulo 360
    s[::7, 3] -= 720.0
    s[1::9] += [3e-5, 0.0, -3e-5, 0.0]  # below the 1e-4° precision
    nt, nphi, order = d.regular_grid_order(s)
    assert (nt, nphi) == (3, 4) and order.dtype == np.int64
    assert np.array_equal(order, np.argsort(perm)) and np.allclose(d.wrap_deg(s[order] - g), 0, atol=1e-4)
    assert d.regular_grid_order(d.regular_grid(5, 12))[:2] == (5, 12)
    assert d.regular_grid_order(d.regular_grid(2, 6).reshape(1, -1, 4))[:2] == (2, 6)  # any leading shape
    dup = s.copy()
    dup[4] = dup[5]
    dup1 = s.copy()
    dup1[1] = dup1[5]           # a duplicate at index 1: a missing setting must not read as index 1
    off = s.copy()
    off[4, 0] += 0.01           # one polar angle off the grid by 0.01°
    for bad in (s[:-1], dup, dup1, off, d.curet_conditions(), np.vstack([s, s])):
        assert d.regular_grid_order(bad) is None


def test_covers_azimuths_counts_every_gap_around_the_circle():
    def sets(view_phis, light_phis, view_theta=45.0, light_theta=45.0):
        n = max(len(view_phis), len(light_phis))
        return np.column_stack([np.full(n, view_theta), np.resize(view_phis, n),
                                np.full(n, light_theta), np.resize(light_phis, n)])

    quarter = [0.0, 90.0, 180.0, -90.0]
    assert d.covers_azimuths(d.regular_grid(5, 12))
    assert d.covers_azimuths(sets(quarter, quarter))                     # gaps of exactly 90°
    assert not d.covers_azimuths(sets([0.0, 90.0, 180.0, 271.0], quarter))  # a 91° gap in the view
    assert not d.covers_azimuths(sets(quarter, [0.0]))                   # a reduced BTF: light at 0° only
    assert not d.covers_azimuths(sets([0.0, 80.0, 160.0, 240.0], quarter))  # the gap across 360° (120°)
    assert d.covers_azimuths(sets([0.0, 80.0, 160.0, 240.0], quarter), max_gap_deg=120.0)
    # Directions within min_theta_deg of the normal carry no azimuth; all of them there: no constraint.
    assert d.covers_azimuths(sets([0.0], quarter, view_theta=1.0))
    # A near-normal view does not fill the view azimuths' 180° gap, unless min_theta_deg lets it count.
    gappy = np.vstack([sets([0.0, 90.0, 180.0], quarter), sets([-90.0], [0.0], view_theta=0.5)])
    assert not d.covers_azimuths(gappy) and d.covers_azimuths(gappy, min_theta_deg=0.25)
    assert not d.covers_azimuths(sets([0.0], quarter, view_theta=1.5))
    assert d.covers_azimuths(sets([0.0], quarter, view_theta=1.5), min_theta_deg=2.0)
    with pytest.raises(ValueError, match=r"settings need 4 angles \(view θ, φ, light θ, φ\), got shape \(3, 3\)"):
        d.covers_azimuths(np.zeros((3, 3)))


def test_rotate_reflect_and_eq7_details():
    c = np.array([[30.0, 170.0, 40.0, -20.0], [10.0, 0.0, 20.0, 90.0]])
    assert np.allclose(d.rotate_setting(c, [20.0, -100.0]), [[30, -170, 40, 0], [10, -100, 20, -10]])
    assert np.allclose(d.rotate_setting(c[0], 0.0), c[0]) and d.rotate_setting(c, 0.0) is not c
    assert np.allclose(d.reflect_setting(c), [[30, 150, 40, -20], [10, 180, 20, 90]])
    # A view in its light's plane is its own reflection: no reflection is reported for it.
    own = [30.0, 50.0, 40.0, 50.0]
    dist, r, refl = d.isotropic_distance(own, d.rotate_setting(own, 33.0))
    assert not refl and dist < 1e-9 and np.isclose(r, -33.0)
    # beta defaults to 1 and weights the polar light term too.
    a, b = [30.0, 0.0, 40.0, 0.0], [30.0, 0.0, 50.0, 0.0]
    assert np.isclose(d.isotropic_distance(a, b)[0], np.radians(10))
    assert np.isclose(d.isotropic_distance(a, b, 4.0)[0], np.radians(20))
    v = d.angles_to_vector([10.0, 20.0, 30.0], 45.0)  # broadcast: three polar angles, one azimuth
    assert v.shape == (3, 3) and np.allclose(v[:, 0], v[:, 1])


def test_integer_settings_and_edge_sized_grids():
    # Integer input is read as float64: a fractional rotation or reflection is not truncated.
    c = np.array([[30, 170, 40, -21]])
    assert np.allclose(d.rotate_setting(c, 20.5), [[30, -169.5, 40, -0.5]])
    assert np.allclose(d.reflect_setting(c), [[30, 148, 40, -21]])
    assert np.allclose(d.reflect_setting([[30, 170, 40, -20.5]]), [[30, 149, 40, -20.5]])
    # One polar bin or one azimuth is a valid grid, everywhere a grid is named.
    assert np.allclose(d.hemisphere_grid(2, 1), [[22.5, 0], [67.5, 0]])
    assert d.parse_grid("1x4") == (1, 4) and d.parse_grid("4x1") == (4, 1)
    for nt, nphi in ((1, 4), (3, 1), (1, 1)):
        got = d.regular_grid_order(d.regular_grid(nt, nphi))
        assert got[:2] == (nt, nphi) and np.array_equal(got[2], np.arange((nt * nphi) ** 2))
    with pytest.raises(ValueError, match=r"^grid sizes must be positive$"):
        d.hemisphere_grid(2, 0)
    with pytest.raises(ValueError, match=r"^grid '25x41': 1025 directions, at most 1024 \(1048576 view × light settings\)$"):
        d.parse_grid("25x41")
    with pytest.raises(ValueError, match=r"^zero-length direction vector$"):
        d.vector_to_angles([0.0, 0.0, 0.0])


def test_near_axis_vectors_azimuth_and_rounded_azimuths_in_a_grid():
    # Within 1e-12 of the axis relative to the length, the azimuth is 0 (not arctan2 of rounding noise).
    t, p = d.vector_to_angles([[0.0, 1e-12, 5.0], [0.0, 1e-9, 5.0]])
    assert p[0] == 0.0 and np.isclose(p[1], 90.0) and np.allclose(t, 0.0, atol=1e-6)
    # An azimuth a hair under 360° (or under 0°) is the grid's 0°.
    g = d.regular_grid(2, 4)
    s = g.copy()
    s[s[:, 1] == 0.0, 1] = -3e-5
    s[s[:, 3] == 0.0, 3] = 360.0 - 3e-5
    got = d.regular_grid_order(s)
    assert got is not None and np.array_equal(got[2], np.arange(len(g)))
    # A target given as one row of settings is the same target.
    i1, w1 = d.quadrilinear_weights([[31.0, 12.5, 50.0, 100.0]], 5, 12)
    i2, w2 = d.quadrilinear_weights([31.0, 12.5, 50.0, 100.0], 5, 12)
    assert np.array_equal(i1, i2) and np.array_equal(w1, w2)


def test_azimuth_coverage_checks_the_light_when_every_view_is_at_the_normal():
    normal_views = np.column_stack([np.zeros(3), [0.0, 30.0, 60.0], np.full(3, 45.0), [0.0, 30.0, 60.0]])
    assert not d.covers_azimuths(normal_views)   # the light's azimuths leave a 300° gap
    normal_lights = normal_views[:, [2, 3, 0, 1]]
    assert not d.covers_azimuths(normal_lights)


def test_eq8_weights_break_ties_low_among_many_equal_distances():
    # More than 16 equal distances: numpy's default sort is not stable there, the Eq. 8 pick must be.
    base = np.array([[40.0, 10.0, 30.0, -50.0]])
    settings = np.vstack([base + [5.0, 0.0, 0.0, 0.0], np.repeat(base, 40, axis=0)])
    for isotropic in (False, True):
        idx, w, dist = d.eq8_weights(base[0], settings, m=25, isotropic=isotropic)
        assert list(idx[0]) == list(range(1, 26)) and np.allclose(w, 1 / 25) and np.allclose(dist, 0, atol=1e-7)


def test_resolve_interpolation_picks_quadrilinear_on_full_grids_only():
    """``auto`` is quadrilinear on a full regular grid (any order), Eq. 8 on CUReT's set and on a
    grid with a setting missing; named modes pass through; the plugin's lookups are the modes."""
    from mitsuba_btf.directions import INTERPOLATIONS, curet_conditions, regular_grid, resolve_interpolation
    from mitsuba_btf.plugin.interpolation import LOOKUPS
    g = regular_grid(2, 4)
    assert resolve_interpolation("auto", g) == "quadrilinear"
    assert resolve_interpolation("auto", g[::-1]) == "quadrilinear"
    assert resolve_interpolation("auto", g[1:]) == "eq8"
    assert resolve_interpolation("auto", curet_conditions()) == "eq8"
    assert resolve_interpolation("nearest", g) == "nearest"
    assert set(INTERPOLATIONS) - {"auto"} == set(LOOKUPS)
    with pytest.raises(ValueError, match="interpolation must be auto, eq8, nearest, quadrilinear, got 'cubic'"):
        resolve_interpolation("cubic", g)
