"""The templates' specular lobe (mitsuba_btf.synthesis.gloss): its fit, and its place in the synthesis."""

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (selects the variant)
from mitsuba_btf.directions import curet_conditions
from mitsuba_btf.errors import InputError
from mitsuba_btf.materials import smooth_noise
from mitsuba_btf.render import HeightFieldRenderer
from mitsuba_btf.synthesis.gloss import GlossLobe, _box_ls2, _fit_weights, _log_residual, fit_gloss, lobe_bsdf

ALPHAS = (0.05, 0.1, 0.2, 0.4)


@pytest.fixture(scope="module")
def relief():
    rng = np.random.default_rng(5)
    h = (1.5 * smooth_noise((40, 40), rng, 4.0)).astype(np.float32)
    albedo = np.clip(0.5 + 0.1 * smooth_noise((40, 40), rng, 2.0), 0, 1).astype(np.float32)
    settings = curet_conditions()[::4]
    return h, albedo, settings


def _photos(h, albedo, settings, lobe):
    r = HeightFieldRenderer(h, np.clip(albedo * lobe.diffuse_scale, 0, 1), lobe_bsdf(lobe),
                            albedo_key="diffuse_reflectance", spp=8)
    return [r.render(s, channels="gray", seed=11) for s in settings]


def test_fit_finds_the_lobe_that_made_the_images(relief):
    h, albedo, settings = relief
    truth = GlossLobe(alpha=0.1, specular=0.6, diffuse_scale=1.0, gain=0.0)
    lobe = fit_gloss(_photos(h, albedo, settings, truth), settings, h, albedo, alphas=ALPHAS, count=30, spp=4)
    assert lobe is not None
    assert lobe.alpha == 0.1
    assert lobe.specular == pytest.approx(0.6, rel=0.1)
    assert lobe.diffuse_scale == 1.0  # the albedo's level (DIFFUSE_RANGE)
    assert lobe.gain > 0.3
    # A free scale is still fitted where asked for.
    dim = GlossLobe(alpha=0.1, specular=0.6, diffuse_scale=0.8, gain=0.0)
    free = fit_gloss(_photos(h, albedo, settings, dim), settings, h, albedo, alphas=ALPHAS, count=30, spp=4,
                     diffuse_range=(0.5, 2.0))
    assert free.diffuse_scale == pytest.approx(0.8, rel=0.05) and free.specular == pytest.approx(0.6, rel=0.15)


def test_a_matte_material_keeps_lambertian_templates(relief):
    h, albedo, settings = relief
    matte = GlossLobe(alpha=0.1, specular=0.0, diffuse_scale=1.0, gain=0.0)
    assert fit_gloss(_photos(h, albedo, settings, matte), settings, h, albedo, alphas=ALPHAS, count=30,
                     spp=4) is None


def test_the_coat_is_never_fitted_stronger_than_a_clear_coat(relief):
    """Images brighter at the mirror settings than any physical coat makes: the weight stops at 1."""
    h, albedo, settings = relief
    over = GlossLobe(alpha=0.1, specular=3.0, diffuse_scale=1.0, gain=0.0)
    photos = _photos(h, albedo, settings, over)
    lobe = fit_gloss(photos, settings, h, albedo, alphas=ALPHAS, count=30, spp=4)
    assert lobe is not None and lobe.specular == pytest.approx(1.0)
    free = fit_gloss(photos, settings, h, albedo, alphas=ALPHAS, count=30, spp=4, specular_range=(0.0, np.inf))
    assert free.specular == pytest.approx(3.0, rel=0.15)  # the bound, not the data, stops it


def test_one_flash_the_relief_cannot_make_does_not_hide_the_gloss(relief):
    """Glazed facets flash at one mirror setting far brighter than the recovered relief can render.

    Squared differences let that one sample outweigh all the others and reject
    every lobe; log ratios still find the material glossy.
    """
    h, albedo, settings = relief
    truth = GlossLobe(alpha=0.1, specular=1.0, diffuse_scale=0.9, gain=0.0)
    photos = _photos(h, albedo, settings, truth)
    brightest = int(np.argmax([p.mean() for p in photos]))
    photos[brightest] = photos[brightest] * 20.0
    kw = dict(alphas=ALPHAS, count=30, spp=4)
    lobe = fit_gloss(photos, settings, h, albedo, **kw)
    assert lobe is not None and lobe.alpha <= 0.1 and lobe.specular == pytest.approx(1.0)
    assert fit_gloss(photos, settings, h, albedo, loss="squared", **kw) is None
    with pytest.raises(ValueError, match="loss"):
        fit_gloss(photos, settings, h, albedo, loss="huber", **kw)


