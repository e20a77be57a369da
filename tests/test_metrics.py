"""Tests of mitsuba_btf.metrics: texture statistics and image comparisons."""

from __future__ import annotations

import numpy as np
import pytest

from mitsuba_btf import metrics as M


def blurred(n: int, sigma: float, seed: int) -> np.ndarray:
    """Periodic Gaussian-blurred noise, unit std."""
    rng = np.random.default_rng(seed)
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n), indexing="ij"))
    x = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(size=(n, n))) * np.exp(-2 * (np.pi * f * sigma) ** 2)))
    return (x - x.mean()) / x.std()


# ------------------------------------------------------------------ distances
def test_identical_images_have_zero_distance():
    a = blurred(96, 2.0, 0)
    d = M.texture_distances(a, a)
    assert set(d) == set(M.STATISTICS)
    for k, v in d.items():
        assert v == pytest.approx(0.0, abs=1e-12), k


def test_histogram_distance_is_wasserstein_in_image_units():
    a = blurred(64, 2.0, 1)
    assert M.texture_distances(a, a + 0.25)["histogram"] == pytest.approx(0.25, rel=1e-6)
    assert M.texture_distances(a, 3.0 * a)["histogram"] == pytest.approx(2.0 * np.abs(a).mean(), rel=1e-6)


def test_distances_separate_different_textures():
    # Two instances of one texture are closer than instances of two textures
    # with different feature sizes, for every spatial statistic.
    same = M.texture_distances(blurred(128, 2.0, 2), blurred(128, 2.0, 3))
    diff = M.texture_distances(blurred(128, 2.0, 2), blurred(128, 5.0, 4))
    for k in ("glcm", "lbp", "gabor"):
        assert diff[k] > 2.0 * same[k], (k, same[k], diff[k])


def test_distances_accept_precomputed_descriptions():
    a, b = blurred(64, 2.0, 5), blurred(64, 3.0, 6)
    d1 = M.texture_distances(a, b)
    d2 = M.texture_distances(M.describe(a), M.describe(b))
    assert d1 == pytest.approx(d2)


def test_lbp_flags_pixel_noise():
    # Faint pixel noise (10 % of the std) moves the LBP histogram far more
    # than drawing another instance of the same smooth texture does.
    a, b = blurred(128, 2.0, 7), blurred(128, 2.0, 17)
    noisy = a + 0.1 * np.random.default_rng(0).normal(size=a.shape)
    assert M.texture_distances(a, noisy)["lbp"] > 3.0 * M.texture_distances(a, b)["lbp"]
    h8, h16 = M.lbp_histograms(a)
    assert h8.shape == (10,) and h16.shape == (18,)
    assert h8.sum() == pytest.approx(1.0) and h16.sum() == pytest.approx(1.0)


def test_gabor_energies_scale_quadratically():
    a = blurred(64, 2.0, 8)
    e1, e2 = M.gabor_energies(a), M.gabor_energies(2.0 * a)
    assert e1.shape == (20,)
    np.testing.assert_allclose(e2, 4.0 * e1, rtol=1e-9)


# ------------------------------------------------------------------ autocorrelation
def test_autocorrelation_basics():
    a = blurred(64, 2.0, 9)
    ac = M.autocorrelation(a, max_lag=10)
    assert ac.shape == (21, 21)
    assert ac[10, 10] == pytest.approx(1.0)
    np.testing.assert_allclose(ac, ac[::-1, ::-1], atol=1e-9)  # symmetric in the lag


def test_autocorr_peak_detects_periodicity_and_tiling():
    x = np.arange(128)
    stripes = np.sin(2 * np.pi * x / 32.0)[None, :].repeat(128, axis=0)
    assert M.autocorr_peak(stripes, 24) > 0.95
    noise = np.random.default_rng(1).normal(size=(128, 128))
    assert M.autocorr_peak(noise, 24) < 0.1
    tile = blurred(48, 2.0, 10)
    tiled = np.tile(tile, (3, 3))
    assert M.autocorr_peak(tiled, 24) > 0.9
    assert M.autocorr_peak(blurred(144, 2.0, 11), 24) < 0.3
    assert M.autocorr_peak(np.full((64, 64), 2.0), 24) == 0.0
    with pytest.raises(ValueError, match="too small"):
        M.autocorr_peak(noise[:30, :30], 24)


