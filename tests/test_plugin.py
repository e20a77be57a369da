import subprocess
import sys

import numpy as np
import pytest

import mitsuba_btf as mb
import mitsuba as mi
import drjit as dr
from conftest import eval_one_query_at_a_time, random_settings
from mitsuba_btf.directions import angles_to_vector, eq8_weights, regular_grid
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.materials import Material
from mitsuba_btf.render.capture import capture_btf

vectorized = not mi.variant().startswith("scalar")
pytestmark = pytest.mark.skipif(not vectorized, reason="plugin tests run the vectorized variant")

RHO = 0.6


@pytest.fixture(scope="module")
def flat_btf(tmp_path_factory):
    p = tmp_path_factory.mktemp("btf") / "flat.btf"
    mat = Material("flat", np.zeros((16, 16), np.float32), np.full((16, 16, 3), RHO, np.float32),
                   {"type": "diffuse"}, "reflectance")
    capture_btf(mat, p, regular_grid(3, 6), spp=4)
    return p


@pytest.fixture(scope="module")
def textured_btf(tmp_path_factory):
    p = tmp_path_factory.mktemp("btf") / "pebbles.btf"
    capture_btf("pebbles", p, regular_grid(2, 4), size=24, spp=4)
    return p


def _si(n, uv, wi):
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    return si


def _eval(bsdf, uv, wi, wo, mode=None):
    ctx = mi.BSDFContext() if mode is None else mi.BSDFContext(mode)
    v = bsdf.eval(ctx, _si(len(uv), uv, wi), mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))
    return np.stack([v.x.numpy(), v.y.numpy(), v.z.numpy()], -1)


def _random_dirs(rng, n, max_theta=89.0):
    return angles_to_vector(rng.uniform(0, max_theta, n), rng.uniform(-180, 180, n))


def test_flat_lambertian_values_at_any_setting(flat_btf):
    b = mi.load_dict({"type": "btf", "filename": str(flat_btf)})
    rng = np.random.default_rng(0)
    wi, wo = _random_dirs(rng, 500), _random_dirs(rng, 500)
    v = _eval(b, rng.uniform(-2, 3, (500, 2)), wi, wo)
    expect = RHO * wo[:, 2] / np.pi
    # Measured: 0.02 % of rho / pi (half-float texels); a 2.5 % gain anywhere would be 2.5 % at cos 1.
    assert np.max(np.abs(v[:, 0] - expect)) < 0.002 * RHO / np.pi


def _plane_scene(bsdf, light_dir=None, spp=16):
    return {
        "type": "scene", "integrator": {"type": "path", "max_depth": 2},
        "plane": {"type": "rectangle", "bsdf": bsdf},
        "light": {"type": "point", "position": [1.0, 0.5, 1.5], "intensity": 3.0},
        "sensor": {"type": "perspective", "fov": 50,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0.8, -2.0, 2.2], target=[0, 0, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 48, "height": 48, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}}}


def test_flat_btf_renders_like_diffuse(flat_btf):
    a = np.array(mi.render(mi.load_dict(_plane_scene({"type": "btf", "filename": str(flat_btf)})), seed=1))
    b = np.array(mi.render(mi.load_dict(_plane_scene({"type": "diffuse", "reflectance": {"type": "rgb", "value": RHO}})), seed=1))
    assert np.abs(a - b).mean() < 0.01 * b.mean()
    assert np.all(np.isfinite(a))


def _room(bsdf, spp=64):
    """Floor and two walls of one BSDF, a point light, paths of up to 5 bounces."""
    rot = mi.ScalarTransform4f()
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 6},
            "floor": {"type": "rectangle", "bsdf": bsdf},
            "wall": {"type": "rectangle", "bsdf": bsdf, "to_world": rot.translate([0, 1, 1]).rotate([1, 0, 0], 90)},
            "wall2": {"type": "rectangle", "bsdf": bsdf, "to_world": rot.translate([-1, 0, 1]).rotate([0, 1, 0], 90)},
            "light": {"type": "point", "position": [0.3, 0.0, 0.8], "intensity": 2.0},
            "sensor": {"type": "perspective", "fov": 60,
                       "to_world": rot.look_at(origin=[1.5, -2.0, 1.6], target=[-0.2, 0.3, 0.4], up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 48, "height": 48, "pixel_format": "rgb"},
                       "sampler": {"type": "independent", "sample_count": spp}}}


def test_flat_btf_interreflects_like_diffuse(flat_btf):
    """Multi-bounce: sampling, weights and values of a flat BTF are those of ``diffuse``.

    The plugin samples the cosine hemisphere from the same random numbers as
    ``diffuse``, so with one seed the two renders agree to 0.02 % per pixel
    (measured), while two seeds of ``diffuse`` differ by 2.9 %, and a 2.5 %
    brighter albedo moves the image mean by 3.2 %.
    """
    a = np.array(mi.render(mi.load_dict(_room({"type": "btf", "filename": str(flat_btf)})), seed=1))[..., :3]
    b = np.array(mi.render(mi.load_dict(_room({"type": "diffuse", "reflectance": {"type": "rgb", "value": RHO}})),
                           seed=1))[..., :3]
    assert abs(a.mean() / b.mean() - 1) < 0.005
    assert np.abs(a - b).mean() < 0.005 * b.mean()


def test_nearest_reproduces_stored_image(textured_btf):
    from mitsuba_btf.render import HeightFieldRenderer
    btf = BTF.open(textured_btf)
    i = 5
    s = btf.settings[i]
    stored = btf.image_at(i)
    # Rectified orthographic render of a flat 24x24 plane carrying the BTF: pixel (c, r) sees texel (c, r).
    r = HeightFieldRenderer(np.zeros((24, 24)), bsdf={"type": "btf", "filename": str(textured_btf),
                                                        "interpolation": "nearest", "filter": "nearest",
                                                        "m": 2},  # accepted (and unused) with nearest
                            spp=4, max_depth=2, border=2)
    img = r.render(s)
    assert np.allclose(img, stored, rtol=2e-6, atol=1e-7), np.abs(img - stored).max()


def _const_btf(path, S, rng):
    """Constant images ``c_i cos θl_i``: the plugin then returns ``Σ w_i c_i · cos(query θl)``."""
    c = rng.uniform(0.2, 1.0, len(S))
    btf = BTF.create(path, S, (2, 2, 1), {"isotropic": False}, pixel_type="float")
    for i, s in enumerate(S):
        btf.write(i, np.full((2, 2, 1), c[i] * np.cos(np.radians(s[2])), np.float32))
    return c


def _ubo_like():
    """Every view with every light of UBO2003's 81 directions (θ rings 0..75°): 6561 settings."""
    rings = [(0, 1), (15, 6), (30, 12), (45, 18), (60, 20), (75, 24)]
    d = np.array([(t, (p + 180) % 360 - 180) for t, k in rings for p in np.arange(k) * 360 / k])
    return np.array([[*v, *lt] for v in d for lt in d])


@pytest.mark.parametrize("name", ["grid", "curet", "random"])
def test_eq8_weights_match_brute_force(tmp_path, name):
    """Regular (product: two 2-D tables), CUReT's 205 and 250 random settings (exact 4-D table): at
    random queries the plugin's value is brute-force Eq. 8 over all settings, its M nearest and weights."""
    from mitsuba_btf.directions import curet_conditions
    rng = np.random.default_rng(3)
    S = {"grid": regular_grid(2, 4), "curet": curet_conditions(),
         "random": random_settings(rng, 250)}[name]
    c = _const_btf(tmp_path / "const.btf", S, rng)
    n = 400
    Q = random_settings(rng, n)
    for m, gamma in ((4, 8.0), (2, 3.0), (1, 8.0)):
        b = mi.load_dict({"type": "btf", "filename": str(tmp_path / "const.btf"), "m": m, "gamma": gamma,
                          "interpolation": "eq8", **({"exact": True} if name == "random" else {})})
        assert "table=" + ("product" if name == "grid" else "exact 4-D") in b.to_string()
        v = _eval(b, rng.uniform(0, 1, (n, 2)), angles_to_vector(Q[:, 0], Q[:, 1]), angles_to_vector(Q[:, 2], Q[:, 3]))
        idx, w, _ = eq8_weights(Q, S, m=m, gamma=gamma)
        expect = (w * c[idx]).sum(1) * np.cos(np.radians(Q[:, 2]))
        assert np.allclose(v[:, 0], expect, rtol=2e-3), (m, np.abs(v[:, 0] / expect - 1).max())  # float32 angles
    # Weights sum to one: images equal to cos(light) give cos(query light) everywhere.
    ones = BTF.create(tmp_path / "ones.btf", S, (2, 2, 1), {}, pixel_type="float")
    for i, s in enumerate(S):
        ones.write(i, np.full((2, 2, 1), np.cos(np.radians(s[2])), np.float32))
    b = mi.load_dict({"type": "btf", "filename": str(tmp_path / "ones.btf")})
    wl = _random_dirs(rng, 200)
    v = _eval(b, rng.uniform(0, 1, (200, 2)), _random_dirs(rng, 200), wl)[:, 0]
    assert np.allclose(v, wl[:, 2], rtol=1e-3, atol=1e-6)


def test_btf_image_has_the_plugins_modes_and_default(tmp_path):
    """``BTF.image`` (numpy) and the plugin give the same value for every mode, the same default
    (``auto``: quadrilinear on this regular grid)."""
    rng = np.random.default_rng(6)
    S = regular_grid(2, 4)
    _const_btf(tmp_path / "g.btf", S, rng)
    btf = BTF.open(tmp_path / "g.btf")
    Q = random_settings(rng, 40)
    wv, wl = angles_to_vector(Q[:, 0], Q[:, 1]), angles_to_vector(Q[:, 2], Q[:, 3])
    uv = np.full((len(Q), 2), 0.5)
    raw = np.array([btf.image_at(i).mean() for i in range(len(S))])
    unit = raw / np.cos(np.radians(S[:, 2]))  # the plugin relights each image by its own cos θl
    for mode in (None, "auto", "eq8", "nearest", "quadrilinear"):
        b = mi.load_dict({"type": "btf", "filename": str(tmp_path / "g.btf"), **({} if mode is None else
                                                                                {"interpolation": mode})})
        plugin = _eval(b, uv, wv, wl)[:, 0] / np.cos(np.radians(Q[:, 2]))
        numpy_ = np.array([(btf.image(q[:2], q[2:]) if mode is None else
                            btf.image(q[:2], q[2:], interpolation=mode)).mean() for q in Q])
        if mode in (None, "auto", "quadrilinear"):
            idx, w = map(np.array, zip(*[_quad(btf, q) for q in Q]))
        elif mode == "nearest":
            idx, w = np.array([[btf.nearest(q[:2], q[2:], isotropic=False)] for q in Q]), np.ones((len(Q), 1))
        else:
            idx, w, _ = eq8_weights(Q, S)
        assert np.allclose(plugin, (w * unit[idx]).sum(1), rtol=2e-3), mode
        assert np.allclose(numpy_, (w * raw[idx]).sum(1), rtol=1e-5), mode
    with pytest.raises(ValueError, match="interpolation"):
        btf.image([0, 0], [0, 0], interpolation="bilinear")


def _quad(btf, q):
    from mitsuba_btf.directions import quadrilinear_weights, regular_grid_order
    nt, npf, order = regular_grid_order(btf.settings)
    g, w = quadrilinear_weights(q, nt, npf)
    return order[g], w