def test_log_loss_weights_match_a_bounded_optimizer():
    from scipy.optimize import minimize
    rng = np.random.default_rng(1)
    for trial in range(20):
        D, S = rng.uniform(0.05, 1.0, 40), rng.uniform(0.0, 1.0, 40) ** 3
        obs = (rng.uniform(0.6, 1.5) * D + rng.uniform(0.0, 1.2) * S) * rng.lognormal(0, 0.1, 40)
        box = ((0.5, 2.0), (0.0, 1.0))
        kd, ks, r = _fit_weights(D, S, obs, "log", *box)
        assert box[0][0] <= kd <= box[0][1] and box[1][0] <= ks <= box[1][1]
        assert r == pytest.approx(float(_log_residual(kd * D + ks * S, obs)))
        best = min((minimize(lambda x: float(_log_residual(x[0] * D + x[1] * S, obs)), x0, bounds=box,
                             method="L-BFGS-B") for x0 in ([1.0, 0.5], [0.6, 0.1], [1.9, 0.9])),
                   key=lambda res: res.fun)
        assert r <= best.fun * (1 + 1e-3) + 1e-9, (trial, r, best.fun)
    # An unbounded coat over a fixed diffuse scale, with samples the lobe barely reaches (S near 0):
    # the grid must still cover the optimum, which a dense search finds.
    for trial in range(25):
        D = rng.uniform(0.05, 0.3, 40)
        S = rng.gamma(0.3, 1, 40) * rng.uniform(0, 1)
        S[rng.random(40) < 0.3] = 0
        obs = np.maximum(rng.uniform(0.7, 1.3) * D + rng.uniform(0, 1.5) * S + rng.normal(0, 0.01, 40), 0)
        kd, ks, r = _fit_weights(D, S, obs, "log", (1.0, 1.0), (0.0, np.inf))
        dense = np.linspace(0, 50, 20001)
        assert kd == 1.0 and r <= 1.01 * _log_residual(D + dense[:, None] * S, obs).min() + 1e-9, trial


def test_two_weight_box_least_squares_matches_scipy():
    from scipy.optimize import lsq_linear
    rng = np.random.default_rng(0)
    for trial in range(60):
        D, S = rng.random(50), rng.random(50)
        y = rng.normal(size=50) + rng.choice([-2, 0, 1, 3]) * D + rng.choice([-2, 0, 2]) * S
        box = [[(0.0, np.inf), (0.0, np.inf)], [(0.5, 2.0), (0.0, np.inf)], [(0.5, 2.0), (0.0, 1.0)]][trial % 3]
        a, b = _box_ls2(D, S, y, *box)
        ref = lsq_linear(np.stack([D, S], 1), y, bounds=([box[0][0], box[1][0]], [box[0][1], box[1][1]]),
                         tol=1e-12).x
        assert np.allclose([a, b], ref, atol=1e-6), trial


def test_synthesis_records_the_lobe_and_refuses_an_impossible_fit(tmp_path):
    from mitsuba_btf.render.capture import capture
    from mitsuba_btf.synthesis import synthesize_btf
    c = curet_conditions()
    cap = tmp_path / "cap"
    capture("roughplastic", cap, c[::12], size=24, seed=1, spp=2, progress=False)
    h = np.zeros((24, 24), np.float32)
    a = np.full((24, 24, 3), 0.5, np.float32)
    lobe = {"alpha": 0.2, "specular": 1.5, "diffuse_scale": 1.0, "gain": 0.5}
    common = dict(albedo=a, settings=c[:3], progress=False, block={"sizes": [5, 3], "hole_size": 3})
    btf = synthesize_btf(cap, h, tmp_path / "glossy.btf", template_gloss=lobe, **common)
    assert btf.meta["params"]["template_lobe"] == lobe
    plain = synthesize_btf(cap, h, tmp_path / "plain.btf", template_gloss=None, **common)
    assert "template_lobe" not in plain.meta["params"]
    assert not np.array_equal(btf.image_at(0), plain.image_at(0))  # the gains follow the glossy templates
    # "auto" without a recovery folder: Lambertian templates; True: a clear refusal.
    auto = synthesize_btf(cap, h, tmp_path / "auto.btf", **common)
    assert "template_lobe" not in auto.meta["params"]
    with pytest.raises(InputError, match="recovery folder"):
        synthesize_btf(cap, h, tmp_path / "true.btf", template_gloss=True, **common)
    assert not (tmp_path / "true.btf").exists()


def test_fit_on_a_recovery_folder_sees_the_gloss_of_a_glossy_capture_only(tmp_path):
    """A recovery folder holding the capture's true geometry, cropped and resized as recoveries are."""
    import json

    from mitsuba_btf.io.images import read_image, write_image
    from mitsuba_btf.io.samples import load_sample_set
    from mitsuba_btf.render.capture import capture
    from mitsuba_btf.synthesis.gloss import fit_gloss_to_recovery
    from skimage.transform import resize
    found = {}
    for material in ("roughplastic", "plaster"):
        cap = tmp_path / material
        capture(material, cap, curet_conditions()[::3], size=40, seed=2, spp=4, progress=False)
        rec = tmp_path / f"{material}_rec"
        rec.mkdir()
        h = read_image(cap / "truth" / "height.exr")
        h = h[..., 0] if h.ndim == 3 else h
        a = read_image(cap / "truth" / "albedo.exr")
        crop = (4, 2, 32, 24)  # x, y, w, h of the sample images, resized to 24 x 18 (not square)
        x0, y0, w, hh = crop
        write_image(rec / "height.exr", resize(h[y0:y0 + hh, x0:x0 + w], (18, 24), order=1) * 24 / 32)
        write_image(rec / "albedo.exr", resize(a[y0:y0 + hh, x0:x0 + w], (18, 24, 3), order=1))
        (rec / "recover.json").write_text(json.dumps({"size": [24, 18], "crop": list(crop)}))  # width, height
        found[material] = fit_gloss_to_recovery(load_sample_set(cap), rec, alphas=ALPHAS, count=30, spp=4)
    assert found["plaster"] is None
    lobe = found["roughplastic"]
    assert lobe is not None and lobe.alpha in (0.1, 0.2) and 0.5 < lobe.specular < 2.0
    with pytest.raises(InputError, match="recover"):
        fit_gloss_to_recovery(load_sample_set(tmp_path / "plaster"), tmp_path / "missing")