# ------------------------------------------------------------------ verbatim copies
def test_verbatim_patch_fraction():
    ex = blurred(40, 2.0, 12).astype(np.float32)
    assert M.verbatim_patch_fraction(ex, ex, 7) == 1.0
    other = blurred(40, 2.0, 13).astype(np.float32)
    assert M.verbatim_patch_fraction(other, ex, 7) == 0.0
    # Left half copied, right half fresh: about the left windows match.
    out = np.concatenate([ex[:, :20], other[:, 20:]], axis=1)
    f = M.verbatim_patch_fraction(out, ex, 7)
    assert f == pytest.approx(14 / 34, abs=1e-9)  # windows starting at cols 0..13 of 0..33
    # A copied region elsewhere in the output (translated) still counts.
    moved = other.copy()
    moved[5:25, 8:28] = ex[10:30, 3:23]
    assert M.verbatim_patch_fraction(moved, ex, 7) == pytest.approx(14 * 14 / 34 ** 2)
    # -0.0 and 0.0 are the same height.
    z = np.zeros((10, 10), dtype=np.float32)
    assert M.verbatim_patch_fraction(-z, z, 7) == 1.0
    with pytest.raises(ValueError, match="patch"):
        M.verbatim_patch_fraction(ex, ex, 0)


# ------------------------------------------------------------------ stats dict
def test_texture_stats_contents():
    a = 5.0 + 2.0 * blurred(96, 2.0, 14)
    s = M.texture_stats(a)
    assert s["mean"] == pytest.approx(5.0, abs=1e-9)
    assert s["std"] == pytest.approx(2.0, rel=1e-9)
    assert s["quantiles"].shape == (7,) and np.all(np.diff(s["quantiles"]) >= 0)
    for k in ("glcm_contrast", "glcm_homogeneity", "glcm_correlation", "glcm_energy"):
        assert s[k].shape == (4,)
    # A smooth texture's co-occurrence correlation falls off with distance.
    assert s["glcm_correlation"][0] > s["glcm_correlation"][-1]
    assert len(s["lbp"]) == 2 and s["gabor"].shape == (20,)
    assert -1.0 <= s["autocorr_peak"] <= 1.0


@pytest.mark.parametrize("bad", [np.zeros(64), np.zeros((4, 4)), np.full((32, 32), np.nan),
                                 np.zeros((32, 32), dtype=complex)])
def test_bad_images_raise(bad):
    with pytest.raises(ValueError):
        M.texture_stats(bad)
    with pytest.raises(ValueError):
        M.texture_distances(bad, np.zeros((32, 32)))


# ------------------------------------------------------------------ PSNR / SSIM
def test_psnr_values():
    a = np.zeros((16, 16))
    b = a + 0.1
    assert M.psnr(a, b, peak=1.0) == pytest.approx(20.0)
    assert M.psnr(a, a) == float("inf")
    c = blurred(32, 2.0, 15)
    assert M.psnr(c, c + 0.01) > M.psnr(c, c + 0.1)
    with pytest.raises(ValueError, match="same shape"):
        M.psnr(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="peak"):
        M.psnr(a, b, peak=0.0)


def test_ssim_values():
    a = blurred(64, 2.0, 16)
    assert M.ssim(a, a) == pytest.approx(1.0)
    noisy = a + 0.5 * np.random.default_rng(2).normal(size=a.shape)
    assert M.ssim(a, noisy) < 0.9
    rgb = np.stack([a, a, a], axis=-1)
    assert M.ssim(rgb, rgb) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="7x7"):
        M.ssim(np.zeros((5, 5)), np.zeros((5, 5)))