def test_nearest_returns_the_stored_image_at_every_stored_setting(tmp_path):
    from mitsuba_btf.directions import curet_conditions
    rng = np.random.default_rng(4)
    for S in (curet_conditions(), regular_grid(3, 8)):
        c = _const_btf(tmp_path / f"n{len(S)}.btf", S, rng)
        b = mi.load_dict({"type": "btf", "filename": str(tmp_path / f"n{len(S)}.btf"), "interpolation": "nearest"})
        inside = S[:, 0] < 89.5  # the plugin's directions are above the horizon
        v = _eval(b, np.full((len(S), 2), 0.5), angles_to_vector(S[:, 0], S[:, 1]), angles_to_vector(S[:, 2], S[:, 3]))
        assert np.allclose(v[inside, 0], (c * np.cos(np.radians(S[:, 2])))[inside], rtol=2e-3)  # half texels


def _table_case(name):
    """``(settings, isotropic)`` of one case of the table tests."""
    from mitsuba_btf.directions import curet_conditions
    if name == "turned":
        turned = curet_conditions().copy()
        turned[:, [1, 3]] = np.mod(turned[:, [1, 3]], 360.0)  # azimuths written in [0, 360)
        return turned, False
    sets = {"curet": curet_conditions, "grid": lambda: regular_grid(3, 8), "ubo": _ubo_like,
            "irregular": lambda: random_settings(np.random.default_rng(10), 300)}
    return sets[name.removesuffix("_iso")](), name.endswith("_iso")


# One case per test (not one loop), so that the cases run in parallel and a failing case is named.
@pytest.mark.parametrize("m", [1, 4])
@pytest.mark.parametrize("case", ["curet", "turned", "curet_iso", "grid", "grid_iso", "ubo", "irregular"])
def test_candidate_tables_are_exact_against_brute_force(case, m):
    """Every table kind at CUReT and UBO densities, and on an irregular set, against a search over all."""
    from mitsuba_btf.plugin.candidates import (ProductTable, brute_force_neighbours, build_neighbour_table,
                                           neighbour_recall, table_neighbours)
    S, iso = _table_case(case)
    Q = random_settings(np.random.default_rng(9), 3000)
    t = build_neighbour_table(S, m, isotropic=iso, exact=True)
    assert isinstance(t, ProductTable) == (len(S) in (576, 6561) and not iso)
    assert t.k <= 130 or len(S) != 205  # the turned azimuths do not widen CUReT's cells
    assert neighbour_recall(t, S, Q) == 1.0
    if m == 1:  # at the stored settings themselves (every 8th of UBO's 6561), each one's own index
        own = S[::8] if len(S) > 1000 else S
        assert np.array_equal(table_neighbours(t, own)[:, 0], brute_force_neighbours(S, own, 1, isotropic=iso)[:, 0])


def test_default_table_is_exact_up_to_the_build_limit_and_the_candidate_bound(monkeypatch):
    """``exact=None`` builds the exact table where cells x settings <= EXACT_BUILD_LIMIT and it has
    at most EXACT_MAX_K candidates per cell, else the approximate one (both bounds inclusive)."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin import candidates as lookup
    S = curet_conditions()
    cost = 12 * 24 * 12 * 24 * len(S)  # the default 4-D grid's cells x CUReT's settings
    k = lookup.build_neighbour_table(S, 4, exact=True).k

    def default_is_exact(limit, max_k):
        monkeypatch.setattr(lookup, "EXACT_BUILD_LIMIT", limit)
        monkeypatch.setattr(lookup, "EXACT_MAX_K", max_k)
        t = lookup.build_neighbour_table(S, 4).table
        assert t.exact == (t.k == k) and (t.exact or t.k == 4)
        return t.exact

    assert default_is_exact(cost, k)
    assert not default_is_exact(cost - 1, k)
    assert not default_is_exact(cost, k - 1)


def test_candidate_tables_bound_matters():
    """Cells holding only the M settings nearest their centre are not exact."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import build_neighbour_table, neighbour_recall
    Q = random_settings(np.random.default_rng(9), 3000)
    approx = build_neighbour_table(curet_conditions(), 4, exact=False)
    assert approx.k == 4 and neighbour_recall(approx, curet_conditions(), Q) < 0.8


@pytest.mark.parametrize("opts", [{}, {"interpolation": "nearest"}, {"interpolation": "quadrilinear"},
                                  {"isotropic": True}, {"filter": "nearest"}])
