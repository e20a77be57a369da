"""The per-pixel relighting baselines of a fixed-view photo set (mitsuba_btf.relighting)."""

import numpy as np
import pytest

from mitsuba_btf import relighting as R


def _lights(n, rng):
    v = rng.normal(size=(n, 3)) * [0.4, 0.4, 0.1] + [0, 0, 1]
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("basis", R.BASES)
def test_each_model_predicts_exactly_the_photos_of_its_own_form(basis):
    rng = np.random.default_rng(1)
    L = _lights(9, rng)
    P = R.light_basis(L, basis).shape[1]
    coef = rng.uniform(0.2, 1.0, size=(P, 5, 6, 3))
    coef[2 if basis != "ptm" else 5] += 2.0  # every prediction positive: no clipping at 0
    photos = np.stack([np.tensordot(R.light_basis(l, basis)[0], coef, axes=1) for l in L])
    fit = R.fit_light_model(photos, L, basis)
    assert np.allclose(fit, coef, atol=1e-9)
    new = _lights(1, rng)[0]
    assert np.allclose(R.predict_light_model(fit, new, basis), np.tensordot(R.light_basis(new, basis)[0], coef, axes=1))


def test_the_bases_are_the_named_functions_of_the_light():
    l = np.array([[0.3, -0.2, np.sqrt(1 - 0.13)]])
    x, y, z = l[0]
    assert np.allclose(R.light_basis(l, "woodham"), [[x, y, z]])
    assert np.allclose(R.light_basis(l, "ambient"), [[x, y, z, 1]])
    assert np.allclose(R.light_basis(l, "ptm"), [[x * x, y * y, x * y, x, y, 1]])
    with pytest.raises(ValueError, match="basis must be one of"):
        R.light_basis(l, "sh")


def test_woodham_prediction_has_its_attached_shadow_and_fits_need_enough_photos():
    n = np.array([0.0, 0.0, 1.0])
    coef = np.broadcast_to(0.5 * n[:, None, None], (3, 2, 2))
    assert np.all(R.predict_light_model(coef, [0.0, 0.6, -0.8], "woodham") == 0)
    with pytest.raises(ValueError, match="at least 6 photos"):
        R.fit_light_model(np.ones((5, 2, 2)), _lights(5, np.random.default_rng(0)), "ptm")
    with pytest.raises(ValueError, match="4 images but 5 lights"):
        R.fit_light_model(np.ones((4, 2, 2)), _lights(5, np.random.default_rng(0)), "woodham")


def test_nearest_cosine_relights_the_nearest_photo_by_the_cosine_ratio():
    rng = np.random.default_rng(2)
    L = _lights(4, rng)
    normals = np.broadcast_to(np.array([0.1, 0.2, 0.97]) / np.linalg.norm([0.1, 0.2, 0.97]), (3, 4, 3))
    photos = rng.uniform(0.1, 1, size=(4, 3, 4, 3))
    new = L[2] + [0.02, -0.01, 0]
    new /= np.linalg.norm(new)
    got = R.nearest_cosine(photos, L, new, normals)
    ratio = (normals[0, 0] @ new) / (normals[0, 0] @ L[2])
    assert np.allclose(got, photos[2] * ratio)


def test_lambertian_and_the_least_squares_gain():
    alb = np.full((2, 3, 3), 0.5)
    n = np.broadcast_to([0.0, 0.0, 1.0], (2, 3, 3))
    assert np.allclose(R.lambertian(alb, n, [0.6, 0.0, 0.8]), 0.4)
    p = np.arange(1.0, 7.0).reshape(2, 3)
    mask = np.array([[True, False, True], [True, True, False]])
    t = 2.5 * p
    t[~mask] = 100.0  # outside the mask: ignored
    assert R.least_squares_gain(p, t, mask) == pytest.approx(2.5)
    assert R.least_squares_gain(np.zeros((2, 3)), t) == 1.0
