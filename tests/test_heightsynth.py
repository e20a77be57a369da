"""Tests of mitsuba_btf.heightsynth (paper Sec. 5): small sizes, self-made exemplars."""

from __future__ import annotations

import numpy as np
import pytest

from mitsuba_btf.heightsynth import DEFAULT_OPTIONS, HeightSynthResult, seam_pixels, synthesize_height


def smooth_field(n: int, sigma: float, seed: int, periodic: bool = False) -> np.ndarray:
    """Gaussian-blurred white noise, unit std; a crop of a larger field unless ``periodic``."""
    rng = np.random.default_rng(seed)
    m = n if periodic else 2 * n
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(m), np.fft.fftfreq(m), indexing="ij"))
    x = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(size=(m, m))) * np.exp(-2 * (np.pi * f * sigma) ** 2)))
    x = x[:n, :n]
    return ((x - x.mean()) / x.std()).astype(np.float32)


def stripes(n: int, period: float, seed: int = 0, noise: float = 0.0) -> np.ndarray:
    x = np.arange(n)
    img = np.sin(2 * np.pi * x / period)[None, :].repeat(n, axis=0)
    if noise:
        img = img + noise * np.random.default_rng(seed).normal(size=img.shape)
    return img.astype(np.float32)


# ------------------------------------------------------------------ API and shapes
def test_result_types_and_shapes():
    ex = smooth_field(40, 2.0, 1)
    r = synthesize_height(ex, 48, seed=3)
    assert isinstance(r, HeightSynthResult)
    assert r.height.shape == (48, 48) and r.height.dtype == np.float32
    assert r.coords.shape == (48, 48, 2) and r.coords.dtype == np.int32
    assert r.coords[..., 0].min() >= 0 and r.coords[..., 0].max() < 40
    assert r.coords[..., 1].min() >= 0 and r.coords[..., 1].max() < 40
    assert r.extra is None
    assert r.info["timings"]["total"] > 0 and r.info["levels"] >= 1
    assert r.info["seed"] == 3 and r.info["size"] == (48, 48)


@pytest.mark.parametrize("size", [(40, 56), (33, 17), (1, 1), (5, 3)])
def test_non_square_odd_and_tiny_sizes(size):
    ex = smooth_field(32, 2.0, 2)
    r = synthesize_height(ex, size, seed=0)
    assert r.height.shape == size
    assert r.coords.shape == size + (2,)
    assert np.all(np.isfinite(r.height))


def test_output_in_exemplar_units_and_range():
    # Heights are copied (and, on seams, convexly blended) from the exemplar:
    # never outside its range, and in its units (here ~1e3 offset, 1e-2 scale).
    ex = 1000.0 + 0.01 * smooth_field(40, 2.0, 5).astype(np.float64)
    r = synthesize_height(ex, 48, seed=1)
    assert ex.min() - 1e-3 <= r.height.min() and r.height.max() <= ex.max() + 1e-3
    assert abs(float(r.height.mean()) - 1000.0) < 0.01


def test_pure_copies_without_seam_blend():
    ex = smooth_field(40, 2.0, 6)
    r = synthesize_height(ex, 48, seed=2, seam_blend=0, seam_poisson=None, match_histogram=False)
    np.testing.assert_array_equal(r.height, ex[r.coords[..., 0], r.coords[..., 1]])


def test_seam_blend_only_touches_seams():
    ex = smooth_field(40, 2.0, 6)
    a = synthesize_height(ex, 48, seed=2, seam_blend=0, seam_poisson=None, match_histogram=False)
    b = synthesize_height(ex, 48, seed=2, seam_poisson=None, match_histogram=False)
    np.testing.assert_array_equal(a.coords, b.coords)
    rr, cc = a.coords[..., 0].astype(int), a.coords[..., 1].astype(int)
    coherent = np.zeros((48, 48), dtype=bool)
    # Pixels whose whole 5×5 window continues their patch must be untouched.
    ok_h = (rr[:, 1:] == rr[:, :-1]) & (cc[:, 1:] == cc[:, :-1] + 1)
    ok_v = (rr[1:, :] == rr[:-1, :] + 1) & (cc[1:, :] == cc[:-1, :])
    for i in range(2, 46):
        for j in range(2, 46):
            coherent[i, j] = ok_h[i - 2:i + 3, j - 2:j + 2].all() and ok_v[i - 2:i + 2, j - 2:j + 3].all()
    assert coherent.any()
    np.testing.assert_array_equal(a.height[coherent], b.height[coherent])