def test_no_nan_inf_at_edges(textured_btf, opts):
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf), **opts})
    rng = np.random.default_rng(5)
    n = 400
    wi = np.concatenate([_random_dirs(rng, n // 2, 90.0), -_random_dirs(rng, n // 2)])      # grazing and backfacing
    wo = np.concatenate([angles_to_vector(np.full(n // 2, 89.999), rng.uniform(-180, 180, n // 2)),
                         angles_to_vector(rng.uniform(90, 180, n // 2), rng.uniform(-180, 180, n // 2))])
    uv = rng.uniform(-50, 50, (n, 2))  # far outside [0, 1]
    for mode in (mi.TransportMode.Radiance, mi.TransportMode.Importance):
        v = _eval(b, uv, wi, wo, mode)
        assert np.all(np.isfinite(v)) and np.all(v >= 0)
        assert np.all(v[n // 2:] == 0)  # below-horizon light or backface


def test_quadrilinear_reproduces_grid_settings(textured_btf):
    btf = BTF.open(textured_btf)
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf), "interpolation": "quadrilinear", "filter": "nearest"})
    uv = np.array([[(3 + 0.5) / 24, (7 + 0.5) / 24]])
    for i in (0, 9, 40):
        s = btf.settings[i]
        v = _eval(b, uv, angles_to_vector(s[0], s[1])[None], angles_to_vector(s[2], s[3])[None])
        assert np.allclose(v[0], btf.image_at(i)[7, 3], rtol=1e-5, atol=1e-7)


def _quadrilinear_reference(q, c_of, nt, npf):
    """Quadrilinear blend of ``c_of(setting) / cos(light θ)`` at query ``q`` (degrees), written out:
    θ nodes at bin centres (clamped at the ends), φ nodes every 360/npf degrees (wrapping)."""
    def theta(t):
        f = np.clip(t * nt / 90.0 - 0.5, 0, nt - 1)
        i0 = int(np.floor(f))
        i1 = min(i0 + 1, nt - 1)
        return [(i0, 1 - (f - i0)), (i1, f - i0)]

    def phi(p):
        f = (p % 360.0) / (360.0 / npf)
        i0 = int(np.floor(f)) % npf
        return [(i0, 1 - (f - np.floor(f))), ((i0 + 1) % npf, f - np.floor(f))]

    node = lambda i, j: ((i + 0.5) * 90.0 / nt, j * 360.0 / npf)  # noqa: E731
    total = 0.0
    for a, wa in theta(q[0]):
        for b, wb in phi(q[1]):
            for c, wc in theta(q[2]):
                for d, wd in phi(q[3]):
                    s = (*node(a, b), *node(c, d))
                    total += wa * wb * wc * wd * c_of(s) / np.cos(np.radians(s[2]))
    return total * np.cos(np.radians(q[2]))


def test_quadrilinear_between_grid_nodes_matches_an_independent_reference(tmp_path):
    rng = np.random.default_rng(8)
    tex = rng.uniform(0.2, 1.0, (8, 8, 3)).astype(np.float32)
    c_of = lambda s: 0.3 + 0.2 * np.sin(np.radians(s[0])) * np.cos(np.radians(s[1] - 20)) \
        + 0.1 * np.cos(np.radians(s[2])) ** 2 + 0.05 * np.sin(np.radians(s[3]))  # noqa: E731
    st = regular_grid(3, 6)
    b = BTF.create(tmp_path / "q.btf", st, tex.shape, {}, pixel_type="float")
    for k, s in enumerate(st):
        b.write(k, (tex * c_of(s)).astype(np.float32))
    bsdf = mi.load_dict({"type": "btf", "filename": str(tmp_path / "q.btf"), "interpolation": "quadrilinear",
                         "filter": "nearest"})
    n = 300
    q = random_settings(rng, n)
    r, c = rng.integers(0, 8, n), rng.integers(0, 8, n)
    uv = np.stack([(c + 0.5) / 8, (r + 0.5) / 8], 1)
    v = _eval(bsdf, uv, angles_to_vector(q[:, 0], q[:, 1]), angles_to_vector(q[:, 2], q[:, 3]))
    want = np.array([_quadrilinear_reference(qq, c_of, 3, 6) for qq in q])[:, None] * tex[r, c]
    np.testing.assert_allclose(v, want, rtol=1e-3, atol=1e-6)  # float32 angles from vectors in the kernel
    # The numpy source of the formula (synthesis uses it) gives the same blend.
    from mitsuba_btf.directions import quadrilinear_weights
    for qq, ww in zip(q[:50], want[:50, 0] / tex[r[:50], c[:50], 0]):
        idx, w = quadrilinear_weights(qq, 3, 6)
        got = np.cos(np.radians(qq[2])) * sum(wk * c_of(st[g]) / np.cos(np.radians(st[g][2])) for g, wk in zip(idx, w))
        assert abs(got - ww) < 1e-9 * max(1.0, abs(ww))


def test_importance_mode_swaps_roles(textured_btf):
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(2)
    a, c = _random_dirs(rng, 50, 80), _random_dirs(rng, 50, 80)
    uv = rng.uniform(0, 1, (50, 2))
    rad = _eval(b, uv, a, c)                                   # view a, light c
    imp = _eval(b, uv, c, a, mi.TransportMode.Importance)      # wi = light c, wo = view a
    assert np.allclose(imp, rad * (a[:, 2] / c[:, 2])[:, None], rtol=1e-4, atol=1e-7)


def test_chi2_sample_matches_pdf(textured_btf):
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
    for wi in ([0, 0, 1], list(angles_to_vector(60, 30))):
        sample, pdf = BSDFAdapter("btf", f'<string name="filename" value="{textured_btf}"/>', wi=[float(x) for x in wi])
        chi2 = ChiSquareTest(domain=SphericalDomain(), sample_func=sample, pdf_func=pdf, sample_dim=3,
                             sample_count=200000)
        assert chi2.run()


def test_sample_weight_is_value_over_pdf_on_textured_data(textured_btf):
    """``sample()`` returns the sampled direction's ``eval / pdf`` (the BTF's texels, not a constant),
    ``pdf()`` agrees with the sampled pdf, and sampled directions stay above the surface."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(9)
    n = 2000
    uv = rng.uniform(0, 1, (n, 2))
    wi = _random_dirs(rng, n, 80)
    si = _si(n, uv, wi)
    ctx = mi.BSDFContext()
    bs, weight = b.sample(ctx, si, mi.Float(rng.uniform(0, 1, n)), mi.Point2f(*rng.uniform(0, 1, (2, n))))
    wo = np.stack([bs.wo.x.numpy(), bs.wo.y.numpy(), bs.wo.z.numpy()], -1)
    w = np.stack([weight.x.numpy(), weight.y.numpy(), weight.z.numpy()], -1)
    val = _eval(b, uv, wi, wo)
    pdf = b.pdf(ctx, _si(n, uv, wi), mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])).numpy()
    ok = pdf > 1e-3
    assert ok.mean() > 0.95 and np.all(wo[:, 2] >= 0)
    np.testing.assert_allclose(bs.pdf.numpy()[ok], pdf[ok], rtol=1e-4)
    np.testing.assert_allclose(w[ok], val[ok] / pdf[ok, None], rtol=1e-3, atol=1e-6)
    assert np.std(w[ok, 0] / np.maximum(wo[ok, 2], 1e-3)) > 0.01  # texture and shading, not a constant weight


@pytest.mark.parametrize("props", [{}, {"interpolation": "nearest"}, {"interpolation": "quadrilinear"},
                                   {"isotropic": True, "rotate_texels": True}, {"filter": "nearest"}])
def test_scalar_variant_in_process_agrees_with_the_vectorized_one(textured_btf, props):
    """The scalar kernels (the backend's scalar branches, every lookup) give the vectorized values
    at random queries.  In process, unlike the scene test below, so that coverage and mutation
    tools see the scalar code run."""
    first = mi.variant()
    rng = np.random.default_rng(4)
    n = 6
    uv, wi, wo = rng.uniform(-1, 2, (n, 2)), _random_dirs(rng, n, 75), _random_dirs(rng, n, 75)
    want = _eval(mi.load_dict({"type": "btf", "filename": str(textured_btf), **props}), uv, wi, wo)
    try:
        mb.set_variant("scalar_rgb")
        b = mi.load_dict({"type": "btf", "filename": str(textured_btf), **props})
        np.testing.assert_allclose(eval_one_query_at_a_time(b, uv, wi, wo), want, rtol=1e-4, atol=1e-7)
    finally:
        mb.set_variant(first)
    assert mi.variant() == first


def test_to_uv_applies_its_full_2d_affine_part(textured_btf):
    """``to_uv`` with rotation, anisotropic scale and translation: the lookup at uv is the
    untransformed lookup at (M uv + t), every coefficient of the 2-D part used."""
    T = mi.ScalarTransform4f().translate([0.3, -0.2, 0.0]) @ mi.ScalarTransform4f().rotate([0, 0, 1], 30.0) \
        @ mi.ScalarTransform4f().scale([2.0, 3.0, 1.0])
    M = np.array(T.matrix, dtype=np.float64).reshape(4, 4)
    assert abs(M[0, 1]) > 0.5 and abs(M[1, 0]) > 0.5 and M[0, 3] != 0 and M[1, 3] != 0
    moved = mi.load_dict({"type": "btf", "filename": str(textured_btf), "to_uv": T})
    plain = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(18)
    n = 300
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 70), _random_dirs(rng, n, 70)
    uv2 = uv @ M[:2, :2].T + M[:2, 3]
    got, want = _eval(moved, uv, wi, wo), _eval(plain, uv2, wi, wo)
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-6)
    assert np.abs(_eval(plain, uv, wi, wo) - want).max() > 10 * np.abs(got - want).max()


def test_lookup_mirrors_y_where_the_shading_frame_t_follows_dp_dv(textured_btf):
    """Where Mitsuba's shading ``t`` points along +dp/dv (the BTF's y runs toward -v), the
    lookup mirrors both directions' y: the value is the unmirrored lookup of (x, -y, z).  A cosine
    rounded past 1 is clipped, not a NaN."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(19)
    n = 200
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 70), _random_dirs(rng, n, 70)

    def value(wi, wo, along):
        si = _si(n, uv, wi)
        t = si.sh_frame.t
        si.dp_dv = mi.Vector3f(t.x * along, t.y * along, t.z * along)  # unit: dot(t, dp_dv) = ±1
        v = b.eval(mi.BSDFContext(), si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))
        return np.stack([v.x.numpy(), v.y.numpy(), v.z.numpy()], -1)
    mirror = np.array([1.0, -1.0, 1.0])
    flipped = value(wi, wo, 1.0)
    np.testing.assert_allclose(flipped, value(wi * mirror, wo * mirror, -1.0), rtol=1e-5, atol=1e-8)
    assert np.abs(flipped - value(wi, wo, -1.0)).max() > 1e-3  # the mirror changes the value
    up = np.tile([[0.0, 0.0, 1.0 + 1e-6]], (n, 1))
    assert np.all(np.isfinite(value(up, up, -1.0)))


def test_scene_xml_and_variant_switch(textured_btf, tmp_path):
    code = f"""
import mitsuba_btf, mitsuba as mi, numpy as np, drjit as dr
xml = '''<scene version="3.0.0"><bsdf type="btf" id="m"><string name="filename" value="{textured_btf}"/>
<transform name="to_uv"><scale x="2" y="2"/></transform></bsdf></scene>'''
for v in ('scalar_rgb', '{mi.variant()}'):
    mitsuba_btf.set_variant(v)
    s = mi.load_string(xml)
    b = mi.load_dict({{'type': 'btf', 'filename': '{textured_btf}'}})
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.uv = mi.Point2f(0.3, 0.6)
    si.wi = mi.Vector3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    val = b.eval(mi.BSDFContext(), si, mi.Vector3f(0.3, 0.2, 0.933))
    print(v, np.array(val).ravel()[:3].tolist())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stdout.splitlines() if l.startswith(("scalar", "llvm", "cuda"))]
    assert len(lines) == 2
    vals = [np.array(eval(l.split(" ", 1)[1])) for l in lines]
    assert np.allclose(vals[0], vals[1], rtol=1e-3, atol=1e-6)  # scalar and vectorized kernels agree


def test_does_not_touch_global_flags(textured_btf):
    flags = lambda: {f: dr.flag(f) for f in dr.JitFlag.__members__.values()}  # noqa: E731
    before = flags()
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    _eval(b, np.array([[0.5, 0.5]]), np.array([[0, 0, 1.0]]), np.array([[0, 0.6, 0.8]]))
    assert flags() == before


def test_btf_frame_follows_uv_on_any_mesh(textured_btf):
    # Mitsuba's rectangle has v growing with +y (shading frame t = +dp/dv), the height-field mesh
    # has v growing with -y.  The texture then appears mirrored in y, and so must the lighting:
    # the rectangle lit from azimuth -phi renders the mirror image of the mesh lit from +phi.
    from mitsuba_btf.render import HeightFieldRenderer
    n = 24
    bsdf = {"type": "btf", "filename": str(textured_btf), "interpolation": "nearest", "filter": "nearest"}
    r = HeightFieldRenderer(np.zeros((n, n)), bsdf=bsdf, spp=4, max_depth=2, border=2)
    a = r.render((20, 30, 50, 60))
    scene = mi.load_dict({
        "type": "scene",
        "rect": {"type": "rectangle", "bsdf": bsdf,
                 "to_world": mi.ScalarTransform4f().translate([n / 2, n / 2, 0]).scale([n / 2, n / 2, 1])},
        "light": {"type": "directional", "direction": (-angles_to_vector(50, -60)).tolist(), "irradiance": 1.0},
        "integrator": {"type": "path", "max_depth": 2},
        "sensor": {"type": "orthographic", "near_clip": 1e-4, "far_clip": 1e7,
                   "to_world": r._sensor_to_world(20, -30, "surface"),
                   "film": {"type": "hdrfilm", "width": n, "height": n, "pixel_format": "rgb", "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}}})
    b = np.array(mi.render(scene))[..., :3]
    assert np.allclose(b, np.flipud(a), rtol=1e-4, atol=1e-6), np.abs(b - np.flipud(a)).max()


def test_stochastic_filtering_converges_to_deterministic(textured_btf):
    det = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    sto = mi.load_dict({"type": "btf", "filename": str(textured_btf), "stochastic": True})
    rng = np.random.default_rng(11)
    q, k = 12, 4000
    uv = rng.uniform(0, 1, (q, 2))
    wi, wo = _random_dirs(rng, q, 70), _random_dirs(rng, q, 70)
    ref = _eval(det, uv, wi, wo)
    # Perturbations far below a texel (1e-3 texel) change the hash, hardly the filter weights,
    # and span enough distinct floats for independent samples.
    uvs = np.repeat(uv, k, 0) + rng.uniform(-2e-5, 2e-5, (q * k, 2))
    v = _eval(sto, uvs, np.repeat(wi, k, 0), np.repeat(wo, k, 0)).reshape(q, k, 3)
    mean, sem = v.mean(1), v.std(1) / np.sqrt(k)
    assert np.all(np.abs(mean - ref) <= 4 * sem + 2e-3 * ref + 1e-6), np.abs(mean - ref).max()
    assert np.all(np.isfinite(v)) and (v.std(1) > 0).any()  # it is random per query
    again = _eval(sto, uvs[:50], np.repeat(wi, k, 0)[:50], np.repeat(wo, k, 0)[:50])
    assert np.array_equal(again, v.reshape(-1, 3)[:50])     # and deterministic per call


def test_mono_variant(textured_btf, tmp_path):
    """A mono variant returns the luminance (Rec. 709 weights) of the rgb value of the same query;
    in process, so that coverage and mutation tools see the mono code run."""
    if "llvm_ad_mono" not in mi.variants():
        pytest.skip("llvm_ad_mono is not built in this Mitsuba")
    first = mi.variant()
    rng = np.random.default_rng(20)
    n = 50
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 75), _random_dirs(rng, n, 75)
    rgb = _eval(mi.load_dict({"type": "btf", "filename": str(textured_btf)}), uv, wi, wo)
    rec709 = np.array([0.212671, 0.715160, 0.072169])
    # The same BTF in one channel (its luminance): rgb variants give it in all three, mono as it is.
    src = BTF.open(textured_btf)
    gray_path = tmp_path / "gray.btf"
    gray = BTF.create(gray_path, src.settings, src.shape[:2], dict(src.meta), pixel_type="float")
    for k in range(len(src)):
        gray.write(k, (src.image_at(k) @ rec709).astype(np.float32))
    grey_rgb = _eval(mi.load_dict({"type": "btf", "filename": str(gray_path)}), uv, wi, wo)
    mono = {}
    try:
        mb.set_variant("llvm_ad_mono")
        for name, path in (("rgb", textured_btf), ("gray", gray_path)):
            b = mi.load_dict({"type": "btf", "filename": str(path)})
            v = b.eval(mi.BSDFContext(), _si(n, uv, wi), mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))
            mono[name] = np.array(v).ravel()
    finally:
        mb.set_variant(first)
    assert mi.variant() == first
    lum = rgb @ rec709
    np.testing.assert_allclose(mono["rgb"], lum, rtol=1e-4, atol=1e-7)
    assert np.std(rgb[:, 0] - rgb[:, 1]) > 1e-3  # the channels differ: the weights matter
    # (The gray BTF is stored from the decoded half floats: they agree to the half's 2^-11.)
    np.testing.assert_allclose(grey_rgb, np.repeat(lum[:, None], 3, axis=1), rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(mono["gray"], grey_rgb[:, 0], rtol=1e-5, atol=1e-8)


# -- no swirl: the texture stays where the uv puts it -------------------------------------------
def _reduced_settings():
    """An isotropic-only BTF's settings: light azimuth 0, view azimuths over a half circle."""
    return np.array([[tv, pv, tl, 0.0] for tv in (10, 30, 50, 70) for pv in range(0, 181, 45)
                     for tl in (10, 30, 50, 70)], float)


def _product_btf(path, settings, texture, isotropic=True):
    """A BTF whose image k is ``texture * c_k`` (c_k a smooth function of the setting)."""
    s = np.asarray(settings, float)
    b = BTF.create(path, s, texture.shape, {"isotropic": isotropic}, pixel_type="float")
    for k, (tv, pv, tl, pl) in enumerate(s):
        c = 0.2 + 0.1 * np.cos(np.radians(tl)) + 0.02 * np.cos(np.radians(pv - pl)) + 0.01 * tv / 90
        b.write(k, (texture * c).astype(np.float32))
    return path


@pytest.mark.parametrize("settings", ["grid", "reduced"])
def test_isotropic_btf_texture_does_not_swirl(tmp_path, settings):
    """Texel (r, c) of every stored image is read at uv of texel (r, c), whatever the light azimuth.

    With the texture rotated by the query's light azimuth (Eq. 7 on the texels) a
    curved surface's changing local azimuth makes the pattern swirl; the plugin's
    defaults must never do that, for BTFs that cover the azimuths and for reduced ones."""
    rng = np.random.default_rng(4)
    H, W = 12, 16
    tex = rng.uniform(0.2, 1.0, (H, W, 3)).astype(np.float32)
    st = regular_grid(2, 4) if settings == "grid" else _reduced_settings()
    textured = _product_btf(tmp_path / "tex.btf", st, tex)
    flat = _product_btf(tmp_path / "flat.btf", st, np.ones_like(tex))
    r, c = rng.integers(0, H, 400), rng.integers(0, W, 400)
    uv = np.stack([(c + 0.5) / W, (r + 0.5) / H], 1)
    wi, wo = _random_dirs(rng, 400, 80), _random_dirs(rng, 400, 80)
    a = _eval(mi.load_dict({"type": "btf", "filename": str(textured), "filter": "nearest"}), uv, wi, wo)
    b = _eval(mi.load_dict({"type": "btf", "filename": str(flat), "filter": "nearest"}), uv, wi, wo)
    ok = b[:, 0] > 1e-4
    assert ok.mean() > 0.9
    np.testing.assert_allclose(a[ok] / b[ok], tex[r[ok], c[ok]], rtol=2e-3, atol=2e-4)
    # The check has power: the opt-in texel rotation (where Eq. 7 is on) moves texels.
    if settings == "reduced":
        rot = _eval(mi.load_dict({"type": "btf", "filename": str(textured), "filter": "nearest",
                                  "rotate_texels": True}), uv, wi, wo)
        assert np.mean(np.abs(rot[ok] / b[ok] - tex[r[ok], c[ok]]).max(1) > 0.05) > 0.3


def test_isotropic_btf_covering_azimuths_renders_as_without_rotation(tmp_path):
    """On a cylinder (local light azimuth changes along it), an ``isotropic``-marked BTF that covers
    the azimuths renders within noise of the same BTF looked up with ``isotropic=false``."""
    rng = np.random.default_rng(5)
    tex = rng.uniform(0.2, 1.0, (16, 16, 3)).astype(np.float32)
    p = _product_btf(tmp_path / "tex.btf", regular_grid(3, 6), tex)

    def cylinder(extra):
        bsdf = {"type": "btf", "filename": str(p), "to_uv": mi.ScalarTransform4f().scale([4, 2, 1]),
                "interpolation": "eq8", **extra}
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "direct"},
            "shape": {"type": "cylinder", "radius": 0.8, "p0": [0, 0, -1], "p1": [0, 0, 1], "bsdf": bsdf},
            "light": {"type": "point", "position": [3.0, -4.0, 1.0], "intensity": 40.0},
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, -5, 0.5], target=[0, 0, 0], up=[0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 64, "height": 48, "pixel_format": "rgb"},
                       "sampler": {"type": "independent", "sample_count": 16}}})

    a, b, b2 = (np.array(mi.render(cylinder(x), seed=s)) for x, s in
                (({}, 1), ({"isotropic": False}, 1), ({"isotropic": False}, 2)))
    noise = np.abs(b - b2).mean()
    assert np.abs(a - b).mean() <= 1.5 * noise + 1e-6
    swirl = np.array(mi.render(cylinder({"isotropic": True, "rotate_texels": True}), seed=1))
    assert np.abs(swirl - b).mean() > 3 * noise  # a swirling lookup is far outside the noise


@pytest.mark.skipif(not vectorized, reason="lane masks need a vectorized variant")
@pytest.mark.parametrize("props", [{}, {"stochastic": True}, {"interpolation": "nearest"},
                                   {"interpolation": "quadrilinear"}])
def test_eval_honours_its_lane_mask(textured_btf, props):
    """Lanes outside ``active`` are zero and skip the lookup's search; the others are unchanged."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf), **props})
    rng = np.random.default_rng(5)
    n = 400
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 80), _random_dirs(rng, n, 80)
    keep = rng.random(n) < 0.5
    ctx = mi.BSDFContext()
    wo_ = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
    full = b.eval(ctx, _si(n, uv, wi), wo_)
    part = b.eval(ctx, _si(n, uv, wi), wo_, mi.Bool(keep))
    full = np.stack([full.x.numpy(), full.y.numpy(), full.z.numpy()], -1)
    part = np.stack([part.x.numpy(), part.y.numpy(), part.z.numpy()], -1)
    assert np.mean(full[keep].max(1) > 0) > 0.75  # lit texels (some are in cast shadow): the comparison is not of zeros
    assert np.array_equal(part[keep], full[keep])
    assert np.all(part[~keep] == 0)


def _eq7_texel(r, c, n, pv_q, pl_q, pl_j, refl_j):
    """Texel of a stored image that Eq. 7 reads for query texel (r, c), written from the definition.

    An isotropic material seen with its light at azimuth φl is the canonical (light at 0)
    material rotated by φl about the normal, and mirrored where the view lies at a negative
    azimuth from the light: image(p) = canon(M R(-φl) p).  So the query's texel p is read from
    canon at M_q R(-φl_q) p, and canon at p_c from stored image j at R(φl_j) M_j p_c.
    Square ``n`` × ``n`` images, texel centres, azimuths in multiples of 90°: exact texels.
    """
    def rot(x, y, deg):
        a = np.radians(deg)
        return np.cos(a) * x - np.sin(a) * y, np.sin(a) * x + np.cos(a) * y
    x, y = c + 0.5 - n / 2, n / 2 - (r + 0.5)  # centred, x right, y up
    x, y = rot(x, y, -pl_q)
    rel = (pv_q - pl_q + 180.0) % 360.0 - 180.0
    y = np.where(rel < 0, -y, y)
    y = np.where(refl_j, -y, y)
    x, y = rot(x, y, pl_j)
    col = np.rint(x + n / 2 - 0.5).astype(int) % n
    row = np.rint(n / 2 - 0.5 - y).astype(int) % n
    return row, col


def _eq7random_settings(rng, n, k):
    """``k`` queries at texel centres of an ``n`` × ``n`` image, light azimuths in multiples of 90°,
    the view on either side of the light: ``(r, c, pl, pv, wi, wo)``."""
    r, c = rng.integers(0, n, k), rng.integers(0, n, k)
    pl = rng.choice([0.0, 90.0, 180.0, 270.0], k)
    pv = pl + rng.choice([-1, 1], k) * rng.uniform(20, 160, k)
    tv, tl = rng.uniform(5, 75, k), rng.uniform(5, 75, k)
    return r, c, pl, pv, angles_to_vector(tv, pv), angles_to_vector(tl, pl)


def _texture_ratio(textured, flat, opts, uv, wi, wo):
    """The textured BTF's values over the flat one's (same settings and lookup): the texel read."""
    a = _eval(mi.load_dict({"type": "btf", "filename": str(textured), **opts}), uv, wi, wo)
    b = _eval(mi.load_dict({"type": "btf", "filename": str(flat), **opts}), uv, wi, wo)
    assert np.all(b[:, 0] > 1e-4)
    return a / b


@pytest.mark.parametrize("props", [{}, {"stochastic": True}], ids=["eq8", "stochastic"])
def test_rotate_texels_reads_where_eq7_puts_the_query(tmp_path, props):
    """``rotate_texels`` on a reduced, isotropic BTF: every query's texel comes from the stored
    images at the place Eq. 7's rotation and reflection put it (an independent reference, on
    stored images that are themselves rotated and reflected: light azimuth 90°, views at
    negative azimuths from it)."""
    rng = np.random.default_rng(8)
    n = 16
    tex = rng.uniform(0.2, 1.0, (n, n, 3)).astype(np.float32)
    st = np.array([[tv, 90.0 - d, tl, 90.0] for tv in (10, 30, 50, 70) for d in (30, 60, 90, 120, 150)
                   for tl in (10, 30, 50, 70)], float)
    textured = _product_btf(tmp_path / "tex.btf", st, tex)
    flat = _product_btf(tmp_path / "flat.btf", st, np.ones_like(tex))
    k = 600
    r, c, pl_q, pv_q, wi, wo = _eq7random_settings(rng, n, k)
    # Whole-tile offsets: the texture repeats, so they change no texel (and exercise the wrapping).
    uv = np.stack([(c + 0.5) / n, (r + 0.5) / n], 1) + rng.integers(-3, 4, (k, 2))
    got = _texture_ratio(textured, flat, {"filter": "nearest", "rotate_texels": True, **props}, uv, wi, wo)
    row, col = _eq7_texel(r, c, n, pv_q, pl_q, 90.0, True)
    np.testing.assert_allclose(got, tex[row, col], rtol=2e-3, atol=2e-4)


def _eq7_point(u, v, n, pv_q, pl_q, pl_j, refl_j):
    """Continuous texel coordinates ``(row, col)`` (texel centres at integers) of a stored image that
    Eq. 7 reads for the query at ``(u, v)``: :func:`_eq7_texel`'s definition at any point and angle."""
    def rot(x, y, deg):
        a = np.radians(deg)
        return np.cos(a) * x - np.sin(a) * y, np.sin(a) * x + np.cos(a) * y
    x, y = (u - 0.5) * n, (0.5 - v) * n  # about the image centre, x right, y up, texel units
    x, y = rot(x, y, -pl_q)
    rel = (pv_q - pl_q + 180.0) % 360.0 - 180.0
    y = np.where(rel < 0, -y, y)
    y = np.where(refl_j, -y, y)
    x, y = rot(x, y, pl_j)
    return n / 2 - 0.5 - y, x + n / 2 - 0.5


