"""Geometry recovery (paper Sec. 4): energy, solver, pixel classes, image choice, registration, CLI."""

import json

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from conftest import run_cli
from mitsuba_btf.directions import angles_to_vector
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.images import read_image
from mitsuba_btf.io.samples import load_sample_set, write_sample_set
from mitsuba_btf.recovery import HFSParams, fit, recover, rectify_and_register
from mitsuba_btf.recovery import weights as W
from mitsuba_btf.recovery.hfs import HFSProblem, energy_and_gradient, energy_terms, footprint_filter
from mitsuba_btf.recovery.integrate import integrate_slopes, remove_plane
from mitsuba_btf.recovery.registration import parallax_offsets, undo_parallax
from mitsuba_btf.recovery.select import image_stats, pick_images
from mitsuba_btf.surface import angular_error_deg, height_gradients, normals_from_height
from mitsuba_btf.warp import project_to_view


# --- analytic scenes, rendered with Eq. 4 in numpy -------------------------------------------

def bumps(n=48, seed=0, count=7, amp=4.0):
    """A sum of Gaussian bumps (pixel units) and a smooth albedo pattern in [0.3, 0.8]."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] + 0.5
    h = np.zeros((n, n))
    for _ in range(count):
        cx, cy = rng.uniform(0, n, 2)
        s = rng.uniform(4.0, 7.0)
        h += rng.uniform(-amp, amp) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
    rho = 0.55 + 0.25 * np.sin(x / 5.0) * np.cos(y / 7.0)
    return h, rho


def cast_shadow(h, light):
    """True where the height field shadows itself from a directional light (horizon marching)."""
    H, W = h.shape
    lxy = np.hypot(light[0], light[1])
    dx, dy = light[0] / lxy, light[1] / lxy
    rise = light[2] / lxy  # height gained per pixel travelled toward the light
    rr, cc = np.mgrid[0:H, 0:W].astype(float)
    shadow = np.zeros((H, W), bool)
    for s in np.arange(0.5, 2 * max(H, W), 0.5):
        above = map_coordinates(h, [rr - s * dy, cc + s * dx], order=1, mode="nearest")
        shadow |= above > h + s * rise + 1e-6
    return shadow


def render(h, rho, lights, shadow_level=0.0):
    """``ρ/π · max(n·L, 0)``; cast-shadowed pixels keep ``shadow_level`` of it (ambient)."""
    n = normals_from_height(h, periodic=False).astype(float)
    imgs = []
    for L in lights:
        img = rho / np.pi * np.maximum(n @ L, 0.0)
        sh = cast_shadow(h, L)
        imgs.append(np.where(sh, shadow_level * img, img))
    return np.stack(imgs)


LIGHTS4 = angles_to_vector([35, 35, 40, 30], [0, 90, 200, 290])


def write_set(folder, imgs, lights_deg, views=None, rectified=True):
    views = np.zeros((len(imgs), 2)) if views is None else np.asarray(views, float)
    settings = np.column_stack([views, np.asarray(lights_deg, float)])
    return write_sample_set(folder, [np.asarray(i, np.float32) for i in imgs], settings, rectified=rectified)


# --- the energy ------------------------------------------------------------------------------

def random_lights_and_halves(rng, K):
    """K random unit lights in the upper hemisphere and the half vectors of a frontal view."""
    L = rng.normal(size=(K, 3))
    L[:, 2] = np.abs(L[:, 2]) + 1.0
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    hv = L + np.array([0.0, 0.0, 1.0])
    return L, hv / np.linalg.norm(hv, axis=1, keepdims=True)


@pytest.mark.parametrize("constant_albedo,footprint,gloss", [(False, 0.0, False), (True, 0.0, False),
                                                            (False, 0.125, False), (False, 0.125, True)])
def test_energy_gradient_matches_finite_differences(constant_albedo, footprint, gloss):
    rng = np.random.default_rng(1)
    K, H, Wd = 3, 7, 9
    L, hv = random_lights_and_halves(rng, K)
    prob = HFSProblem(rng.random((K, H, Wd)), L, rng.random((K, H, Wd)), rng.random((H, Wd)),
                      mu=rng.random((H, Wd)), constant_albedo=constant_albedo, footprint=footprint,
                      halves=hv if gloss else None, gloss=np.log([0.4, 0.3]) if gloss else None)
    x = prob.pack(rng.normal(size=(H, Wd)), 0.5 + rng.random((H, Wd)))
    e, g = energy_and_gradient(x, prob)
    num = np.empty_like(x)
    eps = 1e-6
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        num[i] = (energy_and_gradient(x + d, prob)[0] - energy_and_gradient(x - d, prob)[0]) / (2 * eps)
    assert np.isfinite(e)
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-8 * np.abs(num).max())


@pytest.mark.parametrize("constant_albedo,footprint,gloss", [(False, 0.0, False), (True, 0.125, False),
                                                            (False, 0.125, True)])
def test_energy_terms_follow_the_module_formula(constant_albedo, footprint, gloss):
    # Eq. 5 written out here from the hfs module doc in plain numpy (np.gradient slopes, an explicit
    # 3 x 3 footprint kernel with replicated edges, the GGX-shaped lobe), independent of the
    # compiled kernel, on a non-square grid with textured data.
    from mitsuba_btf.recovery.hfs import energy_terms
    rng = np.random.default_rng(4)
    K, H, Wd = 4, 11, 16
    L, hv = random_lights_and_halves(rng, K)
    I, alpha, lam, mu = rng.random((K, H, Wd)), rng.random((K, H, Wd)), rng.random((H, Wd)), rng.random((H, Wd))
    z = 2.0 * rng.normal(size=(H, Wd))
    rho = np.full((H, Wd), 0.7) if constant_albedo else 0.5 + rng.random((H, Wd))
    s, m = 0.4, 0.3
    prob = HFSProblem(I, L, alpha, lam, mu=mu, constant_albedo=constant_albedo, footprint=footprint,
                      halves=hv if gloss else None, gloss=np.log([s, m]) if gloss else None)
    got = energy_terms(prob, z, rho)

    gy, gx = np.gradient(z)
    n = np.stack([-gx, gy, np.ones_like(z)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    pred = rho[None] * np.einsum("hwc,kc->khw", n, L)
    if gloss:
        c = np.clip(np.einsum("hwc,kc->khw", n, hv), 0.0, 1.0)
        pred += s * (m * m / (c * c * (m * m - 1.0) + 1.0)) ** 2
    a = footprint
    pad = np.pad(pred, ((0, 0), (1, 1), (1, 1)), mode="edge")
    k1 = np.array([a, 1.0 - 2.0 * a, a])
    filt = sum(k1[di] * k1[dj] * pad[:, di:di + H, dj:dj + Wd] for di in range(3) for dj in range(3))

    def curv(f, w):
        return np.sum(w[:, 1:-1] * np.diff(f, 2, axis=1) ** 2) + np.sum(w[1:-1] * np.diff(f, 2, axis=0) ** 2)

    N = H * Wd
    assert got["data"] == pytest.approx(np.sum(alpha * (filt - I) ** 2) / N, rel=1e-12)
    assert got["smooth"] == pytest.approx(curv(z, lam) / N, rel=1e-12)
    assert got["albedo"] == pytest.approx(0.0 if constant_albedo else curv(rho, mu) / N, rel=1e-12, abs=1e-300)


def test_energy_lobe_terms_are_the_lobe_and_its_derivatives():
    # gloss_terms (the numpy callers' lobe: classification, preconditioner) against the lobe's
    # formula and central differences in c and in log m.
    rng = np.random.default_rng(5)
    L, hv = random_lights_and_halves(rng, 3)
    s, m = 0.3, 0.25
    prob = HFSProblem(np.zeros((3, 6, 7)), L, np.ones((3, 6, 7)), np.zeros((6, 7)), halves=hv, gloss=np.log([s, m]))
    p, q = rng.normal(scale=0.4, size=(2, 6, 7))
    su, du_dc, du_dlogm, c = prob.gloss_terms(p, q)

    def u(c, m):
        return s * (m * m / (c * c * (m * m - 1.0) + 1.0)) ** 2

    n = np.stack([-p, -q, np.ones_like(p)], -1) / np.sqrt(1 + p * p + q * q)[..., None]
    np.testing.assert_allclose(c, np.clip(np.einsum("hwc,kc->khw", n, hv), 0, 1), rtol=1e-12)
    np.testing.assert_allclose(su, u(c, m), rtol=1e-12)
    eps = 1e-6
    np.testing.assert_allclose(du_dc, (u(c + eps, m) - u(c - eps, m)) / (2 * eps), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(du_dlogm, (u(c, m * np.exp(eps)) - u(c, m * np.exp(-eps))) / (2 * eps),
                               rtol=1e-6, atol=1e-9)
    prob.gloss = np.log([s, 2.0])  # width clamped to its range: no gradient in log m
    assert not np.any(prob.gloss_terms(p, q)[2])


def _hessian_diagonal(prob, x, idx, eps=1e-5):
    """Central differences of the analytic gradient: ∂²E/∂x_i² at the packed indices ``idx``."""
    out = []
    for i in idx:
        d = np.zeros_like(x)
        d[i] = eps
        out.append((energy_and_gradient(x + d, prob)[1][i] - energy_and_gradient(x - d, prob)[1][i]) / (2 * eps))
    return np.array(out)


@pytest.mark.parametrize("footprint,gloss,constant_albedo", [(0.0, False, False), (0.0, True, False),
                                                             (0.125, False, False), (0.0, False, True)])
def test_preconditioner_is_the_gauss_newton_diagonal(footprint, gloss, constant_albedo):
    # At a point where every residual vanishes (images made from the model at that point), the
    # Hessian of Eq. 5 is the Gauss–Newton one, so its diagonal, taken by differences of the
    # gradient, is what the preconditioner inverts: exactly for the albedo, the lobe and the heights
    # (but for the terms the preconditioner leaves out: the footprint's cross terms, within 30 %,
    # and the lobe's share of the heights' curvature).
    from mitsuba_btf.recovery.hfs import preconditioner, reflectance, slopes
    rng = np.random.default_rng(11)
    H = Wd = 12
    L, hv = random_lights_and_halves(rng, 4)
    y, x = np.mgrid[0:H, 0:Wd]
    z = 0.8 * np.sin(x / 2.3) * np.cos(y / 3.1) + 0.05 * rng.normal(size=(H, Wd))
    rho = np.full((H, Wd), 0.6) if constant_albedo else rng.uniform(0.4, 0.8, (H, Wd))
    alpha = np.ones((4, H, Wd)) if footprint else rng.uniform(0.3, 1.0, (4, H, Wd))
    lam, mu = np.full((H, Wd), 0.01), 0.02
    prob = HFSProblem(np.zeros((4, H, Wd)), L, alpha, lam, mu=mu, constant_albedo=constant_albedo,
                      footprint=footprint, halves=hv if gloss else None,
                      gloss=np.log([0.3, 0.3]) if gloss else None)
    p, q = slopes(z)
    R = reflectance(p, q, L)
    assert R.min() > 0.05  # no clamp is active
    pred = rho * R + (prob.gloss_terms(p, q)[0] if gloss else 0.0)
    prob.images = footprint_filter(pred, footprint)
    xv = prob.pack(z, rho)
    assert energy_terms(prob, z, rho)["data"] < 1e-24
    P = preconditioner(prob, xv)
    assert P.shape == xv.shape and np.all(P > 0)
    inner = ((y >= 3) & (y < H - 3) & (x >= 3) & (x < Wd - 3)).ravel()
    iz = np.flatnonzero(inner)[::3]
    exact_z = _hessian_diagonal(prob, xv, iz)
    if footprint:
        np.testing.assert_allclose(1.0 / P[iz], exact_z, rtol=0.3)
    elif gloss:  # the lobe's share of the heights' curvature is left out: the Lambertian share only
        assert np.all(1.0 / P[iz] < exact_z) and np.all(1.0 / P[iz] > 0.2 * exact_z)
    else:
        np.testing.assert_allclose(1.0 / P[iz], exact_z, rtol=1e-4)
    ir = [H * Wd] if constant_albedo else H * Wd + iz
    np.testing.assert_allclose(1.0 / P[ir], _hessian_diagonal(prob, xv, ir), rtol=1e-4)
    if gloss:
        ig = [len(xv) - 2, len(xv) - 1]
        np.testing.assert_allclose(1.0 / P[ig], _hessian_diagonal(prob, xv, ig), rtol=1e-4)


def test_preconditioner_floors_a_dormant_lobe_and_empty_rows():
    # A lobe lower than s = 0.05 gets the curvature it would have at 0.05 (the factor (0.05 / s)²),
    # so it takes small steps; an unknown with no data and no regulariser gets a finite, tiny step.
    from mitsuba_btf.recovery.hfs import preconditioner
    rng = np.random.default_rng(12)
    L, hv = random_lights_and_halves(rng, 3)
    alpha = np.ones((3, 6, 6))
    alpha[:, 0, 0] = 0.0
    prob = HFSProblem(rng.random((3, 6, 6)), L, alpha, np.full((6, 6), 1e-3), mu=0.0, halves=hv,
                      gloss=np.log([0.3, 0.3]))
    z, rho = 0.1 * rng.normal(size=(6, 6)), rng.uniform(0.4, 0.8, (6, 6))
    P = preconditioner(prob, prob.pack(z, rho))
    d = 1.0 / P
    assert d[36] == pytest.approx(1e-12 * d.max(), rel=1e-9, abs=0.0)  # ρ of the pixel without data
    awake = d[-2:]
    prob.gloss = np.log([0.01, 0.3])
    P2 = preconditioner(prob, prob.pack(z, rho))
    su_ratio = (0.01 / 0.3) ** 2  # both lobe derivatives scale with s, their squares with s²
    np.testing.assert_allclose(1.0 / P2[-2:], awake * su_ratio * (0.05 / 0.01) ** 2, rtol=1e-9)


def test_lobe_starts_dormant_and_keeps_its_bounds():
    # The lobe's (s, m) read from its log parameters: the start without them, the cap on s and
    # the clamp of m to its range (where the solve gets no gradient in log m, at either end).
    from mitsuba_btf.recovery.hfs import GLOSS_START, GLOSS_WIDTH_RANGE
    rng = np.random.default_rng(2)
    L, hv = random_lights_and_halves(rng, 3)
    prob = HFSProblem(np.zeros((3, 4, 4)), L, np.ones((3, 4, 4)), np.zeros((4, 4)), halves=hv)
    assert prob.lobe() == pytest.approx(GLOSS_START, rel=1e-12)
    assert HFSProblem(prob.images, L, prob.alpha, prob.lam).lobe() is None
    prob.gloss = np.log([0.3, 0.25])
    assert prob.lobe() == pytest.approx((0.3, 0.25), rel=1e-12)
    assert prob.lobe_arguments() == pytest.approx((0.3, 0.0625, 1.0), rel=1e-12)
    prob.gloss = np.array([7.0, np.log(5.0)])
    assert prob.lobe() == pytest.approx((np.exp(5.0), GLOSS_WIDTH_RANGE[1]), rel=1e-12)
    assert prob.lobe_arguments()[2] == 0.0
    prob.gloss = np.log([0.3, 1e-3])
    assert prob.lobe()[1] == pytest.approx(GLOSS_WIDTH_RANGE[0], rel=1e-12)
    assert prob.lobe_arguments()[2] == 0.0


def test_slopes_are_float64_central_differences():
    from mitsuba_btf.recovery.hfs import slopes
    z = np.random.default_rng(0).normal(size=(6, 7)).astype(np.float32)
    p, q = slopes(z)
    assert p.dtype == np.float64 and q.dtype == np.float64
    gy, gx = np.gradient(z.astype(np.float64))
    np.testing.assert_allclose(p, gx, rtol=1e-12)
    np.testing.assert_allclose(q, -gy, rtol=1e-12)


def test_solve_follows_the_schedule_and_restores_lambda():
    # The continuation runs the given steps (λ multiplied by each factor, at most maxiter iterations
    # each), logs them, lowers the energy, and leaves the problem's λ as it found it.
    from mitsuba_btf.recovery.hfs import ContinuationSchedule, SolveLog, solve
    h, rho = bumps(16)
    I = render(h, rho, LIGHTS4)
    lam = np.full(h.shape, 1e-3)
    prob = HFSProblem(I, LIGHTS4, np.ones_like(I), lam, mu=0.01)
    z0, rho0 = np.zeros(h.shape), np.full(h.shape, 0.2)
    log = SolveLog()
    z, r = solve(prob, z0, rho0, ContinuationSchedule(factors=(8.0, 1.0), maxiter=3, ftol=0.0), log)
    assert [st["lambda_factor"] for st in log.steps] == [8.0, 1.0]
    assert all(1 <= st["iterations"] <= 3 for st in log.steps)
    assert all(len(st["energies"]) == st["iterations"] and st["evaluations"] > st["iterations"] for st in log.steps)
    loose = SolveLog()  # ftol reaches the solver: a step ends after three "slow" iterations
    solve(prob, z0, rho0, ContinuationSchedule(factors=(1.0,), maxiter=50, ftol=1e6), loose)
    assert loose.steps[0]["iterations"] == 3
    assert prob.lam is lam
    e0 = energy_and_gradient(prob.pack(z0, rho0), prob)[0]
    assert energy_and_gradient(prob.pack(z, r), prob)[0] < e0
    one = SolveLog()
    z, r = solve(prob, z0, rho0, ContinuationSchedule(factors=(8.0,), maxiter=3, ftol=0.0), one)
    prob.lam = 8.0 * lam  # the step's energies are Eq. 5 at λ·8
    assert one.steps[0]["energies"][-1] == pytest.approx(energy_and_gradient(prob.pack(z, r), prob)[0], rel=1e-12)
    prob.lam = lam
    assert energy_terms(prob, z, r)["smooth"] > 1e-3 * one.steps[0]["energies"][-1]
    default = SolveLog()
    solve(prob, z0, rho0, log=default)
    assert [st["lambda_factor"] for st in default.steps] == list(ContinuationSchedule().factors)


def test_energy_is_zero_at_the_truth_of_a_noise_free_scene():
    h, rho = bumps(24)
    I = render(h, rho, LIGHTS4)
    prob = HFSProblem(I, LIGHTS4, np.ones_like(I), np.zeros(h.shape), mu=0.0)
    e, g = energy_and_gradient(prob.pack(h, rho / np.pi), prob)
    assert e < 1e-12 and np.abs(g).max() < 1e-6  # float32 normals in the rendering


def test_a_lambertian_fit_steepens_a_glossy_relief_and_the_lobe_undoes_it():
    # Rough-plastic-like relief under the lights and views the automatic choice takes from CUReT's
    # conditions (38, 48, 53, 80), Lambertian plus a GGX-shaped lobe around each half vector.
    from mitsuba_btf.materials import smooth_noise
    from mitsuba_btf.recovery.hfs import reflectance, slopes
    rng = np.random.default_rng(3)
    h = 2.6 * smooth_noise((64, 64), rng, 5.0) + 0.5 * smooth_noise((64, 64), rng, 1.5)
    rho = 0.48 + 0.02 * smooth_noise((64, 64), rng, 3.0)
    S = np.array([[24, -80, 35, -39], [0, 180, 22, 0], [11, 180, 11, 0], [0, 0, 45, 0]], float)
    lights, views = angles_to_vector(S[:, 2], S[:, 3]), S[:, :2]
    v = angles_to_vector(views[:, 0], views[:, 1])
    c = np.clip(reflectance(*slopes(h), (v + lights) / np.linalg.norm(v + lights, axis=1, keepdims=True)), 0, 1)
    m = 0.12
    I = render(h, rho, lights) + 0.15 * (m * m / (c * c * (m * m - 1) + 1)) ** 2
    I = I / np.percentile(I, 99)

    def slope_rms(z):
        gy, gx = np.gradient(remove_plane(z))
        return float(np.sqrt(np.mean(gx ** 2 + gy ** 2)))

    lam = fit(I, lights, None, "hfs", HFSParams(parallax=False), views=views)
    glo = fit(I, lights, None, "hfs", HFSParams(parallax=False, gloss=True), views=views)
    true = slope_rms(h)
    assert slope_rms(lam.height) > 1.15 * true  # highlights read as tilt toward the light
    assert abs(slope_rms(glo.height) / true - 1.0) < 0.06
    assert glo.log["gloss"]["alpha"] == pytest.approx(m, rel=0.25)
    with pytest.raises(ValueError, match="views"):
        fit(I, lights, None, "hfs", HFSParams(gloss=True))


def test_footprint_filter_is_a_symmetric_mean_preserving_blur():
    rng = np.random.default_rng(4)
    a, b = rng.random((2, 6, 7))
    fa = footprint_filter(a, 0.125)
    assert np.isclose(fa.sum(), a.sum())  # edges replicated: no mass lost
    assert np.isclose(np.sum(fa * b), np.sum(a * footprint_filter(b, 0.125)))  # its own adjoint
    assert np.allclose(footprint_filter(np.ones((5, 5)), 0.125), 1.0)
    assert footprint_filter(a, 0.0) is a
    assert fa.std() < a.std()


def test_footprint_filter_acts_per_image_of_a_stack_in_float64():
    rng = np.random.default_rng(6)
    a = rng.random((2, 3, 6, 7)).astype(np.float32)
    fa = footprint_filter(a, 0.125)
    assert fa.shape == a.shape and fa.dtype == np.float64
    for i in range(2):
        for k in range(3):
            np.testing.assert_allclose(fa[i, k], footprint_filter(a[i, k].astype(np.float64), 0.125), rtol=1e-12)


def test_energy_workspace_follows_the_images_shape():
    # A problem whose images change shape (a finer level) gets new scratch arrays, not the old ones.
    rng = np.random.default_rng(7)
    L, _ = random_lights_and_halves(rng, 3)
    small = HFSProblem(rng.random((3, 5, 6)), L, np.ones((3, 5, 6)), np.full((5, 6), 1e-3), mu=0.01)
    z, rho = rng.normal(size=(5, 6)), rng.uniform(0.3, 0.8, (5, 6))
    energy_and_gradient(small.pack(z, rho), small)
    I, alpha = rng.random((3, 9, 8)), np.ones((3, 9, 8))
    small.images, small.alpha, small.lam = I, alpha, np.full((9, 8), 1e-3)
    z, rho = rng.normal(size=(9, 8)), rng.uniform(0.3, 0.8, (9, 8))
    fresh = HFSProblem(I, L, alpha, np.full((9, 8), 1e-3), mu=0.01)
    e1, g1 = energy_and_gradient(small.pack(z, rho), small)
    e2, g2 = energy_and_gradient(fresh.pack(z, rho), fresh)
    assert e1 == pytest.approx(e2, rel=1e-12)
    np.testing.assert_allclose(g1, g2, rtol=1e-12, atol=1e-15)


def test_lobe_is_dormant_where_the_normal_turns_from_the_half_vector():
    # c = n · h is clipped at 0: a normal facing away from h gets the lobe's floor u(0) = s m⁴,
    # not the peak that GGX's even formula would give at c = −1.
    L = np.array([[0.0, 0.0, 1.0]])
    hv = np.array([[0.0, 0.0, 1.0]])
    s, m = 0.3, 0.25
    prob = HFSProblem(np.zeros((1, 2, 2)), L, np.ones((1, 2, 2)), np.zeros((2, 2)), halves=hv, gloss=np.log([s, m]))
    p = np.array([[0.0, 1e3], [0.5, 1e3]])  # nearly vertical facets: c ≈ 0⁺
    su, _, _, c = prob.gloss_terms(p, np.zeros((2, 2)))
    assert c.min() >= 0.0 and su[0, 0, 0] == pytest.approx(s, rel=1e-12)
    hv_down = np.array([[0.0, 0.0, -1.0]])  # every normal faces away: c < 0 before the clip
    prob.halves = hv_down
    su, _, _, c = prob.gloss_terms(p, np.zeros((2, 2)))
    assert np.all(c == 0.0)
    np.testing.assert_allclose(su, s * m ** 4, rtol=1e-12)


def test_footprint_model_recovers_fine_relief_seen_through_pixels():
    # Narrow bumps (σ 1.5–2.5 px) seen by pixels that average their neighbours' shading:
    # modelling the footprint recovers them better than comparing point samples.
    rng = np.random.default_rng(5)
    n = 40
    y, x = np.mgrid[0:n, 0:n] + 0.5
    h = np.zeros((n, n))
    for _ in range(40):
        cx, cy = rng.uniform(0, n, 2)
        s = rng.uniform(1.5, 2.5)
        h += rng.uniform(-1.5, 1.5) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
    rho = np.full((n, n), 0.6)
    I = footprint_filter(render(h, rho, LIGHTS4), 0.125)
    nt = normals_from_height(h, periodic=False)
    inner = np.s_[2:-2, 2:-2]
    err = {a: angular_error_deg(fit(I / I.max(), LIGHTS4, method="hfs",
                                    params=HFSParams(footprint=a)).normals[inner], nt[inner])
           for a in (0.0, 0.125)}
    assert err[0.125] < 0.8 * err[0.0], err


# --- recovery of analytic surfaces -----------------------------------------------------------

def test_hfs_recovers_analytic_surface_with_albedo_pattern():
    h, rho = bumps(48)
    I = render(h, rho, LIGHTS4)
    I *= 1.0 + 0.01 * np.random.default_rng(0).normal(size=I.shape)  # 1% image noise
    nt = normals_from_height(h, periodic=False)
    # These images are point samples of Eq. 4, so the model is told so (no pixel footprint).
    res = fit(I / I.max(), LIGHTS4, method="hfs", params=HFSParams(footprint=0.0))
    assert angular_error_deg(res.normals, nt) < 2.0
    assert angular_error_deg(fit(I / I.max(), LIGHTS4, method="hfs").normals, nt) < 2.0
    assert angular_error_deg(res.normals, nt) < angular_error_deg(fit(I / I.max(), LIGHTS4, method="ps").normals, nt)
    # The constant-albedo original cannot explain the albedo pattern.
    basic = fit(I / I.max(), LIGHTS4, method="hfs-basic")
    assert angular_error_deg(basic.normals, nt) > 2.0 * angular_error_deg(res.normals, nt)


def test_recover_from_a_sample_set_gives_reflectance_and_mean_free_height(tmp_path):
    h, rho = bumps(40, seed=3)
    I = render(h, rho, LIGHTS4)
    th, ph = np.array([35, 35, 40, 30.0]), np.array([0, 90, 200, 290.0])
    folder = write_set(tmp_path / "set", I, np.column_stack([th, ph]))
    res = recover(folder, images="all", method="hfs")
    nt = normals_from_height(h, periodic=False)
    assert angular_error_deg(res.normals, nt) < 2.0
    assert abs(float(res.height.mean())) < 1e-4
    # Albedo is the reflectance ρ (the 1/π of the radiometry taken out).
    assert np.median(np.abs(res.albedo - rho) / rho) < 0.03
    assert res.info["images"] == [0, 1, 2, 3] and res.info["time_s"] > 0


def test_outlier_weights_mark_cast_shadows():
    n = 48
    y, x = np.mgrid[0:n, 0:n] + 0.5
    # A tall ridge along y: a grazing light from +x throws its shadow onto the floor beside it.
    h = 7.0 * np.exp(-((x - 16) ** 2) / (2 * 3.0 ** 2)) + 0.8 * np.sin(y / 6.0)
    rho = np.full((n, n), 0.6)
    lights = angles_to_vector([30, 30, 68, 30], [100, 200, 180, 290])
    I = render(h, rho, lights, shadow_level=0.1)
    shadow = cast_shadow(h, lights[2]) & ~(normals_from_height(h, periodic=False) @ lights[2] <= 0)
    assert shadow.mean() > 0.1  # the scene really has a cast shadow
    res = fit(I / I.max(), lights, method="hfs")
    found = res.labels[2] == W.SHADOW
    assert found[shadow].mean() > 0.9
    assert found[~cast_shadow(h, lights[2])].mean() < 0.05
    assert np.all(res.weights[2][shadow & found] < 0.1)
    # Without the pixel classes, the shadow drags the geometry.
    nt = normals_from_height(h, periodic=False)
    plain = fit(I / I.max(), lights, method="ps")
    assert angular_error_deg(res.normals, nt) < 0.5 * angular_error_deg(plain.normals, nt)


def test_classify_pixels_flags_highlights_and_keeps_normal_pixels():
    h, rho = bumps(32, seed=4)
    I = render(h, rho, LIGHTS4)
    n = normals_from_height(h, periodic=False)
    I_hl = I.copy()
    I_hl[1, 10:14, 10:14] *= 3.0
    labels = W.classify_pixels(I_hl, LIGHTS4, n, rho / np.pi)
    assert np.all(labels[1, 10:14, 10:14] == W.HIGHLIGHT)
    assert np.mean(labels == W.NORMAL) > 0.98


def test_edge_weights_are_small_on_intensity_edges():
    img = np.full((3, 32, 32), 0.5)
    img[:, :, 16:] = 0.1
    lam = W.edge_weights(W.intensity_edges(img))
    assert lam[:, 15:17].max() < 0.2 and lam[:, :10].min() == 1.0


# --- photometric stereo, integration, parallax -----------------------------------------------

def test_integrate_slopes_reproduces_a_non_periodic_height():
    y, x = np.mgrid[0:40, 0:56] + 0.5
    h = 3 * np.exp(-((x - 20) ** 2 + (y - 15) ** 2) / 60) + 0.04 * x + 0.001 * y ** 2
    p, q = height_gradients(h, periodic=False)
    z = integrate_slopes(p, q)
    assert np.abs((z - z.mean()) - (h - h.mean())).max() < 0.1


def test_remove_plane_removes_exactly_a_plane():
    y, x = np.mgrid[0:20, 0:30]
    bump = np.exp(-((x - 15) ** 2 + (y - 10) ** 2) / 20.0)
    z = remove_plane(bump + 0.3 * x - 0.2 * y + 5)
    np.testing.assert_allclose(z, remove_plane(bump), atol=1e-9)


def test_undo_parallax_moves_texels_by_height_times_tan_view():
    rng = np.random.default_rng(0)
    img = rng.random((1, 32, 32))
    t = parallax_offsets([[45.0, 0.0]])  # tan 45° = 1: a texel at height 2 shows 2 px to the left
    np.testing.assert_allclose(t, [[1.0, 0.0]], atol=1e-12)
    out = undo_parallax(img, np.full((32, 32), 2.0), t)
    np.testing.assert_allclose(out[0, :, 2:], img[0, :, :-2], atol=1e-9)


# --- image choice and bad input --------------------------------------------------------------

def test_pick_images_prefers_spread_lights_and_unshadowed_images():
    h, rho = bumps(32, seed=5)
    th = np.array([30, 30, 30, 30, 30, 30, 5.0])
    ph = np.array([0, 90, 180, 270, 10, 100, 0.0])
    L = angles_to_vector(th, ph)
    imgs = list(render(h, rho, L))
    imgs[1] = imgs[1] * 0.0 + 1e-6 * (np.arange(32)[None] > 30)  # almost entirely black
    settings = np.column_stack([np.zeros(7), np.zeros(7), th, ph])
    stats = image_stats(imgs, L)
    assert stats.shadow[1] > 0.9
    chosen = pick_images(settings, stats, n=4)
    assert 1 not in chosen and len(chosen) == 4
    # the three remaining azimuth quadrants are all used
    assert {0, 2, 3} <= set(chosen) or {4, 2, 3} <= set(chosen)


def test_too_few_images_raise_input_error(tmp_path):
    h, rho = bumps(24)
    I = render(h, rho, LIGHTS4[:2])
    folder = write_set(tmp_path / "two", I, [[35, 0], [35, 90]])
    with pytest.raises(InputError, match="at least 3"):
        recover(folder)
    folder4 = write_set(tmp_path / "four", render(h, rho, LIGHTS4), [[35, 0], [35, 90], [40, 200], [30, 290]])
    with pytest.raises(InputError, match="at least 3"):
        recover(folder4, images=[0, 1])
    with pytest.raises(InputError, match="out of range"):
        recover(folder4, images=[0, 1, 7])


def test_all_shadow_image_raises_input_error_naming_it(tmp_path):
    h, rho = bumps(24)
    I = render(h, rho, LIGHTS4)
    I[2] = 0.0
    folder = write_set(tmp_path / "dark", I, [[35, 0], [35, 90], [40, 200], [30, 290]])
    with pytest.raises(InputError, match=r"s002\.exr.*shadow"):
        recover(folder, images=[0, 1, 2])
    # "auto" leaves the black image out and recovers from the other three.
    assert recover(folder, images="auto").info["images"] == [0, 1, 3]
    I[[0, 1]] = 0.0
    folder2 = write_set(tmp_path / "darker", I, [[35, 0], [35, 90], [40, 200], [30, 290]])
    with pytest.raises(InputError, match="only 1 of 4 images"):
        recover(folder2, images="auto")


def test_collinear_lights_raise_input_error(tmp_path):
    h, rho = bumps(24)
    deg = [[20, 0], [40, 0], [60, 180]]  # all in the x-z plane: the y slope is undetermined
    I = render(h, rho, angles_to_vector(*np.array(deg, float).T))
    folder = write_set(tmp_path / "planar", I, deg)
    with pytest.raises(InputError, match="coplanar or collinear"):
        recover(folder, images="all")


# --- registration ----------------------------------------------------------------------------

def test_rectify_and_register_undoes_foreshortening_and_shift(tmp_path):
    rng = np.random.default_rng(2)
    from scipy.ndimage import gaussian_filter, shift
    tex = gaussian_filter(rng.random((64, 64)), 1.5)
    tex = 0.2 + (tex - tex.min()) / np.ptp(tex)
    views = [[0.0, 0.0], [30.0, 0.0], [40.0, 90.0]]
    imgs = [project_to_view(tex, *v) for v in views]
    imgs[1] = shift(imgs[1], (1.5, -2.25), order=3, mode="reflect")
    folder = write_set(tmp_path / "views", imgs, [[30, 0], [30, 120], [30, 240]], views=views, rectified=False)
    reg = rectify_and_register(load_sample_set(folder), [0, 1, 2])
    # Shift found in the (rectified) surface plane: rows unchanged by a φ = 0 view, columns stretched 1/cos 30°.
    np.testing.assert_allclose(reg.shifts[1], [-1.5, 2.25 / np.cos(np.radians(30))], atol=0.15)
    inner = np.s_[12:-12, 12:-12]
    for img in reg.images:
        assert np.corrcoef(img[inner].ravel(), tex[inner].ravel())[0, 1] > 0.95
    assert reg.valid[32, 32] and not reg.valid.all()


# --- CLI ---------------------------------------------------------------------------------------

def test_cli_recover_writes_all_outputs(tmp_path):
    h, rho = bumps(32, seed=6)
    folder = write_set(tmp_path / "set", render(h, rho, LIGHTS4), [[35, 0], [35, 90], [40, 200], [30, 290]])
    out = tmp_path / "out"
    r = run_cli("recover", folder, out, "--images", "0,1,2,3", "--method", "hfs")
    assert r.returncode == 0, r.stderr
    for name in ("height.exr", "albedo.exr", "normals.exr", "recover.json",
                 "weights_0.png", "weights_1.png", "weights_2.png", "weights_3.png"):
        assert (out / name).is_file(), name
    info = json.loads((out / "recover.json").read_text())
    assert info["images"] == [0, 1, 2, 3] and info["time_s"] > 0 and info["energies"]
    n = read_image(out / "normals.exr")
    assert n.shape == (32, 32, 3)
    assert angular_error_deg(n, normals_from_height(h, periodic=False)) < 3.0
    hgt = read_image(out / "height.exr")
    assert hgt.dtype == np.float32 and abs(float(hgt.mean())) < 1e-3
    assert info["params"]["footprint"] == 0.125
    # These images are point samples: --footprint 0 says so.
    r = run_cli("recover", folder, tmp_path / "point", "--images", "0,1,2,3", "--footprint", "0")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "point" / "recover.json").read_text())["params"]["footprint"] == 0.0
    # Re-recovering into the same folder with other images leaves no stale weight map behind.
    (out / "notes.txt").write_text("mine")
    r = run_cli("recover", folder, out, "--images", "0,1,3", "--method", "hfs")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.glob("weights_*.png")) == ["weights_0.png", "weights_1.png", "weights_3.png"]
    assert (out / "notes.txt").read_text() == "mine"


def test_cli_recover_bad_input_exits_2_and_writes_nothing(tmp_path):
    h, rho = bumps(24)
    deg = [[20, 0], [40, 0], [60, 180]]
    folder = write_set(tmp_path / "planar", render(h, rho, angles_to_vector(*np.array(deg, float).T)), deg)
    out = tmp_path / "out"
    r = run_cli("recover", folder, out, "--images", "all")
    assert r.returncode == 2
    assert "coplanar" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
    r = run_cli("recover", folder, out, "--images", "0,1,2", "--footprint", "0.4")
    assert r.returncode == 2 and "--footprint" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


# --- end to end on a (tiny) Mitsuba capture ---------------------------------------------------

def test_recover_a_tiny_mitsuba_capture(tmp_path):
    pytest.importorskip("mitsuba")
    from mitsuba_btf.render.capture import capture, load_truth
    settings = np.array([[0, 0, 35, 0], [0, 0, 35, 90], [0, 0, 40, 200], [0, 0, 30, 290], [0, 0, 75, 45.0]])
    folder = capture("plaster", tmp_path / "cap", settings, size=40, seed=0, spp=8, progress=False)
    nt = load_truth(folder)["normals"]
    chosen = recover(folder, method="ps").info["images"]
    assert 4 not in chosen  # the grazing, shadow-heavy light is left out
    errs = {m: angular_error_deg(recover(folder, images=chosen, method=m).normals[2:-2, 2:-2], nt[2:-2, 2:-2])
            for m in ("ps", "hfs")}
    assert errs["hfs"] < errs["ps"]
    # Absolute bounds (measured 12.8° / 14.7°; flat normals are 37.9° off): a wrong light
    # convention (e.g. a negated azimuth, ~44°) fails here even where hfs still beats ps.
    assert errs["hfs"] < 16.0 and errs["ps"] < 18.0


def test_height_aware_registration_undoes_parallax_of_oblique_views():
    h, rho = bumps(48, seed=7, amp=5.0)
    views = np.array([[30.0, 0.0], [30.0, 120.0], [0.0, 0.0], [30.0, 240.0]])
    I = render(h, rho, LIGHTS4)
    # A rectified oblique view shows at pixel x the texel x' with x = x' − h(x') t (found by fixed point).
    rr, cc = np.mgrid[0:48, 0:48].astype(float)
    seen = []
    for img, (tx, ty) in zip(I, parallax_offsets(views)):
        r, c = rr.copy(), cc.copy()
        for _ in range(10):
            hz = map_coordinates(h, [r, c], order=1, mode="nearest")
            r, c = rr - hz * ty, cc + hz * tx
        seen.append(map_coordinates(img, [r, c], order=1, mode="nearest"))
    I = np.stack(seen) / np.max(seen)
    nt = normals_from_height(h, periodic=False)
    inner = np.s_[6:-6, 6:-6]
    with_plx = fit(I, LIGHTS4, method="hfs", views=views)
    without = fit(I, LIGHTS4, method="hfs", views=views, params=HFSParams(parallax=False))
    e1 = angular_error_deg(with_plx.normals[inner], nt[inner])
    e0 = angular_error_deg(without.normals[inner], nt[inner])
    assert e1 < 0.6 * e0


def test_crop_and_size_set_the_working_grid(tmp_path):
    h, rho = bumps(48, seed=8)
    folder = write_set(tmp_path / "set", render(h, rho, LIGHTS4), [[35, 0], [35, 90], [40, 200], [30, 290]])
    res = recover(folder, images="all", crop=(4, 8, 40, 32), size=20)
    assert res.height.shape == (16, 20) and res.normals.shape == (16, 20, 3)
    assert res.info["crop"] == [4, 8, 40, 32] and res.info["size"] == [20, 16]
    with pytest.raises(InputError, match="crop"):
        recover(folder, images="all", crop=(40, 0, 20, 20))


def test_pcg_minimises_an_ill_conditioned_quadratic():
    from mitsuba_btf.recovery.cg import minimize_pcg
    rng = np.random.default_rng(3)
    d = np.geomspace(1e-2, 1e2, 200)
    b = rng.normal(size=200)
    res = minimize_pcg(lambda x: (0.5 * np.sum(d * x * x) - b @ x, d * x - b), np.zeros(200),
                       precond=1.0 / d, maxiter=50, ftol=1e-14)
    np.testing.assert_allclose(res.x, b / d, rtol=1e-6, atol=1e-8)
    assert res.nfev <= 2 * res.nit + 2


@pytest.fixture(scope="module")
def independent_sets(tmp_path_factory):
    """A relief rendered by the numpy renderer (not Mitsuba), matte and with a GGX lobe (α 0.15),
    frontal view, 12 lights: half for recovery, half held out to decide the glossy lobe."""
    from mitsuba_btf.materials import smooth_noise
    from mitsuba_btf.render import independent
    rng = np.random.default_rng(3)
    h = 2.0 * smooth_noise((40, 40), rng, 4.0)
    a = np.full((40, 40, 3), 0.5, np.float32)
    S = np.array([[0.0, 0.0, t, p] for t in (30.0, 45.0, 60.0) for p in (20.0, 110.0, 200.0, 290.0)])
    sets = {}
    for name, lobe in (("matte", None), ("glossy", independent.GGXLobe(alpha=0.15, weight=1.0, f0=0.04))):
        d = tmp_path_factory.mktemp("ind") / name
        write_sample_set(d, [independent.render(h, a, s, lobe=lobe) for s in S], S, rectified=True, material=name)
        sets[name] = load_sample_set(d)
    return sets, independent.normals(h)


def test_auto_gloss_keeps_the_lobe_only_where_held_out_images_want_it(independent_sets):
    from mitsuba_btf.recovery.from_samples import keeps_lobe
    sets, nt = independent_sets
    inner = np.s_[4:-4, 4:-4]

    def err(r):
        return angular_error_deg(r.normals[inner], nt[inner])

    matte = recover(sets["matte"], method="hfs")  # gloss="auto" by default
    g = matte.info["gloss"]
    assert g["mode"] == "auto" and not g["used"] and len(g["heldout_images"]) == 6 == len(matte.info["images"])
    assert not keeps_lobe(g["heldout_mse"]["lambert"], g["heldout_mse"]["gloss"])
    assert np.array_equal(matte.normals, recover(sets["matte"], method="hfs", gloss=False).normals)
    lam = recover(sets["glossy"], method="hfs", gloss=False)
    glo = recover(sets["glossy"], method="hfs")
    g = glo.info["gloss"]
    assert g["used"] and g["heldout_mse"]["gloss"] < 0.5 * g["heldout_mse"]["lambert"]
    assert g["alpha"] == pytest.approx(0.15, rel=0.3)
    assert err(glo) < 0.4 * err(lam) and err(lam) > 2.0  # the Lambertian fit tilts toward the highlights
    assert recover(sets["glossy"], method="ps").info["gloss"] is None  # hfs only
    with pytest.raises(InputError, match="^gloss: must be"):
        recover(sets["glossy"], method="hfs", gloss="yes")


@pytest.mark.parametrize("errors, mild, kept, weight", [
    ((1.0, 2.0, 0.5), True, True, 0.5),      # locked in (2× Lambert's): the mild fit predicts clearly better
    ((1.0, 2.0, 1.95), True, False, None),   # locked in, the mild fit only 2.5 % better: neither kept
    ((1.0, 2.0, 0.97), True, False, None),   # the mild fit is the candidate but gains 3 % on Lambert's
    ((1.0, 1.6, 0.9), True, True, 0.5),      # just over LOCKED_IN_RATIO (1.5)
    ((1.0, 1.5, 0.5), False, False, None),   # at the ratio: not locked in, no mild fit
    ((1.0, 0.5, 0.1), False, True, 0.02),    # the usual fit keeps the lobe; no mild fit
    ((1.0, 0.99, 0.1), False, False, None),  # the usual fit gains 1 % (GLOSS_MIN_GAIN 5 %): Lambertian
])
def test_auto_gloss_refits_the_lobe_at_the_mild_weight_where_it_locked_in(independent_sets, monkeypatch, errors,
                                                                        mild, kept, weight):
    """``gloss="auto"`` fits the Lambertian model and the glossy one at the set's outlier weight; only where
    the glossy fit has locked in (held-out error over LOCKED_IN_RATIO × the Lambertian one) is the lobe fitted
    again at MILD_OUTLIER_WEIGHT, and that fit is the glossy candidate where it predicts the held-out images
    GLOSS_MIN_GAIN better; the candidate is kept where it gains that much on the Lambertian fit.
    Each fit is told apart here by a factor on its albedo."""
    import dataclasses

    import mitsuba_btf.recovery.from_samples as P
    sets, _ = independent_sets
    n = P.auto_image_count(len(sets["matte"]))  # the images recovery fits
    L = np.array([[0.3, 0, 0.95], [0, 0.3, 0.95], [-0.3, 0, 0.95], [0, -0.3, 0.95], [0.2, 0.2, 0.96],
                  [-0.2, -0.2, 0.96]])[:n]
    base = fit(np.full((n, 40, 40), 0.5), L / np.linalg.norm(L, axis=1, keepdims=True),
               params=HFSParams(gloss=True), views=np.zeros((n, 2)))
    keys = [(False, 0.02), (True, 0.02), (True, P.MILD_OUTLIER_WEIGHT)]
    made, mse = [], {}

    def fake_fit(I, L, valid, method, params, views=None):
        key = (params.gloss, params.outlier_weight)
        made.append(key)
        k = keys.index(key) if key in keys else 0  # the last part's Lambertian fit at the mild weight
        f = dataclasses.replace(base, albedo=np.full(I.shape[1:], 1.0 + k))
        mse[id(f)] = errors[k]
        return f

    monkeypatch.setattr(P, "fit", fake_fit)
    monkeypatch.setattr(P, "prediction_error", lambda f, *a: mse[id(f)])
    r = recover(sets["matte"], method="hfs")
    g = r.info["gloss"]
    assert sorted(made) == sorted(keys if mild else keys[:2])
    assert g["used"] == kept and g.get("outlier_weight") == weight
    fits = {"0.02": errors[1], f"{P.MILD_OUTLIER_WEIGHT:g}": errors[2]} if mild else {"0.02": errors[1]}
    assert g["gloss_fits"] == fits
    candidate = 2 if mild and errors[2] < 0.95 * errors[1] else 1  # GLOSS_MIN_GAIN 5 %, written out
    assert g["heldout_mse"] == {"lambert": errors[0], "gloss": errors[candidate]}
    chosen = keys.index((True, weight)) if kept else 0
    ratio = r.albedo / recover(sets["matte"], method="hfs", gloss=False).albedo  # the fake Lambertian fit
    assert np.allclose(ratio, 1.0 + chosen)
    # A set whose own outlier weight is the mild one fits the glossy model once, locked in or not.
    made.clear()
    recover(sets["matte"], method="hfs", params=HFSParams(outlier_weight=P.MILD_OUTLIER_WEIGHT))
    assert sorted(made) == [(False, P.MILD_OUTLIER_WEIGHT), (True, P.MILD_OUTLIER_WEIGHT)]


def test_recover_cli_gloss_flag(independent_sets, tmp_path):
    sets, _ = independent_sets
    for flag, mode in (("on", "on"), ("off", None), ("auto", "auto")):
        r = run_cli("recover", sets["glossy"].root, tmp_path / flag, "--gloss", flag)
        assert r.returncode == 0, r.stderr
        g = json.loads((tmp_path / flag / "recover.json").read_text())["gloss"]
        assert (g or {}).get("mode") == mode and (g is None or g["used"])


def test_the_lobe_must_lower_the_held_out_error_by_a_margin():
    """Measured held-out errors (tuning materials): rough plastic's lobe is kept, the spurious
    lobes of plaster and pebbles (a 0.4-1.5 % lower error) are not."""
    from mitsuba_btf.recovery.from_samples import keeps_lobe
    assert keeps_lobe(0.008103, 0.006922)  # rough plastic, the demo's chain
    for lam, glo in ((0.00595, 0.00586), (0.00682, 0.00676), (0.0014402, 0.0014191)):  # plaster, pebbles
        assert not keeps_lobe(lam, glo)
    assert not keeps_lobe(0.001, 0.001) and keeps_lobe(0.001, 0.0009)


def _lambert_field(rng, tilt, lights, shape=(12, 12)):
    n = rng.normal(size=shape + (3,)) * [tilt, tilt, 0.0] + [0.0, 0.0, 1.0]
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rho = rng.uniform(0.3, 0.9, shape)
    return n, rho, rho[None] * np.einsum("hwc,kc->khw", n, lights)


def test_robust_photometric_stereo_leaves_out_a_shadowed_or_highlighted_image():
    """``ps-robust``: where a fifth of the pixels have one image in cast shadow (which image varies
    by pixel; 0.5 % noise on all), on a ring of four lights and on an irregular one, exactly those
    images are left out, and the normals come out where plain Woodham's are off; likewise a
    highlight in the brightest image of gently tilted pixels; noise alone (5 %) leaves nothing
    out; with three images it is Woodham."""
    from mitsuba_btf.recovery.photometric_stereo import woodham, woodham_robust
    rng = np.random.default_rng(21)

    def with_outliers(I, bad, value, noise=0.005):
        hit = np.zeros(I.shape, bool)
        np.put_along_axis(hit, bad[None], True, axis=0)
        hit &= (rng.random(I.shape[1:]) < 0.2)[None]
        J = I * (1.0 + noise * rng.standard_normal(I.shape))
        return np.where(hit, value(J), J), hit

    for az in ((10.0, 100.0, 190.0, 280.0), (10.0, 80.0, 200.0, 300.0)):
        L = angles_to_vector(np.array([40.0, 40.0, 40.0, 50.0]), np.array(az))
        n, rho, I = _lambert_field(rng, 0.25, L)
        assert np.all(I > 0.02)
        J, hit = with_outliers(I, rng.integers(0, 4, I.shape[1:]), lambda I: 0.02 * I)
        got = woodham_robust(J, L)
        want = woodham(J, L, (~hit).astype(float))  # the shadowed images left out, and only they
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        out = hit.any(0)
        assert angular_error_deg(got[0][out], n[out]) < 1.0 < 5.0 < angular_error_deg(woodham(J, L)[0][out], n[out])
        noisy = I * (1.0 + 0.05 * rng.standard_normal(I.shape))
        np.testing.assert_array_equal(woodham_robust(noisy, L)[0], woodham(noisy, L, np.ones_like(noisy))[0])
    L = angles_to_vector(np.full(4, 40.0), np.array([10.0, 100.0, 190.0, 280.0]))
    n, rho, I = _lambert_field(rng, 0.1, L)
    J, hit = with_outliers(I, np.argmax(I, axis=0), lambda I: I + 0.3)
    np.testing.assert_array_equal(woodham_robust(J, L)[0], woodham(J, L, (~hit).astype(float))[0])
    np.testing.assert_array_equal(woodham_robust(J[:3], L[:3])[0], woodham(J[:3], L[:3])[0])


def test_recover_offers_the_robust_photometric_stereo(independent_sets):
    sets, nt = independent_sets
    r = recover(sets["glossy"], method="ps-robust")
    assert r.info["method"] == "ps-robust" and r.info["params"] is None and r.info["gloss"] is None
    inner = np.s_[4:-4, 4:-4]
    assert angular_error_deg(r.normals[inner], nt[inner]) < angular_error_deg(
        recover(sets["glossy"], method="ps").normals[inner], nt[inner])


def test_auto_takes_half_the_set_between_four_and_sixteen_images():
    from mitsuba_btf.recovery.from_samples import auto_image_count
    assert [auto_image_count(n) for n in (3, 8, 9, 12, 31, 40, 205)] == [4, 4, 4, 6, 15, 16, 16]
