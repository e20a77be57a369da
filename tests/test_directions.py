import numpy as np
import pytest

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
    a = np.column_stack([rng.uniform(0, 89, 50), rng.uniform(-180, 180, 50), rng.uniform(0, 89, 50), rng.uniform(-180, 180, 50)])
    b = np.column_stack([rng.uniform(0, 89, 50), rng.uniform(-180, 180, 50), rng.uniform(0, 89, 50), rng.uniform(-180, 180, 50)])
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