def _bilinear_wrap(tex, row, col):
    """``tex`` ``(n, n, C)`` bilinearly interpolated at continuous texel coordinates, periodic."""
    n = tex.shape[0]
    r0, c0 = np.floor(row).astype(int), np.floor(col).astype(int)
    fr, fc = (row - r0)[:, None], (col - c0)[:, None]
    t = lambda r, c: tex[r % n, c % n]  # noqa: E731
    return ((1 - fr) * ((1 - fc) * t(r0, c0) + fc * t(r0, c0 + 1))
            + fr * ((1 - fc) * t(r0 + 1, c0) + fc * t(r0 + 1, c0 + 1)))


@pytest.mark.parametrize("props", [{}, {"stochastic": True}], ids=["eq8", "stochastic"])
def test_rotate_texels_at_any_angle_between_texels(tmp_path, props):
    """As above at any light azimuth and any uv, with the bilinear filter: the texel rotation is about
    the image centre (a centre one tile off turns the pattern about another point), on a smooth
    texture, against the definition and a bilinear interpolation written here."""
    rng = np.random.default_rng(19)
    n = 16
    yy, xx = np.mgrid[0:n, 0:n] * (2 * np.pi / n)
    tex = np.stack([0.6 + 0.3 * np.sin(xx) * np.cos(2 * yy), 0.6 + 0.3 * np.cos(xx + yy),
                    0.6 + 0.2 * np.sin(2 * xx - yy)], -1).astype(np.float32)
    st = np.array([[tv, 90.0 - d, tl, 90.0] for tv in (10, 30, 50, 70) for d in (30, 60, 90, 120, 150)
                   for tl in (10, 30, 50, 70)], float)
    textured = _product_btf(tmp_path / "tex.btf", st, tex)
    flat = _product_btf(tmp_path / "flat.btf", st, np.ones_like(tex))
    k = 500
    pl = rng.uniform(0, 360, k)
    pv = pl + rng.choice([-1, 1], k) * rng.uniform(20, 160, k)
    tv, tl = rng.uniform(5, 75, k), rng.uniform(5, 75, k)
    uv = rng.uniform(-1, 2, (k, 2))
    got = _texture_ratio(textured, flat, {"rotate_texels": True, **props}, uv,
                         angles_to_vector(tv, pv), angles_to_vector(tl, pl))
    row, col = _eq7_point(uv[:, 0], uv[:, 1], n, pv, pl, 90.0, True)
    want = _bilinear_wrap(tex.astype(np.float64), row, col)
    if props:  # one texel of the four, picked with the bilinear weights: its own texel bounds
        lo = np.minimum.reduce([_bilinear_wrap(tex, np.floor(row) + a, np.floor(col) + b) for a in (0, 1) for b in (0, 1)])
        hi = np.maximum.reduce([_bilinear_wrap(tex, np.floor(row) + a, np.floor(col) + b) for a in (0, 1) for b in (0, 1)])
        assert np.all((got >= lo - 2e-3) & (got <= hi + 2e-3))
    else:
        np.testing.assert_allclose(got, want, rtol=2e-3, atol=2e-4)