# ------------------------------------------------------------------ determinism
def test_deterministic_by_seed():
    ex = smooth_field(40, 2.0, 7)
    a = synthesize_height(ex, 48, seed=11)
    b = synthesize_height(ex, 48, seed=11)
    c = synthesize_height(ex, 48, seed=12)
    np.testing.assert_array_equal(a.coords, b.coords)
    np.testing.assert_array_equal(a.height, b.height)
    assert not np.array_equal(a.coords, c.coords)


# ------------------------------------------------------------------ tiling
def _wrap_vs_interior(h: np.ndarray) -> float:
    """Mean |difference| across the wrap seam over the mean |difference| of interior neighbours."""
    inner = np.concatenate([np.abs(np.diff(h, axis=1)).ravel(), np.abs(np.diff(h, axis=0)).ravel()])
    wrap = np.concatenate([np.abs(h[:, 0] - h[:, -1]), np.abs(h[0, :] - h[-1, :])])
    return float(wrap.mean() / inner.mean())


@pytest.mark.parametrize("levels", [1, 2])
def test_tileable_output_has_no_seam(levels):
    ex = smooth_field(48, 2.5, 8)  # not periodic itself
    ratios_tiled = [_wrap_vs_interior(synthesize_height(ex, 64, seed=s, tileable=True, levels=levels).height)
                    for s in range(3)]
    ratios_free = [_wrap_vs_interior(synthesize_height(ex, 64, seed=s, levels=levels).height) for s in range(3)]
    # Across the wrap seam a tileable output is as smooth as inside ...
    assert max(ratios_tiled) < 1.6, ratios_tiled
    # ... while a free output is not (so the statistic can detect a seam).
    assert min(ratios_free) > 2.5, ratios_free


def test_tileable_coordinates_wrap_coherently():
    # Under tiling, the pixel after the last column is the first column: a
    # good fraction of wrap-around neighbours continue the same patch.
    ex = smooth_field(48, 2.5, 9)
    r = synthesize_height(ex, 64, seed=0, tileable=True, seam_blend=0)
    rr, cc = r.coords[..., 0].astype(int), r.coords[..., 1].astype(int)
    wrap_coh = np.mean((rr[:, 0] == rr[:, -1]) & (cc[:, 0] == cc[:, -1] + 1))
    inner_coh = np.mean((rr[:, 1:] == rr[:, :-1]) & (cc[:, 1:] == cc[:, :-1] + 1))
    assert wrap_coh > 0.5 * inner_coh


# ------------------------------------------------------------------ periodic and constant exemplars
def _dominant_period(h: np.ndarray) -> tuple[float, float]:
    """Period (px) of the strongest horizontal frequency, and its share of the non-DC power."""
    spec = np.abs(np.fft.rfft(h - h.mean(axis=1, keepdims=True), axis=1)) ** 2
    p = spec.mean(axis=0)
    p[0] = 0.0
    k = int(np.argmax(p))
    return h.shape[1] / k, float(p[k] / p.sum())


@pytest.mark.parametrize("tileable, levels", [(False, 1), (True, 1), (False, 2), (True, 2)])
def test_periodic_exemplar_stays_periodic(tileable, levels):
    period = 8.0
    ex = stripes(48, period, noise=0.05)
    r = synthesize_height(ex, 64, seed=4, tileable=tileable, levels=levels)
    per, share = _dominant_period(r.height)
    assert abs(per - period) < 0.5
    assert share > 0.8, share
    # The stripes keep their phase across the whole width (not only locally):
    # each row correlates with a pure sinusoid of the same period.
    x = np.arange(64)
    for row in r.height[::16]:
        c = abs(np.corrcoef(row, np.sin(2 * np.pi * x / period))[0, 1])
        s = abs(np.corrcoef(row, np.cos(2 * np.pi * x / period))[0, 1])
        assert np.hypot(c, s) > 0.9


def test_constant_exemplar_gives_constant_output():
    ex = np.full((24, 30), 3.25, dtype=np.float64)
    r = synthesize_height(ex, (40, 20), seed=0)
    assert np.all(r.height == np.float32(3.25))