def test_stochastic_rotate_texels_converges_to_deterministic(tmp_path):
    """With stored images of different rotations and reflections, the stochastic pick carries the
    picked image's own transform: its mean over queries a hash apart is the Eq. 8 blend."""
    rng = np.random.default_rng(9)
    n = 16
    tex = rng.uniform(0.2, 1.0, (n, n, 3)).astype(np.float32)
    st = np.array([[tv, pl + sgn * d, tl, pl] for tv in (20, 50) for d in (40, 90, 140) for tl in (20, 50)
                   for pl, sgn in ((0.0, 1), (90.0, -1), (200.0, 1))], float)
    p = _product_btf(tmp_path / "tex.btf", st, tex)
    opts = {"filter": "nearest", "rotate_texels": True}
    det = mi.load_dict({"type": "btf", "filename": str(p), **opts})
    sto = mi.load_dict({"type": "btf", "filename": str(p), "stochastic": True, **opts})
    q, k = 10, 3000
    uv = (rng.integers(0, n, (q, 2)) + 0.5) / n
    wi, wo = _random_dirs(rng, q, 60), _random_dirs(rng, q, 60)
    ref = _eval(det, uv, wi, wo)
    uvs = np.repeat(uv, k, 0) + rng.uniform(-1e-4, 1e-4, (q * k, 2))  # the same texel, another hash
    v = _eval(sto, uvs, np.repeat(wi, k, 0), np.repeat(wo, k, 0)).reshape(q, k, 3)
    mean, sem = v.mean(1), v.std(1) / np.sqrt(k)
    assert (v.std(1) > 0).any()  # the picks differ: images of different transforms are blended
    assert np.all(np.abs(mean - ref) <= 4 * sem + 1e-3 * ref + 1e-6), np.abs(mean - ref).max()


def test_sample_fields_and_the_lanes_it_must_not_sample(textured_btf):
    """``sample()``: a diffuse reflection of component 0 with η = 1; below the horizon, at a grazing
    view (cos = 0) and on inactive lanes its weight and pdf are 0."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(12)
    n = 400
    wi = _random_dirs(rng, n, 80)
    wi[:100, 2] *= -1                                              # below the surface
    wi[100:150] = np.column_stack([np.cos(np.linspace(0, 6, 50)), np.sin(np.linspace(0, 6, 50)), np.zeros(50)])
    active = np.ones(n, bool)
    active[150:200] = False
    uv = rng.uniform(0, 1, (n, 2))
    bs, weight = b.sample(mi.BSDFContext(), _si(n, uv, wi), mi.Float(rng.uniform(0, 1, n)),
                          mi.Point2f(*rng.uniform(0.05, 0.95, (2, n))), mi.Bool(active))
    w = np.stack([weight.x.numpy(), weight.y.numpy(), weight.z.numpy()], -1)
    pdf = bs.pdf.numpy()
    off = np.arange(n) < 200
    assert np.all(w[off] == 0) and np.all(pdf[off] == 0)
    assert np.all(pdf[~off] > 0) and np.all(w[~off] > 0)
    assert np.all(bs.eta.numpy() == 1.0) and np.all(bs.sampled_component.numpy() == 0)  # (may be one scalar)
    assert np.all(bs.sampled_type.numpy() == int(mi.BSDFFlags.DiffuseReflection))


def test_pdf_and_eval_pdf_zero_where_the_view_grazes_and_on_inactive_lanes(textured_btf):
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    rng = np.random.default_rng(13)
    n = 300
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 80), _random_dirs(rng, n, 80)
    wi[:50, 2] = 0.0
    wi[:50, :2] /= np.linalg.norm(wi[:50, :2], axis=1, keepdims=True)
    active = rng.random(n) < 0.7
    ctx = mi.BSDFContext()
    wo_ = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
    pdf = b.pdf(ctx, _si(n, uv, wi), wo_).numpy()
    assert np.all(pdf[:50] == 0) and np.all(pdf[50:] > 0)
    val, pdf2 = b.eval_pdf(ctx, _si(n, uv, wi), wo_, mi.Bool(active))
    val = np.stack([val.x.numpy(), val.y.numpy(), val.z.numpy()], -1)
    pdf2 = pdf2.numpy()
    assert np.all(val[~active] == 0) and np.all(pdf2[~active] == 0)
    np.testing.assert_allclose(val[active], _eval(b, uv, wi, wo)[active], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(pdf2[active], pdf[active], rtol=1e-6)


def test_gamma_is_traversed_and_drives_the_eq8_weights(textured_btf):
    """``mi.traverse`` exposes Eq. 8's γ with the plugin's value; raising it through the parameters
    (no reload) turns the blend into the nearest stored image's."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf), "gamma": 5.0, "interpolation": "eq8"})
    params = mi.traverse(b)
    assert "gamma" in params and float(np.ravel(params["gamma"])[0]) == pytest.approx(5.0)
    rng = np.random.default_rng(14)
    n = 300
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), _random_dirs(rng, n, 70), _random_dirs(rng, n, 70)
    blend = _eval(b, uv, wi, wo)
    near = _eval(mi.load_dict({"type": "btf", "filename": str(textured_btf), "interpolation": "nearest"}),
                 uv, wi, wo)
    params["gamma"] = 1e4
    params.update()
    sharp = _eval(b, uv, wi, wo)
    assert np.abs(blend - near).max() > 1e-3  # γ = 5 blends
    # Queries equally far from two stored settings blend them at any γ (nearest keeps one): a few.
    same = np.isclose(sharp, near, rtol=1e-4, atol=1e-7).all(1)
    assert same.mean() >= 0.98, same.mean()
    assert np.abs(sharp - near).mean() < 0.05 * np.abs(blend - near).mean()


def test_lookup_describes_its_table_and_quadrilinear_needs_a_grid(tmp_path):
    """What ``to_string`` and the benchmarks print names the table each kind of set gets, and
    quadrilinear interpolation refuses a set that is not a full regular grid, saying so."""
    from mitsuba_btf.directions import curet_conditions
    rng = np.random.default_rng(15)
    grid, curet, reduced = tmp_path / "grid.btf", tmp_path / "curet.btf", tmp_path / "reduced.btf"
    _const_btf(grid, regular_grid(2, 4), rng)
    _const_btf(curet, curet_conditions(), rng)
    _const_btf(reduced, _reduced_settings(), rng)

    def describe(p, **props):
        return mi.load_dict({"type": "btf", "filename": str(p), **props}).lookup.describe()
    assert "table=product" in describe(grid, interpolation="eq8")
    # The default on a full regular grid is quadrilinear, on any other set eq8.
    assert describe(grid) == "quadrilinear" and "table=exact 4-D" in describe(curet, interpolation="auto")
    assert "table=exact 4-D" in describe(curet)
    assert "table=approximate 4-D" in describe(curet, exact=False)
    assert "3-D" in describe(reduced, isotropic=True) and "isotropic=True" in describe(reduced, isotropic=True)
    with pytest.raises(Exception, match=r"ValueError: btf: quadrilinear interpolation needs a BTF on a full regular grid\s*$"):
        mi.load_dict({"type": "btf", "filename": str(curet), "interpolation": "quadrilinear"})


def test_table_resolution_options_reach_the_tables(tmp_path):
    """``table_theta`` / ``table_phi`` set the cells: a product set's two tables at four times
    them, a 4-D table at them (and ``exact`` is passed on)."""
    from mitsuba_btf.directions import curet_conditions
    rng = np.random.default_rng(17)
    grid, curet = tmp_path / "grid.btf", tmp_path / "curet.btf"
    _const_btf(grid, regular_grid(2, 4), rng)
    _const_btf(curet, curet_conditions(), rng)

    def lookup(p, **props):
        return mi.load_dict({"type": "btf", "filename": str(p), **props}).lookup
    t = lookup(grid, table_theta=3, table_phi=5, interpolation="eq8").table
    assert tuple(t.views.n) == (12, 20) and tuple(t.lights.n) == (12, 20)
    t = lookup(curet, table_theta=3, table_phi=5, exact=False).table.table
    assert tuple(t.n) == (3, 5, 3, 5) and not t.exact
    # By default 12 × 24 cells per hemisphere (a product set's tables at four times that).
    t = lookup(grid, interpolation="eq8").table
    assert tuple(t.views.n) == (48, 96) and tuple(t.lights.n) == (48, 96)
    assert tuple(lookup(curet, exact=False).table.table.n) == (12, 24, 12, 24)


def test_plugin_refusals_sizes_and_defaults(tmp_path):
    """The plugin's refusals name the parameter; its sizes are the BTF's; a BTF whose header does
    not say ``isotropic`` is not treated as one; a view or light exactly at the horizon gives 0."""
    rng = np.random.default_rng(22)
    S = _reduced_settings()
    path = tmp_path / "plain.btf"
    btf = BTF.create(path, S, (3, 5, 3), {}, pixel_type="float")  # no "isotropic" in the header
    for i in range(len(S)):
        btf.write(i, rng.uniform(0.2, 1.0, (3, 5, 3)).astype(np.float32))
    # The loader wraps the plugin's traceback; the error's own line ends it, word for word.
    with pytest.raises(Exception, match=r"ValueError: btf: the 'filename' parameter is required\s*$"):
        mi.load_dict({"type": "btf"})
    with pytest.raises(Exception, match=r"ValueError: btf: interpolation must be auto, eq8, nearest, quadrilinear, got 'cubic'\s*$"):
        mi.load_dict({"type": "btf", "filename": str(path), "interpolation": "cubic"})
    with pytest.raises(Exception, match=r"ValueError: btf: filter must be bilinear or nearest, got 'box'\s*$"):
        mi.load_dict({"type": "btf", "filename": str(path), "filter": "box"})
    b = mi.load_dict({"type": "btf", "filename": str(path)})
    assert (b.N, b.Ht, b.Wt, b.C) == (len(S), 3, 5, 3)
    assert b.texel_bytes == len(S) * 3 * 5 * 3 * 2  # half floats
    assert b.lookup.N == len(S) and "isotropic=False" in b.lookup.describe()
    flat = np.array([[1.0, 0.0, 0.0]])
    up = np.array([[0.0, 0.0, 1.0]])
    for wi, wo in ((flat, up), (up, flat)):
        assert np.all(_eval(b, np.array([[0.5, 0.5]]), wi, wo) == 0.0)
    assert np.all(_eval(b, np.array([[0.5, 0.5]]), up, up) > 0.0)


def test_tables_and_brute_force_agree_in_order_with_ties_to_the_lower_index():
    """Not just the M nearest as sets: in order, nearest first, and a tie (here every setting
    stored twice) to the lower index, on a 4-D table, a 3-D (Eq. 7) table with β ≠ 1 and a
    product table."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import brute_force_neighbours, build_neighbour_table, table_neighbours
    rng = np.random.default_rng(16)
    Q = random_settings(rng, 400)
    # exact=True: the doubled set is past the size where an exact table is the default.
    for S, kw in ((curet_conditions(), {"exact": True}), (_reduced_settings(), {"isotropic": True, "beta": 2.0}),
                  (regular_grid(2, 4), {})):
        n = len(S)
        S2 = np.concatenate([S, S])
        bf = brute_force_neighbours(S2, Q, 4, **{k: v for k, v in kw.items() if k != "exact"})
        assert np.all(bf[:, 0] < n) and np.all(bf[:, 1] == bf[:, 0] + n), kw   # the tie's lower index first
        assert np.all(bf[:, 2] < n) and np.all(bf[:, 3] == bf[:, 2] + n), kw
        got = table_neighbours(build_neighbour_table(S2, m=4, **kw), Q)
        assert np.array_equal(got, bf), (kw, np.mean(np.all(got == bf, axis=1)))
    # β reaches the Eq. 7 search: with β = 2 some queries get other neighbours than with β = 1.
    S = _reduced_settings()
    assert not np.array_equal(brute_force_neighbours(S, Q, 4, 2.0, True), brute_force_neighbours(S, Q, 4, 1.0, True))


def test_reduced_isotropic_btf_blends_its_eq7_nearest(tmp_path):
    """A reduced, isotropic BTF (one light azimuth) is looked up by Eq. 7: at random queries its
    value is the brute-force Eq. 8 blend over Eq. 7's M nearest (``eq8_weights(isotropic=True)``),
    with β and γ as given; the Eq. 6 blend of the same images is far from it."""
    rng = np.random.default_rng(17)
    S = _reduced_settings()
    c = rng.uniform(0.2, 1.0, len(S))
    btf = BTF.create(tmp_path / "iso.btf", S, (2, 2, 1), {"isotropic": True}, pixel_type="float")
    for i, s in enumerate(S):
        btf.write(i, np.full((2, 2, 1), c[i] * np.cos(np.radians(s[2])), np.float32))
    n = 400
    Q = random_settings(rng, n)
    uv, wi, wo = rng.uniform(0, 1, (n, 2)), angles_to_vector(Q[:, 0], Q[:, 1]), angles_to_vector(Q[:, 2], Q[:, 3])
    b = mi.load_dict({"type": "btf", "filename": str(tmp_path / "iso.btf"), "beta": 2.0, "gamma": 5.0})
    assert "isotropic=True" in b.to_string()
    v = _eval(b, uv, wi, wo)[:, 0] / np.cos(np.radians(Q[:, 2]))
    idx, w, _ = eq8_weights(Q, S, m=4, beta=2.0, gamma=5.0, isotropic=True)
    ok = np.isclose(v, (w * c[idx]).sum(1), rtol=2e-3)
    assert ok.mean() >= 0.99, ok.mean()  # (Eq. 7 ties of rotated copies may go either way in float32)
    idx6, w6, _ = eq8_weights(Q, S, m=4, beta=2.0, gamma=5.0)
    assert np.mean(np.isclose(v, (w6 * c[idx6]).sum(1), rtol=2e-3)) < 0.5


def test_rotate_texels_reads_each_nearest_image_in_its_own_frame(tmp_path):
    """As above, with stored images of four rotations (light azimuths 0, 90, 180, 270°), reflected
    or not, looked up one at a time (``nearest``): each query's texel comes from its Eq. 7 nearest
    image (brute force) at the place that image's own rotation and reflection put it."""
    rng = np.random.default_rng(18)
    n = 16
    tex = rng.uniform(0.2, 1.0, (n, n, 3)).astype(np.float32)
    # Each rotation gets its own relative view azimuths, so that no two images tie under Eq. 7.
    st = np.array([[tv, pl + sgn * (d + 12 * g), tl, pl] for tv in (15, 45, 70) for d in (30, 90, 150)
                   for tl in (20, 50) for g, (pl, sgn) in enumerate(((0.0, 1), (90.0, -1), (180.0, 1), (270.0, -1)))],
                  float)
    textured = _product_btf(tmp_path / "tex.btf", st, tex)
    flat = _product_btf(tmp_path / "flat.btf", st, np.ones_like(tex))
    k = 600
    r, c, pl_q, pv_q, wi, wo = _eq7random_settings(rng, n, k)
    uv = np.stack([(c + 0.5) / n, (r + 0.5) / n], 1)
    # isotropic=true: these settings cover the azimuths, so Eq. 7 is not the default for them.
    opts = {"filter": "nearest", "interpolation": "nearest", "rotate_texels": True, "isotropic": True}
    got = _texture_ratio(textured, flat, opts, uv, wi, wo)
    from mitsuba_btf.plugin.candidates import brute_force_neighbours
    q = np.column_stack([np.degrees(np.arccos(wi[:, 2])), pv_q, np.degrees(np.arccos(wo[:, 2])), pl_q])
    j = brute_force_neighbours(st, q, 1, isotropic=True)[:, 0]
    refl_j = ((st[j, 1] - st[j, 3] + 180.0) % 360.0 - 180.0) < 0
    row, col = _eq7_texel(r, c, n, pv_q, pl_q, st[j, 3], refl_j)
    ok = np.isclose(got, tex[row, col], rtol=2e-3, atol=2e-4).all(1)
    assert ok.mean() >= 0.98, ok.mean()  # (a query equally near two images may read the other one)


@pytest.mark.parametrize("variant, scalar, mono, ad", [
    ("scalar_rgb", True, False, None), ("scalar_mono", True, True, None),
    ("llvm_ad_rgb", False, False, "llvm"), ("llvm_ad_mono", False, True, "llvm"),
    ("cuda_ad_rgb", False, False, "cuda"), ("cuda_ad_mono", False, True, "cuda"),
])
def test_backend_flags_follow_the_variant_name(variant, scalar, mono, ad):
    """Scalar and mono come from the variant's name, the drjit backend from its prefix (no GPU needed:
    the cuda module exists without one)."""
    from mitsuba_btf.plugin.backend import Backend
    b = Backend(variant)
    assert (b.variant, b.scalar, b.mono) == (variant, scalar, mono)
    assert b._ad is (None if ad is None else getattr(dr, ad).ad)


def test_backend_tables_and_reads_in_both_kinds_of_variant():
    """Tables keep their values and types (index tables unsigned, half tables half), reads return the
    entries asked for, opaque values and loop states their values, in the active vector variant and in
    scalar form (numpy tables, plain numbers)."""
    from mitsuba_btf.plugin.backend import Backend
    vec, sca = Backend(mi.variant()), Backend("scalar_rgb")
    ints, floats = np.array([7, 3, 9, 2], np.int32), np.arange(12, dtype=np.float32) * 0.5
    ti, tf, th = vec.array(ints, np.int32), vec.array(floats), vec.array(floats.astype(np.float16), np.float16)
    assert isinstance(ti, mi.UInt32) and isinstance(tf, mi.Float) and isinstance(th, vec._ad.Float16)
    assert isinstance(vec.array(ints.astype(np.uint32), np.uint32), mi.UInt32)
    np.testing.assert_array_equal(ti.numpy(), ints)
    np.testing.assert_array_equal(tf.numpy(), floats)
    idx = mi.UInt32([2, 0])
    np.testing.assert_array_equal(vec.gather_index(ti, idx).numpy(), [9, 7])
    assert isinstance(vec.gather_index(ti, idx), mi.UInt32)
    np.testing.assert_array_equal(vec.gather(tf, idx).numpy(), [1.0, 0.0])
    for table in (tf, th):
        got = vec.gather_vector(table, mi.UInt32([1, 3]), 3)
        assert len(got) == 3 and all(isinstance(g, mi.Float) for g in got)
        np.testing.assert_array_equal(np.stack([g.numpy() for g in got], 1), [[1.5, 2.0, 2.5], [4.5, 5.0, 5.5]])
    (one,) = vec.gather_vector(tf, mi.UInt32([5]), 1)
    np.testing.assert_array_equal(one.numpy(), [2.5])
    assert isinstance(vec.index(mi.Float(3.0)), mi.UInt32) and vec.index(mi.Float(3.0)).numpy()[0] == 3
    assert isinstance(vec.opaque(0.25), mi.Float) and vec.opaque(0.25).numpy()[0] == 0.25
    state = vec.loop_state(mi.Float([0, 0, 0]), (2, 0.5))
    assert isinstance(state[0], mi.UInt32) and isinstance(state[1], mi.Float)
    np.testing.assert_array_equal(state[0].numpy(), [2, 2, 2])
    np.testing.assert_array_equal(state[1].numpy(), [0.5, 0.5, 0.5])
    # Scalar: numpy tables, Python numbers.
    si, sf = sca.array(ints, np.int32), sca.array(floats)
    assert isinstance(si, np.ndarray) and isinstance(sf, np.ndarray) and si.flags.c_contiguous
    assert sca.gather_index(si, 2.0) == 9 and type(sca.gather_index(si, 2.0)) is int
    assert sca.gather(sf, 3) == 1.5 and type(sca.gather(sf, 3)) is float
    assert sca.gather_vector(sf, 1, 3) == (1.5, 2.0, 2.5)
    assert sca.index(3.7) == 3 and type(sca.index(3.7)) is int
    assert sca.opaque(0.25) == 0.25 and type(sca.opaque(0.25)) is float
    assert sca.loop_state(None, (2, 0.5)) == (2, 0.5)