# ------------------------------------------------------------------ extra channels
def test_extra_channels_follow_coordinates_exactly():
    ex = smooth_field(40, 2.0, 10)
    rng = np.random.default_rng(0)
    albedo = rng.random((40, 40, 3)).astype(np.float32)
    labels = rng.integers(0, 1000, size=(40, 40))
    r = synthesize_height(ex, 56, seed=5, extra=[albedo, labels])
    assert len(r.extra) == 2
    rows, cols = r.coords[..., 0], r.coords[..., 1]
    assert r.extra[0].shape == (56, 56, 3) and r.extra[0].dtype == albedo.dtype
    np.testing.assert_array_equal(r.extra[0], albedo[rows, cols])
    np.testing.assert_array_equal(r.extra[1], labels[rows, cols])
    # A single array is accepted too.
    r1 = synthesize_height(ex, 56, seed=5, extra=albedo)
    np.testing.assert_array_equal(r1.extra[0], r.extra[0])


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("bad, msg", [
    (np.zeros(64), "2-D"),
    (np.zeros((32, 32, 3)), "2-D"),
    (np.zeros((15, 40)), "at least 16x16"),
    (np.full((32, 32), np.nan), "NaN or infinite"),
    (np.where(np.eye(32) > 0, np.inf, 0.0), "NaN or infinite"),
    (np.zeros((32, 32), dtype=complex), "real-valued"),
    (np.zeros((32, 32), dtype=bool), "real-valued"),
    (np.array([["a"] * 32] * 32), "real-valued"),
])
def test_bad_exemplar_raises(bad, msg):
    with pytest.raises(ValueError, match=msg):
        synthesize_height(bad, 32)


@pytest.mark.parametrize("size", [0, -4, (0, 8), (8, -1), 8.0, (8, 8, 8), "64", True, (8.5, 8)])
def test_bad_size_raises(size):
    with pytest.raises(ValueError, match="size"):
        synthesize_height(smooth_field(32, 2.0, 0), size)


def test_bad_extra_seed_and_options_raise():
    ex = smooth_field(32, 2.0, 0)
    with pytest.raises(ValueError, match="extra"):
        synthesize_height(ex, 32, extra=np.zeros((31, 32, 3)))
    with pytest.raises(ValueError, match="extra"):
        synthesize_height(ex, 32, extra=[np.zeros((32, 32)), np.zeros(32)])
    with pytest.raises(ValueError, match="seed"):
        synthesize_height(ex, 32, seed=1.5)
    with pytest.raises(ValueError, match="unknown option"):
        synthesize_height(ex, 32, radious=3)
    with pytest.raises(ValueError, match="k must be"):
        synthesize_height(ex, 32, k=0)
    with pytest.raises(ValueError, match="levels"):
        synthesize_height(ex, 32, levels=0)


def test_default_options_are_all_accepted():
    ex = smooth_field(32, 2.0, 0)
    r = synthesize_height(ex, 32, **DEFAULT_OPTIONS)
    assert r.info["options"] == DEFAULT_OPTIONS


def test_integer_exemplar_is_accepted():
    ex = (smooth_field(32, 2.0, 3) * 100).astype(np.int16)
    r = synthesize_height(ex, 24, seed=0, seam_blend=0, seam_poisson=None, match_histogram=False)
    np.testing.assert_array_equal(r.height, ex[r.coords[..., 0], r.coords[..., 1]].astype(np.float32))


def test_multilevel_and_periodic_exemplar_options():
    ex = smooth_field(64, 2.0, 4, periodic=True)
    r = synthesize_height(ex, 64, seed=0, levels=2, exemplar_periodic=True)
    assert r.info["levels"] == 2 and r.height.shape == (64, 64)
    assert r.info["exemplar_level_shapes"] == [(32, 32), (64, 64)]