def test_registration_skips_spectral_and_polarized_variants_and_loads_the_variant_class(monkeypatch, textured_btf):
    """``btf`` and ``clamp`` are registered for RGB and mono variants only, with factories that build
    the active variant's classes; ``btf_class`` gives the imported module's class for the variant it
    was imported under, one class per variant, the same one on every call."""
    import mitsuba_btf.plugin as P
    from mitsuba_btf.plugin import btf_bsdf, clamp
    calls = []
    monkeypatch.setattr(mi, "register_bsdf", lambda name, factory: calls.append((name, factory)))
    monkeypatch.setattr(mi, "register_integrator", lambda name, factory: calls.append((name, factory)))
    for v in ("scalar_spectral", "llvm_ad_spectral", "scalar_rgb_polarized", "scalar_spectral_polarized"):
        P._register(v)
    assert calls == []
    monkeypatch.setattr(P, "_classes", {})
    P._register(mi.variant())
    assert [c[0] for c in calls] == ["btf", "clamp"]
    props = mi.Properties("btf")
    props["filename"] = str(textured_btf)
    obj = calls[0][1](props)
    assert type(obj) is btf_bsdf.BTFBSDF and isinstance(obj, mi.BSDF)
    first = mi.variant()
    assert btf_bsdf.VARIANT == first and P.btf_class() is btf_bsdf.BTFBSDF
    assert P.clamp_class() is clamp.ClampIntegrator
    assert set(P._classes) == {(btf_bsdf.__name__, "BTFBSDF", first), (clamp.__name__, "ClampIntegrator", first)}
    try:
        mb.set_variant("scalar_rgb")
        other = P.btf_class()
        assert other is not btf_bsdf.BTFBSDF and P.btf_class() is other
        # Derived from the scalar variant's BSDF, which the class of the first variant is not.
        assert issubclass(other, mi.BSDF) and not issubclass(btf_bsdf.BTFBSDF, mi.BSDF)
        assert issubclass(P.clamp_class(), mi.SamplingIntegrator)
        assert {k[2] for k in P._classes} == {first, "scalar_rgb"}
    finally:
        mb.set_variant(first)
    assert P.btf_class() is btf_bsdf.BTFBSDF


def test_clamp_integrator_caps_each_samples_luminance_and_keeps_the_rest():
    """A bright constant sky seen directly is clamped to ``max_value`` (its colour kept); a dim one is
    the nested integrator's image exactly; a clamp without a nested integrator or with a bad value is
    refused by name."""
    def scene(radiance, integrator):
        return mi.load_dict({"type": "scene", "integrator": integrator,
                             "sky": {"type": "constant", "radiance": {"type": "rgb", "value": radiance}},
                             "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 6},
                                        "sampler": {"type": "independent", "sample_count": 4}}})
    path = {"type": "path", "max_depth": 3}
    bright = np.array(mi.render(scene([9.0, 3.0, 6.0], {"type": "clamp", "max_value": 2.0, "inner": path})))
    lum = 0.212671 * 9 + 0.715160 * 3 + 0.072169 * 6  # Mitsuba's luminance weights
    np.testing.assert_allclose(bright[..., :3], np.broadcast_to(np.array([9.0, 3.0, 6.0]) * 2.0 / lum, (6, 8, 3)),
                               rtol=1e-5)
    dim = np.array(mi.render(scene([0.5, 0.4, 0.3], {"type": "clamp", "max_value": 2.0, "inner": path}), seed=3))
    plain = np.array(mi.render(scene([0.5, 0.4, 0.3], path), seed=3))
    np.testing.assert_allclose(dim, plain, rtol=1e-6)
    with pytest.raises(Exception, match="needs exactly one nested sampling integrator"):
        scene([1, 1, 1], {"type": "clamp"})
    with pytest.raises(Exception, match="max_value must be > 0"):
        scene([1, 1, 1], {"type": "clamp", "max_value": 0.0, "inner": path})


def test_bsdf_flags_one_diffuse_front_side_spatially_varying_component(textured_btf):
    """The integrators read these flags: one component, diffuse reflection, front side only, varying
    over the surface (so that uv-dependent lookups are not cached per shape)."""
    b = mi.load_dict({"type": "btf", "filename": str(textured_btf)})
    F = mi.BSDFFlags
    want = F.DiffuseReflection | F.FrontSide | F.SpatiallyVarying
    assert b.component_count() == 1
    assert int(b.flags(0)) == int(want) and int(b.flags()) == int(want)


def test_canonicalize_reflects_negative_relative_azimuths_only():
    """Eq. 7's canonical form: light azimuth 0, view at |relative azimuth|; reflected only where the
    view lies at a negative azimuth from the light (not at 0, however small the angle on either side),
    rotation the light azimuth removed."""
    from mitsuba_btf.plugin.candidates import canonicalize
    s = np.array([[30, 0.5, 40, 0], [30, -0.5, 40, 0], [30, 0, 40, 0], [30, 200, 40, 10], [60, 95, 20, 90.25]])
    canon, rot, refl = canonicalize(s)
    np.testing.assert_allclose(canon, [[30, 0.5, 40, 0], [30, 0.5, 40, 0], [30, 0, 40, 0], [30, 170, 40, 0],
                                       [60, 4.75, 20, 0]])
    np.testing.assert_allclose(rot, [0, 0, 0, 10, 90.25])
    assert refl.tolist() == [False, True, False, True, False]
    assert canonicalize(s[0])[0].shape == (1, 4)


def test_beta_reaches_the_4d_search_and_tables():
    """β weighs the light term of the 4-D distance (Eq. 6): the brute-force search and the exact
    table agree at β = 2, and differ from β = 1."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import brute_force_neighbours, build_neighbour_table, table_neighbours
    S = curet_conditions()
    Q = random_settings(np.random.default_rng(21), 500)
    b2 = brute_force_neighbours(S, Q, 4, 2.0)
    assert not np.array_equal(b2, brute_force_neighbours(S, Q, 4, 1.0))
    assert np.array_equal(table_neighbours(build_neighbour_table(S, 4, beta=2.0, exact=True), Q), b2)


def test_neighbour_recall_is_the_share_of_queries_with_all_m_right():
    """On the approximate table: the share of queries whose M neighbours (as sets) are the true ones,
    counted here query by query."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import brute_force_neighbours, build_neighbour_table, neighbour_recall, table_neighbours
    S = curet_conditions()
    Q = random_settings(np.random.default_rng(22), 400)
    t = build_neighbour_table(S, 4, exact=False)
    got, true = table_neighbours(t, Q), brute_force_neighbours(S, Q, 4)
    share = np.mean([set(g) == set(b) for g, b in zip(got.tolist(), true.tolist())])
    assert 0.05 < share < 0.95
    assert neighbour_recall(t, S, Q) == pytest.approx(share)


def _cell_boxes(lo, hi, n):
    """Each cell's centre ``(cells, D)`` in row-major order (the last axis fastest) and half-widths ``(D,)``."""
    import itertools
    lo, hi, n = (np.asarray(v, np.float64) for v in (lo, hi, n))
    axes = [lo[d] + (np.arange(int(n[d])) + 0.5) * (hi[d] - lo[d]) / n[d] for d in range(len(n))]
    return np.array(list(itertools.product(*axes))), 0.5 * (hi - lo) / n


def _box_distances(centre, half, points, periodic, weights):
    """The smallest and largest weighted distance (radians) from each point to the box, in float64."""
    diff = np.abs(centre - points)
    diff = np.where(periodic, np.minimum(np.mod(diff, 360.0), 360.0 - np.mod(diff, 360.0)), diff)
    near = np.maximum(diff - half, 0.0)
    far = np.where(periodic, np.minimum(diff + half, 180.0), diff + half)  # a turn's half at most
    w = np.asarray(weights) * np.radians(1.0) ** 2
    return np.sqrt(near ** 2 @ w), np.sqrt(far ** 2 @ w)


# (points, lo, hi, n, periodic, weights, m): a hemisphere with one azimuth cell (every box spans the
# turn), a 2-D one of 6 x 8 cells with azimuths given in [0, 360) (with M = 4, and with M = 23, where
# a partial sort's order beyond its k-th element shows), a weighted 4-D grid, a 3-D box.
def _bound_cases():
    rng = np.random.default_rng(31)
    hemi = np.column_stack([rng.uniform(0, 90, 60), rng.uniform(0, 360, 60)])
    four = np.column_stack([rng.uniform(0, 90, 50), rng.uniform(-180, 180, 50),
                            rng.uniform(0, 90, 50), rng.uniform(-180, 180, 50)])
    three = np.column_stack([rng.uniform(0, 90, 40), rng.uniform(0, 180, 40), rng.uniform(0, 90, 40)])
    return {
        "one_azimuth_cell": (hemi, (0, -180), (90, 180), (5, 1), (False, True), (1.0, 1.0), 3),
        "hemisphere": (hemi, (0, -180), (90, 180), (6, 8), (False, True), (1.0, 1.0), 4),
        "many_neighbours": (hemi, (0, -180), (90, 180), (6, 8), (False, True), (1.0, 1.0), 23),
        "weighted_4d": (four, (0, -180, 0, -180), (90, 180, 90, 180), (2, 3, 2, 3), (False, True, False, True),
                        (1.0, 1.0, 2.5, 2.5), 4),
        "box_3d": (three, (0, 0, 0), (90, 180, 90), (3, 2, 3), (False, False, False), (1.0, 0.4, 0.7), 2),
    }


def _assert_rows_hold_the_bound(t, pts, periodic, w, m):
    """Each row of ``t`` against the bound in float64 over the table's own cells (``t.lo``, ``t.hi``,
    ``t.n``): every point with lo <= U (U the M-th smallest hi) in it, none beyond U plus the slack;
    rows in increasing order, padded with the sentinel, k the longest row (at least M)."""
    from mitsuba_btf.plugin.candidates import _SLACK
    centres, half = _cell_boxes(t.lo, t.hi, t.n)
    assert len(centres) == len(t.cand)
    P, longest = len(pts), 0
    for c, row in zip(centres, t.cand):
        near, far = _box_distances(c, half, pts, np.asarray(periodic), w)
        u = np.sort(far)[m - 1]
        got = row[row < P]
        assert np.all(np.diff(got) > 0) and np.all(row[len(got):] == P)
        must, may = np.nonzero(near <= u - 1e-6)[0], np.nonzero(near <= u + _SLACK + 1e-6)[0]
        assert set(must) <= set(got) <= set(may), (c, sorted(set(must) - set(got)), sorted(set(got) - set(may)))
        longest = max(longest, len(got))
    assert t.k == max(longest, m)


@pytest.mark.parametrize("case", ["one_azimuth_cell", "hemisphere", "many_neighbours", "weighted_4d", "box_3d"])
def test_candidate_rows_hold_what_the_bound_admits_and_no_more(case):
    """Each cell's row against the module's bound written here in float64: every point with
    lo <= U (U the M-th smallest hi) is in it, and none beyond U plus the float32 slack; rows in
    increasing order, padded with the sentinel, k the longest row (at least M)."""
    from mitsuba_btf.directions import wrap_deg
    from mitsuba_btf.plugin.candidates import build_candidate_table
    pts, lo, hi, n, periodic, w, m = _bound_cases()[case]
    t = build_candidate_table(pts, m, lo, hi, n, periodic, w, exact=True)
    assert np.array_equal(t.n, n) and np.array_equal(t.lo, lo) and np.array_equal(t.hi, hi)
    assert np.array_equal(t.cell_index(_cell_boxes(lo, hi, n)[0]), np.arange(len(t.cand)))
    assert t.exact and t.m == m and t.n.dtype == np.int64 and t.cand.dtype == np.int32
    assert np.allclose(t.points, np.where(periodic, wrap_deg(pts), pts))  # azimuths into (-180, 180]
    _assert_rows_hold_the_bound(t, pts, periodic, w, m)


@pytest.mark.parametrize("case", ["one_azimuth_cell", "hemisphere", "many_neighbours", "weighted_4d", "box_3d"])
def test_approximate_rows_are_the_m_nearest_of_each_cell_centre(case):
    from mitsuba_btf.plugin.candidates import build_candidate_table
    pts, lo, hi, n, periodic, w, m = _bound_cases()[case]
    t = build_candidate_table(pts, m, lo, hi, n, periodic, w, exact=False)
    centres, half = _cell_boxes(lo, hi, n)
    assert not t.exact and t.k == m and t.cand.shape == (len(centres), m)
    for c, row in zip(centres, t.cand):
        d = _box_distances(c, 0.0 * half, pts, np.asarray(periodic), w)[0]
        assert np.array_equal(row, np.sort(np.argsort(d)[:m]))


def test_candidate_tables_with_m_at_or_above_the_point_count():
    """M >= P: every cell holds every point (exact or not), M is clipped to P."""
    from mitsuba_btf.plugin.candidates import build_candidate_table
    pts, lo, hi, n, periodic, w, _ = _bound_cases()["hemisphere"]
    few = pts[:5]
    for m in (5, 9):
        for exact in (True, False):
            t = build_candidate_table(few, m, lo, hi, n, periodic, w, exact=exact)
            assert t.m == 5 and t.k == 5 and np.all(t.cand == np.arange(5)), (m, exact)
    t = build_candidate_table(few, 0, lo, hi, n, periodic, w)
    assert t.m == 1 and t.exact


def test_candidate_table_reads_periodic_flags_given_as_numbers():
    from mitsuba_btf.plugin.candidates import build_candidate_table
    pts, lo, hi, n, periodic, w, m = _bound_cases()["hemisphere"]
    flags = build_candidate_table(pts, m, lo, hi, n, periodic, w)
    numbers = build_candidate_table(pts, m, lo, hi, n, [int(f) for f in periodic], w)
    assert numbers.periodic.dtype == bool and np.array_equal(numbers.cand, flags.cand)
    assert np.array_equal(numbers.points, flags.points)


@pytest.mark.parametrize("case", ["curet", "curet_iso", "grid"])
def test_tables_are_exact_on_the_ranges_own_ends(case):
    """Queries at θ = 0° and exactly 90° (the last cell, not the first) and at azimuths ±180°: the M
    distances found are the M smallest (on the grid these queries tie between views, and a product
    table may then pick another of the tied settings than the lowest index: the same Eq. 8 weights)."""
    from mitsuba_btf.directions import isotropic_distance, setting_distance
    from mitsuba_btf.plugin.candidates import brute_force_neighbours, build_neighbour_table, canonicalize, table_neighbours
    S, iso = _table_case(case)
    ends = np.array(np.meshgrid([0.0, 90.0, 45.0], [-180.0, 180.0, 0.0], [0.0, 90.0, 30.0], [180.0, -180.0, 90.0],
                                indexing="ij")).reshape(4, -1).T
    t = build_neighbour_table(S, 4, isotropic=iso, exact=True)

    def dist(idx):
        if iso:
            return isotropic_distance(canonicalize(ends)[0][:, None], canonicalize(S)[0][idx])[0]
        return setting_distance(ends[:, None], S[idx])

    got, true = table_neighbours(t, ends), brute_force_neighbours(S, ends, 4, isotropic=iso)
    assert np.allclose(np.sort(dist(got), axis=1), np.sort(dist(true), axis=1), rtol=0, atol=1e-9)


def test_tables_tile_exactly_the_domain_of_theirrandom_settings():
    """Each table's cells span its coordinates' whole range and no more (a cell beyond it, or a range
    short of it, leaves queries outside every cell's box, where the bound does not hold)."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import build_neighbour_table
    S = curet_conditions()
    four = build_neighbour_table(S, 4, exact=True).table
    three = build_neighbour_table(S, 4, isotropic=True, exact=True).table
    product = build_neighbour_table(regular_grid(2, 4), 4)
    for t, lo, hi, periodic in ((four, (0, -180, 0, -180), (90, 180, 90, 180), (False, True, False, True)),
                                (three, (0, 0, 0), (90, 180, 90), (False, False, False)),
                                (product.views, (0, -180), (90, 180), (False, True)),
                                (product.lights, (0, -180), (90, 180), (False, True))):
        assert np.array_equal(t.lo, lo) and np.array_equal(t.hi, hi) and np.array_equal(t.periodic, periodic)
    # The tables carry the β they were built with (the product lookup weighs its pairs with it).
    for kw in ({}, {"isotropic": True}):
        assert build_neighbour_table(S, 4, beta=2.5, exact=False, **kw).beta == 2.5
    assert build_neighbour_table(regular_grid(2, 4), 4, beta=2.5).beta == 2.5
    # The flag is a bool, as the dataclass says, whichever table is built.
    assert build_neighbour_table(S, 4, exact=False).isotropic is False
    assert build_neighbour_table(S, 4, isotropic=True, exact=False).isotropic is True


def test_neighbour_table_defaults_and_the_canonical_tables_cells():
    """M = 4 by default; the canonical 3-D table halves the azimuth cells (its view azimuth spans
    180°), at least one, always a whole number."""
    from mitsuba_btf.directions import curet_conditions
    from mitsuba_btf.plugin.candidates import build_neighbour_table, canonical_coords, neighbour_recall
    S = curet_conditions()
    assert build_neighbour_table(S, exact=False).m == 4 and build_neighbour_table(regular_grid(2, 4)).m == 4
    for n_phi, cells in ((24, 12), (5, 2), (3, 1), (2, 1), (1, 1)):
        t = build_neighbour_table(S, 4, isotropic=True, n_theta=3, n_phi=n_phi, exact=False).table
        assert tuple(t.n) == (3, cells, 3) and t.n.dtype == np.int64, n_phi
    # An odd azimuth count still gives cells that tile the domain: the exact table stays exact, and
    # each row holds what the bound over the table's own (whole) cells admits.
    Q = random_settings(np.random.default_rng(23), 1000)
    t = build_neighbour_table(S, 4, isotropic=True, n_theta=3, n_phi=5, exact=True)
    assert neighbour_recall(t, S, Q) == 1.0
    beta = 2.0
    t = build_neighbour_table(S, 3, beta=beta, isotropic=True, n_theta=4, n_phi=7, exact=True).table
    assert tuple(t.n) == (4, 3, 4)
    _assert_rows_hold_the_bound(t, canonical_coords(S), (False, False, False), (1.0, beta / (1 + beta), beta), 3)


def test_candidate_rows_admit_what_lies_within_the_slack_of_the_bound():
    """The slack is in radians of the weighted distance: a point just inside it is a candidate, one
    just past it is not (one cell, M = 1, the bound U the far side of the point at its centre)."""
    from mitsuba_btf.plugin.candidates import _SLACK, build_candidate_table
    w = 4.0  # distance 2 |Δ| (radians): U = 2 · 5° = 10°, a point at 10° + x lies 2 x from the box
    x = np.degrees(np.radians(10.0) + np.array([0.5, 2.0]) * _SLACK) / 2.0
    pts = np.array([[5.0], [10.0 + x[0]], [10.0 + x[1]]])
    t = build_candidate_table(pts, 1, (0.0,), (10.0,), (1,), (False,), (w,), exact=True)
    assert list(t.cand[0][t.cand[0] < 3]) == [0, 1]
    # A bound well under a degree: U = 0.5° (a cell 1° wide), a point 0.4° from the box is admitted,
    # one 0.6° away is not; a point inside the box is at distance 0.
    pts = np.array([[0.5], [1.4], [1.6], [0.9]])
    t = build_candidate_table(pts, 1, (0.0,), (1.0,), (1,), (False,), (1.0,), exact=True)
    assert list(t.cand[0][t.cand[0] < 4]) == [0, 1, 3]


def test_neighbour_table_product_choice_and_its_refusal():
    from mitsuba_btf.directions import curet_conditions, hemisphere_grid
    from mitsuba_btf.plugin.candidates import ProductTable, SettingTable, build_neighbour_table
    grid = regular_grid(2, 4)
    assert isinstance(build_neighbour_table(grid, 4, product=True), ProductTable)
    assert isinstance(build_neighbour_table(grid, 4), ProductTable)
    assert isinstance(build_neighbour_table(grid, 4, product=False), SettingTable)
    with pytest.raises(ValueError, match=r"^the settings are not every view with every light$"):
        build_neighbour_table(curet_conditions(), 4, product=True)
    # A product set's tables pick min(M, views) views and min(M, lights) lights, and keep the pair index.
    views_few = np.array([[*v, *lt] for v in ((20.0, 0.0), (40.0, 90.0)) for lt in hemisphere_grid(1, 6)])
    t = build_neighbour_table(views_few, 4)
    assert (t.views.m, t.lights.m, t.m) == (2, 4, 4) and len(t.pair) == len(views_few)


def _kernel_array_bytes(obj, seen=None) -> int:
    """Bytes of the drjit arrays an object holds, itself and its kernel tables, counted from the arrays
    (its traversed parameters, opaque single values, are not tables)."""
    from mitsuba_btf.plugin.interpolation import _KernelTable
    seen = set() if seen is None else seen
    total = 0
    for k, v in vars(obj).items():
        if k in getattr(obj, "traversed", {}):
            continue
        if isinstance(v, (mi.Float, mi.UInt32)) and id(v) not in seen:
            seen.add(id(v))
            total += 4 * dr.width(v)
        elif isinstance(v, _KernelTable):
            total += _kernel_array_bytes(v, seen)
    return total


@pytest.mark.parametrize("case", ["product", "exact 4-D", "rotate_texels", "nearest", "quadrilinear"])
def test_table_bytes_are_the_lookup_arrays(tmp_path, textured_btf, case):
    """``table_bytes()`` (the load benchmark's figure) is what the lookup's kernel arrays hold."""
    from mitsuba_btf.directions import curet_conditions
    path, props = textured_btf, {}
    if case == "exact 4-D":
        path = _product_btf(tmp_path / "curet.btf", curet_conditions(), np.ones((2, 2, 1), np.float32), isotropic=False)
    elif case == "rotate_texels":
        path = _product_btf(tmp_path / "iso.btf", _reduced_settings(), np.ones((2, 2, 1), np.float32))
        props = {"rotate_texels": True}
    elif case in ("nearest", "quadrilinear"):
        props = {"interpolation": case}
    elif case == "product":
        props = {"interpolation": "eq8"}
    b = mi.load_dict({"type": "btf", "filename": str(path), **props})
    want = _kernel_array_bytes(b.lookup)
    assert want > 0 and b.table_bytes() == want
    described = {"product": "eq8, m=4, isotropic=False, rotate_texels=False, table=product",
                 "exact 4-D": "eq8, m=4, isotropic=False, rotate_texels=False, table=exact 4-D",
                 "rotate_texels": "eq8, m=4, isotropic=True, rotate_texels=True, table=exact 3-D",
                 "nearest": "nearest, isotropic=False", "quadrilinear": "quadrilinear"}[case]
    assert f"interpolation={described}" in b.to_string()