def _one_and_two_patches(n: int = 40):
    """An exemplar, a coherent coordinate map, and the same with its right half from elsewhere (a seam)."""
    ex = smooth_field(64, 2.0, 4).astype(np.float64)
    rr, cc = np.mgrid[0:n, 0:n]
    one = np.stack([rr + 3, cc + 5], -1)
    two = one.copy()
    two[:, n // 2:, 0] += 11
    return ex, one, ex[one[..., 0], one[..., 1]], two, ex[two[..., 0], two[..., 1]]


@pytest.mark.parametrize("tileable", [False, True])
def test_seam_gradient_fix_keeps_patches_and_removes_steps(tileable):
    from mitsuba_btf.heightsynth._core import seam_gradient_fix
    ex, one, h, two, h2 = _one_and_two_patches()
    n = one.shape[0]
    # One coherent patch: nothing to fix (the differences already agree).
    out = seam_gradient_fix(ex, one, h, 0.01, tileable=False)
    assert np.allclose(out, h, atol=1e-5)
    # Two patches side by side, the right one from elsewhere: a step between them.
    out = seam_gradient_fix(ex, two, h2, 0.01, tileable=tileable)
    step_before = np.abs(h2[:, n // 2] - h2[:, n // 2 - 1]).mean()
    step_after = np.abs(out[:, n // 2] - out[:, n // 2 - 1]).mean()
    want = np.abs(0.5 * ((ex[two[:, n // 2 - 1, 0], two[:, n // 2 - 1, 1] + 1] - ex[two[:, n // 2 - 1, 0], two[:, n // 2 - 1, 1]])
                         + (ex[two[:, n // 2, 0], two[:, n // 2, 1]] - ex[two[:, n // 2, 0], two[:, n // 2, 1] - 1]))).mean()
    assert step_after < 0.5 * step_before and step_after < want + 0.25 * step_before
    if not tileable:  # (tiled, this map also has seams all along the wrap-around borders)
        # Far from the seam the patches keep their shape.
        far = out[:, n // 4] - h2[:, n // 4]
        assert np.ptp(far) < 0.2 * step_before


@pytest.mark.parametrize("tileable", [False, True])
def test_seam_curvature_fix_keeps_patches_and_copies_source_curvature(tileable):
    from mitsuba_btf.heightsynth._core import seam_curvature_fix
    ex, one, h, two, h2 = _one_and_two_patches()
    n = one.shape[0]
    if not tileable:
        # One coherent patch: its own curvatures everywhere, so nothing moves
        # but a little near the borders (where the solver's extension begins).
        d = seam_curvature_fix(ex, one, h, 0.01, tileable=False) - h
        assert np.abs(d[3:-3, 3:-3]).max() < 0.1 * ex.std() and np.abs(d).mean() < 0.05 * ex.std()
    out = seam_curvature_fix(ex, two, h2, 0.01, tileable=tileable).astype(np.float64)
    s = n // 2
    step_before = np.abs(h2[:, s] - h2[:, s - 1]).mean()
    # The step becomes a slope of the size the patches' own slopes have ...
    slope = np.abs(np.diff(h2, axis=1)[:, s + 2:s + 8]).mean()
    assert np.abs(out[:, s] - out[:, s - 1]).mean() < min(0.5 * step_before, 2.0 * slope + 0.1 * step_before)
    # ... and the second difference across the seam is a source's, not a kink.
    d2_out = np.abs(out[:, s - 1] - 2 * out[:, s] + out[:, s + 1]).mean()
    d2_copy = np.abs(h2[:, s - 1] - 2 * h2[:, s] + h2[:, s + 1]).mean()
    assert d2_out < 0.3 * d2_copy
    if not tileable:  # far from the seam (and the borders) the patches keep their shape
        far = out[3:-3, n // 4] - h2[3:-3, n // 4]
        assert np.ptp(far) < 0.2 * step_before


def test_match_histogram_is_monotone_onto_the_exemplar_values():
    from mitsuba_btf.heightsynth._core import match_histogram
    rng = np.random.default_rng(0)
    ex = rng.gamma(2.0, size=(30, 30))
    h = rng.normal(size=(50, 40)).astype(np.float32)
    out = match_histogram(h, ex)
    assert out.shape == h.shape and out.dtype == np.float32
    # Same order as the input (ordinal statistics such as LBP are unchanged) ...
    o = np.argsort(h.ravel(), kind="stable")
    assert np.all(np.diff(out.ravel()[o]) >= 0)
    # ... and the values are the exemplar's quantiles.
    tol = 1e-6 * np.ptp(ex)
    assert abs(np.median(out) - np.median(ex)) < 0.02 and out.min() >= ex.min() - tol and out.max() <= ex.max() + tol
    assert abs(out.mean() - ex.mean()) < 0.02 and abs(out.std() - ex.std()) < 0.05 * ex.std()


def test_default_output_has_the_exemplar_histogram():
    ex = smooth_field(40, 2.0, 6).astype(np.float64) ** 3  # skewed values
    r = synthesize_height(ex, 64, seed=0)
    q = np.quantile(ex, [0.05, 0.25, 0.5, 0.75, 0.95])
    np.testing.assert_allclose(np.quantile(r.height, [0.05, 0.25, 0.5, 0.75, 0.95]), q, atol=0.02 * ex.std())


def test_seam_poisson_option_is_validated():
    with pytest.raises(ValueError, match="seam_poisson"):
        synthesize_height(smooth_field(32, 2.0, 0), 24, seam_poisson=-1.0)
    with pytest.raises(ValueError, match="seam_order"):
        synthesize_height(smooth_field(32, 2.0, 0), 24, seam_order=3)


# ------------------------------------------------------------------ detrend (recovered fields of curved objects)
def _quadric(n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n] / (n - 1) * 2 - 1
    return 12.0 * (x ** 2 + 0.5 * y ** 2 - 0.3 * x * y) + 3.0 * x


def test_polynomial_trend_is_exact_on_polynomials_and_validated():
    from mitsuba_btf.heightsynth import polynomial_trend
    q = _quadric(40)
    np.testing.assert_allclose(polynomial_trend(q, 2), q, atol=1e-9)
    assert np.ptp(q - polynomial_trend(q, 1)) > 1.0  # a plane cannot take a quadric out
    with pytest.raises(ValueError, match="detrend"):
        synthesize_height(smooth_field(32, 2.0, 0), 24, detrend=-1)
    with pytest.raises(ValueError, match="detrend"):  # beyond a trend: it would fit the texture itself
        synthesize_height(smooth_field(32, 2.0, 0), 24, detrend=9)
    with pytest.raises(ValueError, match="needs at least"):
        polynomial_trend(smooth_field(16, 2.0, 0), 8)
    with pytest.raises(ValueError, match="NaN"):
        polynomial_trend(np.full((20, 20), np.nan), 1)


def test_detrend_synthesizes_the_mesostructure_not_the_object_shape():
    """A texture on a large quadric: without detrend, patches of the slope are stitched into
    creases (high-pass energy well above the texture's); with it, the output is the texture."""
    from scipy.ndimage import gaussian_filter
    tex = smooth_field(48, 2.0, 7).astype(np.float64)

    def highpass(a):
        a = np.asarray(a, dtype=np.float64)
        return float((a - gaussian_filter(a, 3, mode="wrap")).std())

    plain = synthesize_height(tex + _quadric(48), 64, seed=1, tileable=True)
    meso = synthesize_height(tex + _quadric(48), 64, seed=1, tileable=True, detrend=2)
    assert highpass(plain.height) > 1.6 * highpass(tex)
    assert 0.7 * highpass(tex) < highpass(meso.height) < 1.2 * highpass(tex)
    assert abs(meso.height.std() - tex.std()) < 0.25 * tex.std()
    assert meso.info["detrend"] == 2 and meso.info["trend_std"] > 3 * tex.std()
    assert plain.info["trend_std"] == 0.0


def test_synth_height_cli(tmp_path):
    from conftest import run_cli
    from mitsuba_btf.io.images import read_image, write_image
    tex = smooth_field(40, 2.0, 3)
    write_image(tmp_path / "h.exr", (tex + _quadric(40)).astype(np.float32))
    write_image(tmp_path / "a.exr", np.random.default_rng(0).random((40, 40, 3)).astype(np.float32))
    r = run_cli("synth-height", tmp_path / "h.exr", tmp_path / "o.exr", "--size", "48", "--tileable", "--detrend", "2",
                "--albedo", tmp_path / "a.exr", "--albedo-out", tmp_path / "oa.exr", "--coords-out", tmp_path / "c.exr")
    assert r.returncode == 0, r.stderr
    h, a, c = (read_image(tmp_path / f) for f in ("o.exr", "oa.exr", "c.exr"))
    assert h.shape[:2] == a.shape[:2] == c.shape[:2] == (48, 48)
    assert float(np.std(h)) < 2 * float(tex.std())  # the quadric (std ~5) was taken out
    for bad in ("-1", "50"):
        r = run_cli("synth-height", tmp_path / "h.exr", tmp_path / "p.exr", "--detrend", bad)
        assert r.returncode == 2 and "detrend" in r.stderr and "Traceback" not in r.stderr
        assert not (tmp_path / "p.exr").exists()


def test_detail_spread_tells_a_material_patch_from_a_mixed_sample():
    from mitsuba_btf.heightsynth import STATIONARY_DETAIL_SPREAD, detail_spread, polynomial_trend
    from mitsuba_btf.materials import generate
    # Seeds other than the 0-3 the threshold was read from.
    for name in ("roughplastic", "plaster", "pebbles", "terrycloth"):
        h = generate(name, 128, 17).height
        assert detail_spread(h - polynomial_trend(h, 2)) < STATIONARY_DETAIL_SPREAD / 2, name
    # A sample that is half smooth and half rough material.
    rough = generate("terrycloth", 128, 5).height
    smooth = generate("plaster", 128, 5).height
    mixed = np.concatenate([smooth[:, :64] / smooth.std(), rough[:, 64:] / rough.std()], axis=1)
    assert detail_spread(mixed) > STATIONARY_DETAIL_SPREAD
    assert detail_spread(3.0 * mixed + 7.0) == pytest.approx(detail_spread(mixed))  # scale free
    assert detail_spread(np.full((64, 64), 2.5)) == 0.0
    for bad, kw in ((np.zeros((16, 64)), {}), (np.zeros(64), {}), (np.zeros((64, 64)), {"tiles": 1}),
                    (np.zeros((64, 64)), {"sigma_px": 0}), (np.full((64, 64), np.nan), {})):
        with pytest.raises(ValueError):
            detail_spread(bad, **kw)


def test_most_uniform_square_finds_the_material_in_a_mixed_sample():
    from mitsuba_btf.heightsynth import STATIONARY_DETAIL_SPREAD, detail_spread, most_uniform_square
    from mitsuba_btf.materials import generate
    rough = generate("terrycloth", 96, 4).height
    mixed = rough.copy()
    mixed[:, 60:] = generate("plaster", 96, 4).height[:, 60:] * 0.1  # a smooth strip on the right
    r, c, spread = most_uniform_square(mixed, 56, step=4)
    assert c + 56 <= 60 + 56 // 8 and spread < STATIONARY_DETAIL_SPREAD  # at most a sliver of the strip
    assert most_uniform_square(mixed, 96) == (0, 0, pytest.approx(detail_spread(mixed)))
    for side, step in ((31, None), (97, None), (48.0, None), (48, 0)):
        with pytest.raises(ValueError):
            most_uniform_square(mixed, side, step)


def test_seam_pixels_marks_both_sides_of_a_patch_break_only():
    # Two patches side by side: columns 0-3 copy exemplar columns 10-13, columns 4-7 copy 40-43.
    rr, cc = np.meshgrid(np.arange(6) + 5, np.arange(8), indexing="ij")
    coords = np.stack([rr, np.where(cc < 4, cc + 10, cc + 36)], axis=-1)
    seam = seam_pixels(coords)
    assert seam.shape == (6, 8)
    assert seam[:, 3].all() and seam[:, 4].all()
    assert not seam[:, [0, 1, 2, 5, 6, 7]].any()  # the image border is not a seam
    # A vertical break inside one column: rows 0-2 and 3-5 come from unrelated rows.
    coords[3:, :, 0] += 50
    seam = seam_pixels(coords)
    assert seam[2:4, 0].all() and not seam[[0, 1, 4, 5], 0].any()
    # One continuous patch has no seam.
    assert not seam_pixels(np.stack([rr, cc], axis=-1)).any()


@pytest.mark.parametrize("material", ["pebbles", "plaster", "terrycloth", "roughplastic"])
def test_synthesis_beats_noise_and_tiling_baselines_against_a_second_instance(material):
    """Texture statistics against another instance of the material, beside two wrong syntheses.

    White noise with the exemplar's values has its histogram but none of its
    structure; a tiling has the structure but repeats the exemplar verbatim.
    Measured (96² exemplar, 160² output): GLCM ours 0.05–0.14 vs tiled
    0.07–0.17 vs noise 0.17–0.48; verbatim 7×7 windows ours 0.00, tiled 0.92.
    """
    from mitsuba_btf.materials import generate
    from mitsuba_btf.metrics import texture_distances, verbatim_patch_fraction
    ex = generate(material, 96, 0).height
    other = generate(material, 160, 1).height
    out = synthesize_height(ex, 160, seed=0).height
    noise = np.random.default_rng(0).permutation(np.resize(ex.ravel(), 160 * 160)).reshape(160, 160)
    tiled = np.tile(ex, (2, 2))[:160, :160]
    d = {k: texture_distances(v, other) for k, v in (("ours", out), ("noise", noise), ("tiled", tiled))}
    for stat in ("glcm", "lbp", "gabor"):
        assert d["ours"][stat] < 0.5 * d["noise"][stat], stat
    assert d["ours"]["glcm"] < d["tiled"]["glcm"]
    assert verbatim_patch_fraction(out, ex) < 0.2 < 0.9 < verbatim_patch_fraction(tiled, ex)
