"""BTF synthesis (paper Sec. 6): block copy, references and warps, blending, the resumable driver."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (selects the variant)
from mitsuba_btf.directions import curet_conditions, isotropic_distance, regular_grid, setting_distance
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.io.images import to_gray
from mitsuba_btf.io.samples import load_sample_set
from mitsuba_btf.synthesis import (BlockCopyParams, ReferenceIndex, block_copy, choose_references,
                                   quadrilinear_choices, synthesize_btf, synthesize_image, warp_reference)
from mitsuba_btf.synthesis.baselines import quilt
from mitsuba_btf.synthesis.blockcopy import _resolve_conflicts, chromaticity, equalize
from mitsuba_btf.report.plates import lights_plate, stages_figure
from mitsuba_btf.synthesis.reference import warped_setting

ROOT = Path(__file__).resolve().parents[1]
SMALL = BlockCopyParams(sizes=(9, 5), hole_size=3)


def _texture(n=48, seed=0):
    """A periodic colour texture with features at several scales."""
    from mitsuba_btf.materials import smooth_noise
    rng = np.random.default_rng(seed)
    base = np.stack([smooth_noise((n, n), rng, s) for s in (1.0, 2.0, 4.0)], -1)
    return (0.3 + 0.1 * base).astype(np.float32)


def _samples_and_height(capture_set):
    """The capture's sample set and its true height field ``(H, W)``."""
    from mitsuba_btf.io.images import read_image
    h = read_image(capture_set / "truth" / "height.exr")
    return load_sample_set(capture_set), (h[..., 0] if h.ndim == 3 else h)


@pytest.fixture(scope="module")
def capture_set(tmp_path_factory):
    """A 32² plaster capture at 24 CUReT conditions (and its truth)."""
    from mitsuba_btf.render.capture import capture
    c = curet_conditions()
    keep = np.random.default_rng(3).choice(len(c), 24, replace=False)
    out = tmp_path_factory.mktemp("cap") / "plaster"
    capture("plaster", out, c[np.sort(keep)], size=32, seed=1, spp=4, progress=False)
    return out


# ----------------------------------------------------------------------------- block copy
def test_equalize_is_a_monotone_cdf_with_ties_kept():
    a = np.array([[0.0, 0.0, 1.0], [5.0, 2.0, 0.0]], np.float32)
    e = equalize(a)
    assert e[0, 0] == e[0, 1] == e[1, 2]                      # ties stay tied
    order = np.argsort(a.ravel(), kind="stable")
    assert np.all(np.diff(e.ravel()[order]) >= 0)              # monotone
    assert 0 < e.min() and e.max() < 1
    assert np.isclose(e.mean(), 0.5)                          # mid-ranks of a CDF average 1/2


@pytest.mark.parametrize("shift", [(0, 0), (7, -12)])
def test_block_copy_recovers_a_shifted_copy_exactly(shift):
    """Template = gray of the reference, shifted: every block's exact match is the shifted
    position (SSD 0), so the output must be the shifted colour reference, pixel for pixel."""
    ref = _texture()
    tpl = np.roll(to_gray(ref), shift, axis=(0, 1))
    res = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL, np.random.default_rng(0))
    assert np.array_equal(res.image, np.roll(ref, shift, axis=(0, 1)))
    assert res.stats["passes"] >= 1 and res.stats["blocks"][9] + res.stats["blocks"][5] > 0


def test_block_copy_pixels_come_from_the_reference():
    ref, other = _texture(48, 0), _texture(40, 5)
    res = block_copy(to_gray(other), ReferenceIndex(ref, params=SMALL, periodic=True), SMALL,
                     np.random.default_rng(1), trace=True)
    assert res.image.shape == (40, 40, 3) and not np.isnan(res.image).any()
    r, c = res.source[..., 0], res.source[..., 1]
    assert np.array_equal(res.image, ref[r, c])
    # Stages: coverage only grows, holes are filled at the end, hole pixels are labelled.
    cov = [float(np.mean(~np.isnan(res.stages[k]).any(-1))) for k in ("priority", "blocks", "hole_filling", "final")]
    assert cov == sorted(cov) and cov[-1] == 1.0 and cov[1] < 1.0
    assert 0 < res.stats["covered_before_holes"] < 1
    assert set(np.unique(res.size_map)) <= {9, 5, 3} and (res.size_map == 3).any()


def test_non_periodic_reference_blocks_stay_inside_the_valid_region():
    ref = _texture(48, 2)
    valid = np.zeros((48, 48), bool)
    valid[8:40, 8:40] = True
    res = block_copy(to_gray(_texture(32, 9)), ReferenceIndex(ref, valid, SMALL, periodic=False), SMALL)
    assert valid[res.source[..., 0], res.source[..., 1]].all()


def test_conflict_resolution_leaves_no_overlap():
    rng = np.random.default_rng(0)
    ctr = rng.integers(0, 60, (300, 2))
    size = rng.choice([3, 5, 9, 13], 300)
    rank = rng.permutation(300)
    keep = _resolve_conflicts(ctr, size, rank)
    k = np.nonzero(keep)[0]
    assert 0 < len(k) < 300
    d = np.abs(ctr[k, None] - ctr[None, k]).max(-1)
    reach = (size[k, None] + size[None, k]) // 2 - 1
    np.fill_diagonal(d, 10 ** 6)
    assert np.all(d > reach)
    top = int(np.argmax(rank))
    assert keep[top]  # the highest priority proposal always stays
    # A proposal is dropped only for a higher-ranked one its block overlaps.
    dall = np.abs(ctr[:, None] - ctr[None, :]).max(-1)
    hits = (dall <= (size[:, None] + size[None, :]) // 2 - 1) & (rank[None, :] > rank[:, None])
    assert np.all(hits[~keep].any(axis=1))
    # At the boundary: blocks of 5 and 5 overlap 4 pixels apart, not 5; of 9 and 5, 6 and 7.
    for a, b, d, both in ((5, 5, 4, False), (5, 5, 5, True), (9, 5, 6, False), (9, 5, 7, True)):
        k2 = _resolve_conflicts(np.array([[20, 20], [20 + d, 20 - d // 2]]), np.array([a, b]), np.array([1, 0]))
        assert list(k2) == [True, both]


def test_dct_basis_is_orthonormal_dct_ii():
    from mitsuba_btf.synthesis.blockcopy import dct_basis
    for n, k in ((5, 3), (9, 9), (8, 20)):
        B = dct_basis(n, k).astype(np.float64)
        assert B.shape == (n, min(n, k))
        np.testing.assert_allclose(B.T @ B, np.eye(min(n, k)), atol=1e-6)
        x = np.arange(n) + 0.5
        np.testing.assert_allclose(B[:, 1], np.sqrt(2 / n) * np.cos(np.pi * x / n), atol=1e-6)
    assert dct_basis(5, 3).dtype == np.float32


def test_block_copy_is_deterministic_for_a_seed_and_varies_with_it():
    ref = _texture()
    tpl = to_gray(_texture(48, 4))
    ri = ReferenceIndex(ref, params=SMALL, periodic=True)
    a = block_copy(tpl, ri, SMALL, np.random.default_rng(3)).image
    b = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL, np.random.default_rng(3)).image
    c = block_copy(tpl, ri, SMALL, np.random.default_rng(4)).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_template_guides_the_copy():
    """Block copy follows the template: a reference copied against a template that shows a
    different (rolled) arrangement ends up closer to that arrangement than to the reference."""
    ref = _texture(48, 1)
    target = np.roll(ref, (13, 21), axis=(0, 1))
    tpl = to_gray(target) * 3.0 + 0.2  # another contrast: equalization has to undo it
    out = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL).image
    assert np.abs(out - target).mean() < 0.2 * np.abs(ref - target).mean()


def test_spatial_term_prefers_the_same_position():
    ref = _texture(48, 1)
    p = BlockCopyParams(sizes=(9, 5), hole_size=3, spatial_weight=1.0)
    out = block_copy(to_gray(_texture(48, 8)), ReferenceIndex(ref, params=p, periodic=True), p)
    rr, cc = np.mgrid[0:48, 0:48]
    d = np.hypot(out.source[..., 0] - rr, out.source[..., 1] - cc)
    assert np.median(d) <= 1.0


def test_anchor_pulls_blocks_to_the_coordinate_map_and_not_without_weight():
    """Template = the reference shifted by (7, -12), anchor = a map shifted by (-5, 9) of a
    larger output grid: without the spatial term every block copies the exact match (the
    shift); with it, blocks copy the anchored source even though it matches worse."""
    ref = _texture(48, 2)
    H = W = 60  # the output grid differs from the reference's: only the anchor relates them
    rr, cc = np.mgrid[0:H, 0:W]
    tpl = to_gray(ref)[(rr - 7) % 48, (cc + 12) % 48]
    anchor = np.stack([(rr + 5) % 48, (cc - 9) % 48], -1).astype(np.float64)
    free = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL, anchor=anchor)
    assert np.mean((free.source[..., 0] == (rr - 7) % 48) & (free.source[..., 1] == (cc + 12) % 48)) > 0.75  # all but the border
    p = BlockCopyParams(sizes=(9, 5), hole_size=3, spatial_weight=1.0)
    pulled = block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p, anchor=anchor)
    d = np.abs(pulled.source - anchor)
    d = np.minimum(d, 48 - d)
    assert np.mean(d.max(-1) <= 1) > 0.9, np.mean(d.max(-1) <= 1)
    with pytest.raises(ValueError, match="anchor must have shape"):
        block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p, anchor=anchor[:-1])


def test_colour_term_copies_blocks_of_the_target_colour():
    """Two halves of one gray texture, tinted blue and orange at equal luminance: matching gray
    alone takes blocks from both; with the colour term, blocks for an orange target come from
    the orange half (and the output is orange)."""
    from mitsuba_btf.synthesis.blockcopy import chromaticity
    g = _texture(48, 3)[..., 0]
    blue, orange = np.array([0.5, 0.8, 1.6]), np.array([1.5, 0.8, 0.35])
    blue, orange = blue / to_gray(blue[None, None])[0, 0], orange / to_gray(orange[None, None])[0, 0]
    ref = (g[..., None] * np.where((np.arange(48) < 24)[None, :, None], blue, orange)).astype(np.float32)
    tpl = np.roll(g, (5, 7), axis=(0, 1))
    want = np.broadcast_to(chromaticity(orange[None, None].astype(np.float32)), (48, 48, 2))
    p = BlockCopyParams(sizes=(9, 5), hole_size=3, colour_weight=3.0)
    plain = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL)
    tinted = block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p, chroma=want)
    assert 0.25 < np.mean(plain.source[..., 1] >= 24) < 0.75
    assert np.mean(tinted.source[..., 1] >= 24) > 0.9
    assert np.abs(chromaticity(tinted.image) - want).mean() < 0.3 * np.abs(chromaticity(plain.image) - want).mean()
    with pytest.raises(ValueError, match="chroma"):
        block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p)


# ----------------------------------------------------------------------------- references and warps
def _eq6_brute(t, s, beta):
    """Eq. 6 written out again: angle differences in radians, azimuths wrapped to (-pi, pi]."""
    d = np.radians(np.asarray(s, float) - np.asarray(t, float))
    wrap = lambda x: np.angle(np.exp(1j * x))  # noqa: E731
    return np.sqrt(d[:, 0] ** 2 + wrap(d[:, 1]) ** 2 + beta * (d[:, 2] ** 2 + wrap(d[:, 3]) ** 2))


@pytest.mark.parametrize("isotropic", [False, True])
def test_reference_weights_follow_eq8_computed_independently(isotropic):
    """The M nearest samples and their Eq. 8 weights exp(-gamma d_i) / sum_j exp(-gamma d_j), with
    d from Eq. 6 (or Eq. 7: Eq. 6 minimized over rotations about the normal and the mirror,
    found here by brute force over 0.05-degree rotation steps)."""
    rng = np.random.default_rng(11)
    s = curet_conditions()
    beta, gamma, m = 1.0, 8.0, 4
    rots = np.arange(-180, 180, 0.05)
    for _ in range(6):
        t = np.array([rng.uniform(0, 80), rng.uniform(-180, 180), rng.uniform(0, 80), rng.uniform(-180, 180)])
        if isotropic:
            cands = []
            for mirror in (1, -1):
                ss = s.copy()
                ss[:, [1, 3]] *= mirror
                rot = ss[:, None, :] + np.array([0, 1, 0, 1])[None, None, :] * rots[None, :, None]
                cands.append(_eq6_brute(t, rot.reshape(-1, 4), beta).reshape(len(s), len(rots)).min(1))
            d = np.minimum(*cands)
        else:
            d = _eq6_brute(t, s, beta)
        near = np.argsort(d)[:m]
        w = np.exp(-gamma * d[near])
        w /= w.sum()
        ch = choose_references(t, s, m, beta, gamma, isotropic=isotropic)
        assert [c.index for c in ch] == list(near)
        np.testing.assert_allclose([c.weight for c in ch], w, atol=2e-3)
        assert abs(sum(c.weight for c in ch) - 1) < 1e-9 and not np.allclose(w, 1 / m, atol=0.02)


def test_choose_references_eq7_rotation_brings_the_sample_onto_the_target():
    rng = np.random.default_rng(0)
    samples = regular_grid(3, 4)
    for _ in range(20):
        t = np.array([rng.uniform(0, 80), rng.uniform(-180, 180), rng.uniform(0, 80), rng.uniform(-180, 180)])
        ch = choose_references(t, samples, m=3, isotropic=True)
        assert np.isclose(sum(c.weight for c in ch), 1.0)
        assert [c.distance for c in ch] == sorted(c.distance for c in ch)
        for c in ch:
            # The warped sample shows a setting at exactly the Eq. 7 distance (Eq. 6, no more minimizing).
            w = warped_setting(samples[c.index], t, c)
            assert np.isclose(setting_distance(t, w), c.distance, atol=1e-9)
            assert np.isclose(isotropic_distance(t, samples[c.index])[0], c.distance)


@pytest.mark.parametrize("src, tgt, wrong, rot, refl", [
    # seen and lit from azimuth 0 -> seen and lit from 90: Eq. 7 rotates by 90
    ([30, 0, 60, 0.0], [30, 90, 60, 90.0], [30, -90, 60, -90.0], 90.0, False),
    # view azimuth +40 -> -40 under the same light: Eq. 7 reflects about the light azimuth
    ([60, 40, 60, 0.0], [60, -40, 60, 0.0], [60, 40, 60, 0.0], 0.0, True),
])
def test_warp_matches_a_rendering_at_the_target(src, tgt, wrong, rot, refl):
    """Image-level check of the warp conventions on a round bump (symmetric about any line
    through its centre): the warped sample looks like the rendering at the target setting,
    not like the rendering at the mirrored/opposite one (parallax and shadow differ)."""
    from mitsuba_btf.render import HeightFieldRenderer
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    n = 48
    y, x = np.mgrid[0:n, 0:n] + 0.5
    h = 6.0 * np.exp(-((x - n / 2) ** 2 + (y - n / 2) ** 2) / (2 * 5.0 ** 2))
    r = HeightFieldRenderer(h, np.full((n, n, 3), 0.5, np.float32), spp=8)
    src, tgt, wrong = np.array(src), np.array(tgt), np.array(wrong)
    _, r_deg, reflected = isotropic_distance(tgt, src)
    assert np.isclose(r_deg, rot) and bool(reflected) == refl
    choice = ReferenceChoice(0, 1.0, 0.0, float(r_deg), bool(reflected))
    w = warp_reference(r.render(src, channels="gray"), src, tgt, choice, periodic=True)
    truth = r.render(tgt, channels="gray")
    other = r.render(wrong, channels="gray")
    assert np.abs(w.image[..., 0] - truth).mean() < 0.5 * np.abs(w.image[..., 0] - other).mean()
    assert np.allclose(w.setting, tgt, atol=1e-6)


def test_identity_warp_is_exact_and_non_periodic_rotation_masks_corners():
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    img = _texture(32)
    s = np.array([30.0, 0, 40, 0])
    w = warp_reference(img, s, s, ReferenceChoice(0, 1.0, 0.0))
    assert np.array_equal(w.image, img) and w.valid is None
    w = warp_reference(img, s, s, ReferenceChoice(0, 1.0, 0.0, 45.0))
    assert w.valid is not None and not w.valid[0, 0] and w.valid[16, 16]
    w = warp_reference(img, s, s, ReferenceChoice(0, 1.0, 0.0, 45.0), rectified=False)
    assert w.valid is not None and w.valid.mean() < 0.9


def test_quadrilinear_weights_interpolate_linearly_on_the_grid():
    g = regular_grid(3, 4)
    perm = np.random.default_rng(0).permutation(len(g))
    s = g[perm]
    node = quadrilinear_choices(g[17], s, (3, 4))
    assert len(node) == 1 and s[node[0].index].tolist() == g[17].tolist() and node[0].weight == 1.0
    # Between nodes (incl. across the azimuth wrap) the weights reproduce a function linear
    # in each angle along the cell (theta, and cos/sin-free azimuth offsets within one cell).
    t = np.array([40.0, 315.0 - 360.0, 20.0, 100.0])
    ch = quadrilinear_choices(t, s, (3, 4))
    assert np.isclose(sum(c.weight for c in ch), 1.0) and len(ch) == 16
    th = sum(c.weight * s[c.index, 0] for c in ch)
    assert np.isclose(th, 40.0)
    phv = sum(c.weight * (np.mod(s[c.index, 1] - 270.0, 360.0)) for c in ch)
    assert np.isclose(phv, 45.0)


def test_quadrilinear_choices_merge_clamped_nodes_sort_and_refuse_other_grids():
    g = regular_grid(3, 4)
    s = g[np.random.default_rng(1).permutation(len(g))]
    # θ beyond the last node on both axes: the clamped corners name the same samples, whose
    # weights add up; the choices come heaviest first, with their Eq. 6 distances.
    t = [[89.0, 30.0, 89.0, 200.0]]  # a (1, 4) target reads as its one row
    ch = quadrilinear_choices(t, s, (3, 4))
    assert len(ch) == 4 and len({c.index for c in ch}) == 4
    assert np.isclose(sum(c.weight for c in ch), 1.0) and all(c.weight > 0 for c in ch)
    assert [c.weight for c in ch] == sorted((c.weight for c in ch), reverse=True)
    w = {tuple(s[c.index]): c.weight for c in ch}
    assert w[(75.0, 0.0, 75.0, 180.0)] == pytest.approx((1 - 30 / 90) * (1 - 20 / 90))
    for c in ch:
        assert c.distance == pytest.approx(setting_distance(np.array(t[0]), s[c.index]))
        assert c.rotation_deg == 0.0 and not c.reflected
    with pytest.raises(ValueError, match=r"^settings are not a full 3x4 regular grid$"):
        quadrilinear_choices(t, s[1:], (3, 4))
    with pytest.raises(ValueError, match=r"^settings are not a full 2x4 regular grid$"):
        quadrilinear_choices(t, s, (2, 4))


# ----------------------------------------------------------------------------- images, baselines, figures
def test_synthesize_image_blends_parts_with_weights():
    ref1, ref2 = _texture(32, 1), _texture(32, 2)
    tpl = to_gray(_texture(32, 3))
    res = synthesize_image(tpl, [ref1, ref2], [0.75, 0.25], SMALL, seed=5, periodic=True)
    assert np.allclose(res.image, 0.75 * res.parts[0].image + 0.25 * res.parts[1].image, atol=1e-6)


def test_synthesize_image_contract_gains_levels_weights_and_inputs():
    from mitsuba_btf.synthesis.blend import blend, level_factor
    from mitsuba_btf.synthesis.reference import WarpedReference
    ref1, ref2 = _texture(32, 1), _texture(32, 2)
    tpl = to_gray(_texture(32, 3))
    kw = dict(params=SMALL, seed=5, periodic=True)
    plain = synthesize_image(tpl, [ref1, ref2], [1.0, 3.0], **kw)
    assert np.allclose(plain.weights, [0.25, 0.75])  # normalized
    # Gains multiply each copy before the blend; levels set each copy's mean instead.
    g = synthesize_image(tpl, [ref1, ref2], [1.0, 3.0], gains=[2.0, 0.5], **kw)
    expect = 0.25 * 2.0 * plain.parts[0].image + 0.75 * 0.5 * plain.parts[1].image
    assert np.allclose(g.image, expect, atol=1e-5)
    lv = synthesize_image(tpl, [ref1, ref2], [1.0, 3.0], gains=[2.0, 0.5], levels=[0.2, 0.4], **kw)
    parts = [p.image / to_gray(p.image).mean() * v for p, v in zip(plain.parts, (0.2, 0.4))]
    assert np.allclose(lv.image, 0.25 * parts[0] + 0.75 * parts[1], atol=1e-5)
    assert to_gray(lv.image).mean() == pytest.approx(0.25 * 0.2 + 0.75 * 0.4, rel=1e-4)
    # No weights: equal ones.
    eq = synthesize_image(tpl, [ref1, ref2], **kw)
    assert np.allclose(eq.weights, [0.5, 0.5]) and np.allclose(eq.image, 0.5 * (eq.parts[0].image + eq.parts[1].image))
    # Inputs: an image, a WarpedReference (its valid mask kept) and a ReferenceIndex agree when they
    # say the same; the given params and periodicity are used.
    valid = np.ones(ref1.shape[:2], bool)
    valid[:, 16:] = False
    marked = ref1.copy()
    marked[:, 16:] = 5.0  # pixels the mask excludes
    idx = ReferenceIndex(marked, valid, SMALL, periodic=True)
    a = synthesize_image(tpl, [idx], seed=5)
    w = synthesize_image(tpl, [WarpedReference(marked, valid, None, None)], **kw)
    assert np.array_equal(a.image, w.image)
    assert not np.array_equal(a.image, synthesize_image(tpl, [marked], **kw).image)  # the mask is used
    i1 = synthesize_image(tpl, [ReferenceIndex(ref1, None, SMALL, periodic=True)], seed=5)
    assert np.array_equal(i1.image, synthesize_image(tpl, [ref1], **kw).image)
    i0 = synthesize_image(tpl, [ReferenceIndex(ref1, None, SMALL, periodic=False)], seed=5)
    assert np.array_equal(i0.image, synthesize_image(tpl, [ref1], params=SMALL, seed=5).image)
    assert not np.array_equal(i0.image, i1.image)  # periodicity matters here, so it is passed on
    for bad, match in (({"gains": [1.0]}, "one gain per reference"), ({"levels": [1.0, 2.0, 3.0]}, "one level per")):
        with pytest.raises(ValueError, match=match):
            synthesize_image(tpl, [ref1, ref2], **kw, **bad)
    with pytest.raises(ValueError, match="at least one reference"):
        synthesize_image(tpl, [], **kw)
    # blend and level_factor themselves.
    x, y = _texture(8, 1), _texture(8, 2)
    out = blend([x, y], [0.25, 0.75])
    assert out.dtype == np.float32 and np.allclose(out, 0.25 * x + 0.75 * y, atol=1e-6)
    assert np.allclose(blend([x], [1.0]), x)
    for imgs, ws in (([x, y], [1.0]), ([], [])):
        with pytest.raises(ValueError, match="one weight per image"):
            blend(imgs, ws)
    xp = np.abs(x) + 0.1
    assert to_gray(xp * level_factor(xp, 0.3)).mean() == pytest.approx(0.3, rel=1e-5)
    assert level_factor(np.zeros((4, 4, 3)), 0.3) == 1.0


def test_quilt_uses_reference_pixels_only():
    ref = _texture(40, 3)
    q = quilt(ref, (50, 44), block=16, overlap=4, rng=np.random.default_rng(0))
    assert q.shape == (50, 44, 3)
    pal = {tuple(v) for v in ref.reshape(-1, 3)}
    assert all(tuple(v) in pal for v in q.reshape(-1, 3)[::37])


def test_figures(tmp_path):
    ref = _texture(32, 1)
    tpl = to_gray(_texture(32, 3))
    res = block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL, trace=True)
    a = stages_figure(tpl, ref, res, tmp_path / "fig5.png")
    assert a.dtype == np.uint8 and a.shape[1] > 3 * 32 and (tmp_path / "fig5.png").is_file()
    with pytest.raises(ValueError):
        stages_figure(tpl, ref, block_copy(tpl, ReferenceIndex(ref, params=SMALL, periodic=True), SMALL))
    b = lights_plate([ref] * 6, np.tile([0, 0, 45, 0.0], (6, 1)), tmp_path / "fig8.png", cols=3)
    assert b.shape[0] > 2 * 32 and (tmp_path / "fig8.png").is_file()


# ----------------------------------------------------------------------------- the driver
def test_a_synthesized_btf_names_its_height_file_for_the_fig9_assets(capture_set, tmp_path):
    from mitsuba_btf.io.images import read_image, write_image
    from mitsuba_btf.render.capture import load_truth
    from mitsuba_btf.scene_assets import prepare_assets
    from conftest import run_cli
    truth = load_truth(capture_set)
    hp = tmp_path / "h.exr"
    write_image(hp, truth["height"])
    kw = dict(settings=regular_grid(2, 3)[::5], refs=1, progress=False, block=SMALL.as_dict(), relight=False)
    cwd = os.getcwd()
    try:  # a relative height path, as a user types it: the metadata keeps it absolute
        os.chdir(tmp_path)
        synthesize_btf(capture_set, "h.exr", tmp_path / "p.btf", **kw)
    finally:
        os.chdir(cwd)
    assert BTF.open(tmp_path / "p.btf").meta["height_file"] == str(hp.resolve())
    prepare_assets(tmp_path / "assets", {"mine": tmp_path / "p.btf"}, size=16, progress=False, materials=())
    assert read_image(tmp_path / "assets" / "mine_height.exr").shape[:2] == truth["height"].shape
    # A BTF begun before the field existed gets it when resumed.
    BTF.open(tmp_path / "p.btf").update_meta(height_file=None)
    synthesize_btf(capture_set, hp, tmp_path / "p.btf", resume=True, **kw)
    assert BTF.open(tmp_path / "p.btf").meta["height_file"] == str(hp.resolve())
    # One that has it keeps it, resumed from a copy of the same heights elsewhere.
    (tmp_path / "copy.exr").write_bytes(hp.read_bytes())
    synthesize_btf(capture_set, tmp_path / "copy.exr", tmp_path / "p.btf", resume=True, **kw)
    assert BTF.open(tmp_path / "p.btf").meta["height_file"] == str(hp.resolve())
    # Heights given as an array leave no file to point at: scene-assets says what Fig. 9 then lacks,
    # and does not keep another BTF's heights under that name.
    synthesize_btf(capture_set, truth["height"], tmp_path / "a.btf", **kw)
    assert BTF.open(tmp_path / "a.btf").meta["height_file"] is None
    (tmp_path / "assets2").mkdir()
    write_image(tmp_path / "assets2" / "arr_height.exr", np.zeros((4, 4), np.float32))
    r = run_cli("scene-assets", tmp_path / "assets2", "--btf", f"arr={tmp_path / 'a.btf'}", "--size", "16", "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "warning:" in r.stderr and "arr_height.exr" in r.stderr and "height_file" in r.stderr
    assert not (tmp_path / "assets2" / "arr_height.exr").exists()


def test_synthesize_btf_end_to_end(capture_set, tmp_path):
    from mitsuba_btf.render.capture import load_truth
    truth = load_truth(capture_set)
    targets = regular_grid(2, 3)[::5]
    btf = synthesize_btf(capture_set, truth["height"], tmp_path / "a.btf", albedo=truth["albedo"],
                         settings=targets, refs=1, progress=False, block=SMALL.as_dict(), pixel_type="float",
                         relight=False)
    assert btf.missing() == [] and btf.shape == (32, 32, 3)
    m = BTF.open(tmp_path / "a.btf").meta
    for k in ("material", "source_samples", "height_field", "radiometry", "isotropic", "params"):
        assert k in m
    assert m["material"] == "plaster" and m["params"]["refs"] == 1 and m["isotropic"] is True
    assert m["params"]["relight"] is False and "copied" in m["radiometry"]
    # Every pixel is a pixel of one sample image (a single reference: no blending; no relighting).
    s = load_sample_set(capture_set)
    pal = {tuple(v) for i in range(len(s)) for v in s.image(i).reshape(-1, 3)}
    img = btf.image_at(0)
    assert all(tuple(v) in pal for v in img.reshape(-1, 3)[::7])
    # Relit (the default), the same copies are scaled by one brightness gain.
    lit = synthesize_btf(capture_set, truth["height"], tmp_path / "lit.btf", albedo=truth["albedo"],
                         settings=targets, refs=1, progress=False, block=SMALL.as_dict(), pixel_type="float")
    g = lit.image_at(0) / np.maximum(img, 1e-12)
    assert lit.meta["params"]["relight"] is True and np.ptp(g[img > 1e-3]) < 1e-4 * g.max()
    # Resuming a finished BTF with other parameters is refused, naming its header and what differs.
    with pytest.raises(InputError, match=r"cannot resume: synthesis parameters differ from this run's \(") as e:
        synthesize_btf(capture_set, truth["height"], tmp_path / "a.btf", settings=targets, refs=2, resume=True,
                       progress=False, block=SMALL.as_dict(), pixel_type="float")
    assert e.value.path == str(tmp_path / "a.btf" / "btf.json") and "refs" in e.value.problem
    with pytest.raises(InputError):
        synthesize_btf(capture_set, truth["height"], tmp_path / "b.btf", settings=targets,
                       interpolation="quadrilinear", progress=False)


_RUN = """
import sys, numpy as np
from mitsuba_btf.synthesis import synthesize_btf
from mitsuba_btf.render.capture import load_truth
from mitsuba_btf.directions import regular_grid
cap, out, workers = sys.argv[1], sys.argv[2], int(sys.argv[3])
t = load_truth(cap)
synthesize_btf(cap, t["height"], out, albedo=t["albedo"], settings=regular_grid(2, 4)[::2], refs=2,
               workers=workers, resume=True, seed=7, progress=False,
               block=dict(sizes=(9, 5), hole_size=3), template_spp=4)
"""


def _run(cap, out, workers=1):
    return subprocess.Popen([sys.executable, "-c", _RUN, str(cap), str(out), str(workers)], cwd=ROOT,
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _bytes(btf_dir):
    return {p.name: p.read_bytes() for p in sorted((Path(btf_dir) / "images").glob("*.exr"))}


def test_kill_and_resume_is_bit_identical_and_redoes_damaged_images(capture_set, tmp_path):
    ref, cut = tmp_path / "ref.btf", tmp_path / "cut.btf"
    p = _run(capture_set, ref)
    assert p.wait(timeout=300) == 0, p.stderr.read().decode()[-2000:]
    n = len(BTF.open(ref).settings)
    # Kill -9 a second run once a few images are logged, mid-grid.
    p = _run(capture_set, cut)
    deadline = time.time() + 240
    while time.time() < deadline:
        log = cut / "index.jsonl"
        if log.is_file() and 3 <= len(log.read_text().splitlines()) < n:
            break
        if p.poll() is not None:
            break
        time.sleep(0.02)
    killed = p.poll() is None
    if killed:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    done = BTF.open(cut).done()
    assert killed and 0 < len(done) < n, "the run finished before it could be killed"
    # Damage two finished images: truncate one, flip a byte of another.
    a, b = sorted(done)[:2]
    pa, pb = BTF.open(cut).image_path(a), BTF.open(cut).image_path(b)
    pa.write_bytes(pa.read_bytes()[:100])
    raw = bytearray(pb.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    pb.write_bytes(bytes(raw))
    assert {a, b} <= set(BTF.open(cut).missing())
    # What a kill between an image's write and its rename leaves (and a partial one of our own).
    (cut / "images" / f".{a:05d}.exr.k1ll.tmp.exr").write_bytes(b"\0" * 4096)
    p = _run(capture_set, cut, workers=2)  # resumed with another worker count
    assert p.wait(timeout=300) == 0, p.stderr.read().decode()[-2000:]
    assert BTF.open(cut).missing() == []
    assert _bytes(cut) == _bytes(ref)
    assert sorted(p.name for p in (cut / "images").iterdir()) == sorted(_bytes(ref))  # no temporary left


def test_resume_removes_stale_temporaries_and_keeps_images(tmp_path):
    st = regular_grid(1, 2)
    b = BTF.create(tmp_path / "b.btf", st, (4, 4, 1))
    b.write(0, np.ones((4, 4), np.float32))
    stale = [b.path / "images" / ".00001.exr.x7q2.tmp.exr", b.path / "images" / ".00002.exr.zz.tmp.exr"]
    for f in stale:
        f.write_bytes(b"partial")
    r = BTF.create(tmp_path / "b.btf", st, (4, 4, 1), resume=True)
    assert not any(f.exists() for f in stale)
    assert r.done() == {0} and np.all(r.image_at(0) == 1)


_WRITER = """
import sys, numpy as np
from mitsuba_btf.directions import regular_grid
from mitsuba_btf.io.btf import BTF
b = BTF.create(sys.argv[1], regular_grid(4, 10), (48, 48, 3), resume=True)
print("ready", flush=True)
for i in b.missing():
    b.write(i, np.full((48, 48, 3), 0.01 * i, np.float32) + np.linspace(0, 1, 48, dtype=np.float32)[:, None, None])
"""


def test_a_writer_killed_many_times_leaves_a_btf_that_resumes_to_the_right_images(tmp_path):
    """``kill -9`` at random moments of writing, again and again: each resume keeps what is good."""
    out = tmp_path / "k.btf"
    rng = np.random.default_rng(7)
    kills = 0
    for round_ in range(12):
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, cwd=ROOT)
        assert p.stdout.readline().strip() == b"ready", p.stderr.read().decode()[-2000:]
        time.sleep(float(rng.uniform(0.0, 0.15)))
        if p.poll() is None:
            p.kill()
            kills += 1
        p.wait()
    assert kills >= 6
    p = subprocess.run([sys.executable, "-c", _WRITER, str(out)], capture_output=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    b = BTF.open(out)
    assert b.missing() == []
    ramp = np.linspace(0, 1, 48, dtype=np.float32)[:, None, None]
    for i in range(len(b.settings)):
        assert np.allclose(b.image_at(i), 0.01 * i + ramp, rtol=1e-3, atol=1e-3), i  # half floats
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == [f"{i:05d}.exr" for i in range(len(b.settings))]  # no temporary left


def test_normal_transform_is_the_warp_modules_rotation():
    """The warp builds its own copy of rotate_about_normal's matrix (to pick the resampling
    order); with bilinear resampling both must give the same image."""
    from mitsuba_btf.synthesis.reference import normal_transform
    from mitsuba_btf.warp import rotate_about_normal, warp_affine
    img = _texture(32)
    for r, about in [(30.0, None), (-75.0, 20.0), (0.0, 0.0)]:
        a = rotate_about_normal(img, r, about, mode="wrap")
        b = warp_affine(img, normal_transform(r, about), order=1, mode="wrap")
        assert np.allclose(a, b, atol=1e-6)


def test_detect_regular_grid():
    from mitsuba_btf.synthesis.blend import detect_regular_grid
    g = regular_grid(3, 4)
    assert detect_regular_grid(g[::-1]) == (3, 4)
    assert detect_regular_grid(g[1:]) is None
    assert detect_regular_grid(curet_conditions()) is None


# ----------------------------------------------------------------------------- coherent method
def test_coherent_synthesis_reads_samples_through_the_map_and_is_low_rank(capture_set, tmp_path):
    from mitsuba_btf.compress import compress_btf
    from mitsuba_btf.heightsynth import synthesize_height
    s, h = _samples_and_height(capture_set)
    res = synthesize_height(h, 40, seed=1, tileable=True)
    targets = np.concatenate([s.settings[:3], [[30.0, 10.0, 50.0, -100.0], [70.0, 0.0, 20.0, 90.0]]])
    btf = synthesize_btf(s, res.height, tmp_path / "coh.btf", settings=targets, refs=3, method="coherent",
                         coords=res.coords, progress=False, relight=False)
    assert len(btf.missing()) == 0 and btf.shape[:2] == (40, 40) and btf.meta["params"]["method"] == "coherent"
    r, c = res.coords[..., 0], res.coords[..., 1]
    for i in range(len(targets)):
        ch = choose_references(targets[i], s.settings, 3, isotropic=False)
        want = sum(ch_.weight * s.image(ch_.index)[r, c] for ch_ in ch)
        assert np.allclose(btf.image_at(i), want, atol=2e-3 * max(1e-3, float(want.max())))  # half floats
    # A texel's values over the settings blend one sample point's: rank <= samples x channels.
    n_rank = len(s) * btf.shape[2]
    full = compress_btf(btf, tmp_path / "k.btf", components=n_rank, half_basis=False)
    err = max(np.abs(full.image_at(i) - btf.image_at(i)).max() for i in range(len(btf)))
    assert err < 1e-4 * float(max(btf.image_at(i).max() for i in range(len(btf))))


def test_coherent_relighting_moves_the_light_and_is_exact_at_a_sample_setting(capture_set, tmp_path):
    from mitsuba_btf.heightsynth import synthesize_height
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.render.capture import capture, material_with
    s, h = _samples_and_height(capture_set)
    res = synthesize_height(h, 32, seed=2, tileable=True, extra=[read_image(capture_set / "truth" / "albedo.exr")])
    j = int(np.argmin(s.settings[:, 2]))  # the sample lit from nearest the zenith
    far = s.settings[j].copy()
    far[2], far[3] = 60.0, far[3] + 180.0  # the same view, the light moved far away
    kw = dict(refs=1, method="coherent", coords=res.coords, progress=False)
    one = synthesize_btf(s, res.height, tmp_path / "r1.btf", settings=s.settings[j:j + 1], **kw)
    raw1 = synthesize_btf(s, res.height, tmp_path / "p1.btf", settings=s.settings[j:j + 1], relight=False, **kw)
    # At a sample's own setting the ratio is 1: the sample itself, read through the map.
    assert np.array_equal(one.image_at(0), raw1.image_at(0)) and one.meta["params"]["relight"] is True
    # Away from the samples, relit references are closer to the simulator's render of this very
    # height field and albedo than the unrelit ones, in brightness and in pattern.
    kw["refs"] = 4
    lit = synthesize_btf(s, res.height, tmp_path / "r.btf", settings=far[None], **kw).image_at(0)
    raw = synthesize_btf(s, res.height, tmp_path / "p.btf", settings=far[None], relight=False, **kw).image_at(0)
    capture(material_with("plaster", res.height, res.extra[0], seed=9), tmp_path / "gt", far[None], size=32, seed=9,
            spp=64, progress=False)
    gt = to_gray(load_sample_set(tmp_path / "gt").image(0))
    corr = lambda img: np.corrcoef(to_gray(img).ravel(), gt.ravel())[0, 1]  # noqa: E731
    assert corr(lit) > corr(raw) + 0.03
    assert abs(to_gray(lit).mean() - gt.mean()) < abs(to_gray(raw).mean() - gt.mean())


def test_blockcopy_relighting_gain_brings_the_target_brightness(capture_set, tmp_path):
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.render.capture import capture, material_with
    from mitsuba_btf.synthesis.gains import relight_gain
    s, h = _samples_and_height(capture_set)
    alb = read_image(capture_set / "truth" / "albedo.exr")
    j = int(np.argmin(s.settings[:, 2]))
    far = s.settings[j].copy()
    far[2], far[3] = 70.0, far[3] + 180.0  # the light far from every sample's: much darker
    kw = dict(refs=2, albedo=alb, template_albedo=True, progress=False, block=SMALL.as_dict(), periodic=True)
    lit = synthesize_btf(s, h, tmp_path / "r.btf", settings=far[None], **kw).image_at(0)
    raw = synthesize_btf(s, h, tmp_path / "p.btf", settings=far[None], relight=False, **kw).image_at(0)
    capture(material_with("plaster", h, alb, seed=9), tmp_path / "gt", far[None], size=32, seed=9, spp=64,
            progress=False)
    gt = to_gray(load_sample_set(tmp_path / "gt").image(0)).mean()
    assert abs(to_gray(lit).mean() / gt - 1) < 0.5 * abs(to_gray(raw).mean() / gt - 1)
    # The gain itself: a ratio of template means, clipped; 1 for a black sample template.
    assert relight_gain(np.full(4, 0.2), 0.1) == pytest.approx(2.0)
    assert relight_gain(np.full(4, 9.0), 0.1) == pytest.approx(4.0) and relight_gain(1.0, 0.0) == 1.0


def test_calibration_moves_each_copy_to_the_template_brightness(capture_set, tmp_path):
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.gains import calibrated_gain
    s, h = _samples_and_height(capture_set)
    # Templates of constant albedo 0.5 against plaster's 0.82: the samples are ~1.6x brighter than
    # the templates say, so calibration 1 must darken every copy by the templates' T_s / I_s.
    kw = dict(refs=1, template_albedo=False, progress=False, block=SMALL.as_dict(), periodic=True, template_gloss=None)
    tset = s.settings[[2, 9, 17]] + np.array([4.0, 10.0, -3.0, 25.0])
    plain = synthesize_btf(s, h, tmp_path / "k0.btf", settings=tset, calibration=0.0, **kw)
    cal = synthesize_btf(s, h, tmp_path / "k1.btf", settings=tset, calibration=1.0, calibration_level="absolute", **kw)
    assert cal.meta["params"]["calibration"] == 1.0 and "calibration" not in plain.meta["params"]
    for i in range(len(tset)):
        c = choose_references(tset[i], s.settings, 1, 1.0, 8.0, True)[0]
        ref = Synthesizer(_cfg_of(s, h, tset, cal), s)
        expect = ref.sample_brightness(c.index) / ref.sample_mean(c.index)
        got = to_gray(cal.image_at(i).astype(np.float32)).mean() / to_gray(plain.image_at(i).astype(np.float32)).mean()
        assert 0.45 < expect < 0.8
        assert got == pytest.approx(expect, rel=0.03)
    # calibration_level="median": the templates' overall level (here 0.5 against 0.82) is not copied;
    # each copy moves by its sample's T_s / I_s over the median of that ratio on 24 spread samples.
    med = synthesize_btf(s, h, tmp_path / "km.btf", settings=tset, calibration=1.0, **kw)  # the default
    assert med.meta["params"]["calibration_level"] == "median" and "calibration_level" not in cal.meta["params"]
    ref = Synthesizer(_cfg_of(s, h, tset, cal), s)
    spread = np.unique(np.rint(np.linspace(0, len(s.settings) - 1, 24)).astype(int))
    level = np.median([ref.sample_brightness(int(j)) / ref.sample_mean(int(j)) for j in spread])
    assert 0.45 < level < 0.8
    for i in range(len(tset)):
        c = choose_references(tset[i], s.settings, 1, 1.0, 8.0, True)[0]
        expect = ref.sample_brightness(c.index) / ref.sample_mean(c.index) / level
        got = to_gray(med.image_at(i).astype(np.float32)).mean() / to_gray(plain.image_at(i).astype(np.float32)).mean()
        assert got == pytest.approx(expect, rel=0.03) and 0.7 < got < 1.4
    with pytest.raises(InputError, match="calibration_level"):
        synthesize_btf(s, h, tmp_path / "bad.btf", settings=tset, calibration_level="mean", **kw)
    with pytest.raises(InputError, match="calibration"):
        synthesize_btf(s, h, tmp_path / "bad.btf", settings=tset, calibration=1.5, **kw)
    # The formula: kappa 0 keeps the ratio; kappa 1 gives T_t / I_s (gain = T_t / T_s); clipped.
    assert calibrated_gain(2.0, 0.1, 0.4, 0.0) == 2.0
    assert calibrated_gain(2.0, 0.1, 0.4, 1.0) == pytest.approx(0.5)
    assert calibrated_gain(2.0, 0.1, 0.4, 0.5) == pytest.approx(1.0)
    assert calibrated_gain(1.0, 1.0, 100.0, 1.0) == pytest.approx(0.25)


def test_part_level_sample_gives_each_copy_its_sample_level_and_gain_max_bounds_it(capture_set, tmp_path):
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.gains import calibrated_gain, relight_gain
    s, h = _samples_and_height(capture_set)
    kw = dict(refs=1, template_albedo=False, progress=False, block=SMALL.as_dict(), periodic=True, template_gloss=None,
              calibration=0.0)
    tset = s.settings[[2, 9, 17, 22]] + np.array([4.0, 10.0, -3.0, 25.0])
    copied = synthesize_btf(s, h, tmp_path / "c.btf", settings=tset, part_level="copied", gain_max=4.0, **kw)
    smp = synthesize_btf(s, h, tmp_path / "s.btf", settings=tset, **kw)  # the default
    assert smp.meta["params"]["part_level"] == "sample" and "part_level" not in copied.meta["params"]
    ref = Synthesizer(_cfg_of(s, h, tset, copied), s)
    off = []
    for i in range(len(tset)):
        c = choose_references(tset[i], s.settings, 1, 1.0, 8.0, True)[0]
        expect = ref.sample_mean(c.index) * relight_gain(ref.template(i), ref.sample_brightness(c.index))
        assert to_gray(smp.image_at(i).astype(np.float32)).mean() == pytest.approx(expect, rel=0.01)
        off.append(abs(to_gray(copied.image_at(i).astype(np.float32)).mean() / expect - 1))
    assert max(off) > 0.02  # the copies' own means differ, so the check above sees the levels applied
    with pytest.raises(InputError, match="part_level"):
        synthesize_btf(s, h, tmp_path / "bad.btf", settings=tset, part_level="mean", **kw)
    with pytest.raises(InputError, match="gain_max"):
        synthesize_btf(s, h, tmp_path / "bad.btf", settings=tset, gain_max=0.5, **kw)
    # gain_max bounds both factors; the functions' default bound is 4, the options' 16; stored
    # only where it is not 4 (what BTFs made before the option used).
    assert relight_gain(np.full(4, 9.0), 0.1, 16.0) == pytest.approx(16.0)
    assert relight_gain(np.full(4, 0.5), 0.1, 16.0) == pytest.approx(5.0)
    assert calibrated_gain(1.0, 1.0, 100.0, 1.0, 16.0) == pytest.approx(1 / 16)
    assert calibrated_gain(1.0, 1.0, 10.0, 1.0, 16.0) == pytest.approx(0.1)
    assert smp.meta["params"]["gain_max"] == 16.0 and "gain_max" not in copied.meta["params"]
    # Through the synthesizer: the darkest sample as the only reference of a target lit from above
    # needs a gain above 4; gain_max 16 lets the copy reach it, 4 stops it there.
    from dataclasses import replace
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    base = replace(_cfg_of(s, h, tset, copied), settings=np.array([[10.0, 0.0, 0.0, 0.0]]), part_level="sample")
    dark = int(np.argmin([ref.sample_brightness(j) for j in range(len(s.settings))]))

    class Pinned(Synthesizer):
        def choices(self, i):
            return [ReferenceChoice(index=dark, weight=1.0, distance=0.0)]
    for lim in (4.0, 16.0):
        syn = Pinned(replace(base, gain_max=lim), s)
        ratio = syn.template(0).mean() / syn.sample_brightness(dark)
        assert ratio > 4.5
        got = to_gray(syn.image(0)[0].image).mean() / syn.sample_mean(dark)
        assert got == pytest.approx(min(ratio, lim), rel=0.01)


def _cfg_of(s, h, tset, btf):
    """The synthesis configuration a BTF of these arguments was made with (its stored parameters)."""
    from mitsuba_btf.synthesis.config import SynthesisConfig
    p = btf.meta["params"]
    return SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=tset, refs=p["refs"],
                           template_albedo=p["template_albedo"], block=BlockCopyParams(**p["block"]),
                           periodic=p["periodic_samples"], calibration=p.get("calibration", 0.0))


def test_coherent_coordinate_frames_and_bad_maps(capture_set, tmp_path):
    from mitsuba_btf.synthesis.coherent import exemplar_to_sample_coords
    # A 2x downsized exemplar of the whole image: centres map to centres.
    m = exemplar_to_sample_coords(np.array([[[0, 0], [15, 15]]]), (16, 16), (0, 0, 32, 32))
    assert np.allclose(m, [[[0.5, 0.5], [30.5, 30.5]]])
    m = exemplar_to_sample_coords(np.array([[[0, 0]]]), (8, 8), (4, 2, 8, 8))
    assert np.allclose(m, [[[2, 4]]])
    s = load_sample_set(capture_set)
    h = np.zeros((16, 16), np.float32)
    bad = np.full((16, 16, 2), 40.0)
    with pytest.raises(InputError, match="outside"):
        synthesize_btf(s, h, tmp_path / "x.btf", settings=s.settings[:1], method="coherent", coords=bad,
                       progress=False)
    with pytest.raises(InputError, match="differs"):
        synthesize_btf(s, h, tmp_path / "x.btf", settings=s.settings[:1], method="coherent",
                       coords=np.zeros((8, 8, 2)), progress=False)
    assert not (tmp_path / "x.btf").exists()
    from conftest import run_cli
    from mitsuba_btf.io.images import write_image
    write_image(tmp_path / "h.exr", h)
    write_image(tmp_path / "c.exr", np.concatenate([bad, np.zeros((16, 16, 1))], -1).astype(np.float32))
    r = run_cli("synthesize", capture_set, "--height", tmp_path / "h.exr", tmp_path / "y.btf", "--method",
                "coherent", "--coords", tmp_path / "c.exr", "--conditions", "curet", "--quiet")
    assert r.returncode == 2 and "c.exr" in r.stderr and "outside" in r.stderr, r.stderr
    assert not (tmp_path / "y.btf").exists()


def test_a_stored_configuration_is_read_back_exactly_and_checked_against_its_inputs():
    """The report replays Fig. 5 from the BTF's stored parameters, never from defaults."""
    from mitsuba_btf.synthesis.config import SynthesisConfig
    rng = np.random.default_rng(1)
    h = rng.random((16, 16)).astype(np.float32)
    a = rng.random((16, 16, 3)).astype(np.float32)
    c = rng.random((16, 16, 2)).astype(np.float32) * 10
    cfg = SynthesisConfig(samples="x", height=h, albedo=a, settings=regular_grid(1, 4), refs=3, beta=0.5, gamma=6.0,
                          isotropic=True, template_albedo=True, template_spp=5,
                          block=BlockCopyParams(sizes=(7, 3), hole_size=3, colour_weight=0.5), registered=True,
                          periodic=True, seed=4, resample="bilinear", irradiance=True, coords=c, relight=True,
                          coherence=0.1, calibration=0.6, calibration_level="median", gain_max=9.0, part_level="sample",
                          template_lobe={"alpha": 0.2, "specular": 1.5, "diffuse_scale": 0.9, "gain": 0.5})
    d = cfg.describe()
    back = SynthesisConfig.from_description(d, "x", h.astype(np.float64), a.astype(np.float64),
                                            cfg.settings.astype(np.float32), c)
    assert back.describe() == d
    assert back.samples == "x" and back.height.dtype == np.float32 and back.albedo.dtype == np.float32
    assert back.settings.dtype == np.float64 and np.array_equal(back.settings, cfg.settings.astype(np.float32))
    assert np.array_equal(back.height, h) and np.array_equal(back.albedo, a)
    assert (back.isotropic, back.relight, back.irradiance) == (True, True, True)
    assert (back.calibration_level, back.gain_max, back.part_level) == ("median", 9.0, "sample")
    with pytest.raises(ValueError, match="^height differs from the one the BTF was made with$"):
        SynthesisConfig.from_description(d, "x", h + 1, a, cfg.settings, c)
    with pytest.raises(ValueError, match="^albedo differs"):
        SynthesisConfig.from_description(d, "x", h, a * 0.5, cfg.settings, c)
    with pytest.raises(ValueError, match="^coords differs"):
        SynthesisConfig.from_description(d, "x", h, a, cfg.settings, None)
    # A header written before the later options existed reads with the values its images were made with.
    from mitsuba_btf.synthesis.config import LEGACY_GAIN_MAX, LEGACY_PART_LEVEL
    old = {k: v for k, v in d.items()
           if k not in ("coherence", "calibration", "calibration_level", "gain_max", "part_level", "template_lobe")}
    legacy = SynthesisConfig.from_description(old, "x", h, a, cfg.settings, c)
    assert (legacy.coherence, legacy.calibration, legacy.calibration_level) == (0.0, 0.0, "absolute")
    assert (legacy.gain_max, legacy.part_level, legacy.template_lobe) == (LEGACY_GAIN_MAX, LEGACY_PART_LEVEL, None)


def test_synthesis_config_takes_its_defaults_from_the_options():
    """One source of the defaults: every field the configuration shares with the options has the
    options' default (the resolved ones are resolved from the options' default inputs)."""
    from dataclasses import MISSING, fields
    from mitsuba_btf.synthesis import SynthesisConfig, SynthesisOptions
    opts = {f.name: f.default for f in fields(SynthesisOptions)}
    shared = [f for f in fields(SynthesisConfig) if f.name in opts and f.default is not MISSING]
    assert {f.name for f in shared} >= {"refs", "beta", "gamma", "isotropic", "interpolation", "calibration",
                                        "template_spp", "seed", "method", "relight", "coherence", "resample"}
    for f in shared:
        if f.name in ("template_albedo", "periodic"):  # None = automatic, resolved from the inputs
            continue
        assert f.default == opts[f.name], f.name
    cfg = SynthesisConfig(samples="x", height=np.zeros((8, 8), np.float32), albedo=None, settings=regular_grid(1, 2))
    assert cfg.template_albedo is False and cfg.refs == SynthesisOptions().refs == 3
    with_albedo = SynthesisConfig(samples="x", height=np.zeros((8, 8), np.float32),
                                  albedo=np.zeros((8, 8), np.float32), settings=regular_grid(1, 2))
    assert with_albedo.template_albedo is True  # as the options' None: "on whenever an albedo is given"


@pytest.mark.parametrize("name, value, words", [
    ("refs", 0, "an integer >= 1"), ("refs", 2.5, "an integer"), ("seed", -1, "an integer >= 0"),
    ("calibration", 1.5, "in [0, 1]"), ("calibration", float("nan"), "in [0, 1]"),
    ("coherence", -0.1, ">= 0"), ("gamma", float("inf"), "finite"), ("beta", -1.0, ">= 0"),
    ("template_spp", 0, ">= 1"), ("interpolation", "linear", "'eq8', 'quadrilinear'"),
    ("method", "quilt", "'blockcopy', 'coherent'"), ("resample", "cubic", "'nearest', 'bilinear'"),
    ("pixel_type", "int8", "'half', 'float'"), ("isotropic", "yes", "True or False"),
    ("template_albedo", 1, "True or False"), ("size", 4, ">= 8"), ("size", 16.0, "an integer"),
    ("block", {"sizez": (5,)}, "unknown block-copy parameter(s) sizez"), ("block", 3, "BlockCopyParams"),
    ("template_gloss", "shiny", "'auto', a bool or a lobe"), ("settings", [[10, 0, 20]], "(N, 4) array"),
])
def test_every_synthesis_option_is_checked_by_name_before_anything_is_written(capture_set, tmp_path, name, value,
                                                                            words):
    from mitsuba_btf.synthesis import SynthesisOptions
    with pytest.raises(InputError) as e:
        SynthesisOptions(**{name: value})
    assert e.value.param == name and words in e.value.problem, e.value.message()
    assert e.value.message().startswith(f"{name}: must be") or name == "block"
    with pytest.raises(InputError, match="^" + name + ": "):
        synthesize_btf(capture_set, np.zeros((32, 32), np.float32), tmp_path / "x.btf", progress=False,
                       **{name: value})
    assert not (tmp_path / "x.btf").exists()


def test_options_object_and_keywords_combine(capture_set, tmp_path):
    """Keywords replace the values of ``options``; the result is what the BTF stores; a misspelt
    option is a TypeError, as any unknown keyword in Python."""
    from mitsuba_btf.synthesis import SynthesisOptions
    h = np.zeros((32, 32), np.float32)
    opts = SynthesisOptions(settings=regular_grid(1, 1)[:1], refs=1, seed=5, calibration=0.5)
    btf = synthesize_btf(capture_set, h, tmp_path / "a.btf", options=opts, refs=2, progress=False)
    p = btf.meta["params"]
    assert (p["refs"], p["seed"], p["calibration"]) == (2, 5, 0.5)
    assert opts.refs == 1  # the options object is not changed
    with pytest.raises(TypeError, match="refz"):
        synthesize_btf(capture_set, h, tmp_path / "b.btf", options=opts, refz=2, progress=False)
    assert not (tmp_path / "b.btf").exists()


def test_cli_names_the_flag_of_an_option_refused_by_the_library(capture_set, tmp_path):
    from conftest import run_cli
    from mitsuba_btf.io.images import write_image
    write_image(tmp_path / "h.exr", np.zeros((32, 32), np.float32))
    r = run_cli("synthesize", capture_set, "--height", tmp_path / "h.exr", tmp_path / "y.btf", "--method",
                "coherent", "--size", 16, "--quiet")
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and last.startswith("mitsuba-btf: error: argument --size: "), r.stderr
    assert "leave it out" in r.stderr and not (tmp_path / "y.btf").exists()


def test_synthesis_options_accept_every_documented_form_and_name_what_they_refuse():
    """The edges of the checks: the smallest valid values pass, each documented form of
    ``template_gloss`` and ``block`` passes, and refusals say what was given."""
    from mitsuba_btf.synthesis import GlossLobe, SynthesisOptions
    for ok in (dict(size=8), dict(size=np.int64(64)), dict(refs=1), dict(seed=0), dict(template_spp=1),
               dict(calibration=0.0), dict(calibration=1), dict(coherence=0), dict(method="coherent"),
               dict(template_gloss=True), dict(template_gloss=False), dict(template_gloss=None),
               dict(template_gloss={"alpha": 0.1, "specular": 1.0, "diffuse_scale": 1.0, "gain": 0.5}),
               dict(template_gloss=GlossLobe(alpha=0.1, specular=1.0, diffuse_scale=1.0, gain=0.5)),
               dict(block=BlockCopyParams()), dict(block={"sizes": (5, 3)}), dict(settings=[[0, 0, 30, 90]]),
               dict(settings="curet"), dict(isotropic=np.bool_(False)), dict(periodic=None)):
        SynthesisOptions(**ok)
    with pytest.raises(InputError, match="^size: coherent synthesis keeps the coordinate map's size") as e:
        SynthesisOptions(method="coherent", size=16)
    assert e.value.param == "size" and e.value.path is None
    with pytest.raises(InputError, match=r"^block: must be a BlockCopyParams, a dict or None, got int$"):
        SynthesisOptions(block=3)
    with pytest.raises(InputError, match=r"^block: unknown block-copy parameter\(s\) bar, foo$"):
        SynthesisOptions(block={"foo": 1, "bar": 2, "sizes": (3,)})
    with pytest.raises(InputError, match="^settings: .*not numbers"):
        SynthesisOptions(settings=[["a", "b", "c", "d"]])
    with pytest.raises(InputError, match=r"^settings: .*got shape \(0, 4\)"):
        SynthesisOptions(settings=np.zeros((0, 4)))


def test_chromaticity_block_means_and_box_counts_against_their_definitions():
    from mitsuba_btf.synthesis.blockcopy import _box_counts, block_means, chromaticity
    px = np.array([[[1.0, 0.0, 0.0], [0.2, 0.2, 0.2], [0.0, 0.0, 0.0], [3.0, 6.0, 1.0]]])
    c = chromaticity(px)
    assert c.dtype == np.float32 and c.shape == (1, 4, 2)
    np.testing.assert_allclose(c[0], [[2 / 3, -1 / 3], [0, 0], [0, 0], [0.3 - 1 / 3, 0.6 - 1 / 3]], atol=1e-6)
    np.testing.assert_allclose(chromaticity(7.0 * px), c, atol=1e-6)  # independent of brightness
    rng = np.random.default_rng(3)
    img = rng.random((7, 6, 2))
    for periodic in (True, False):
        got = block_means(img, 3, periodic)
        want = np.zeros_like(img)
        for r in range(7):
            for q in range(6):
                for dr in (-1, 0, 1):
                    for dq in (-1, 0, 1):
                        rr, qq = (r + dr) % 7, (q + dq) % 6
                        if not periodic:
                            rr, qq = min(max(r + dr, 0), 6), min(max(q + dq, 0), 5)
                        want[r, q] += img[rr, qq] / 9
        np.testing.assert_allclose(got, want, rtol=1e-12)
    mask = rng.random((6, 7)) > 0.5
    for n in (3, 5):
        h = n // 2
        want = np.array([[mask[max(r - h, 0):r + h + 1, max(q - h, 0):q + h + 1].sum() for q in range(7)]
                         for r in range(6)])
        np.testing.assert_array_equal(_box_counts(mask, n), want)


def test_position_features_measure_distance_and_wrap_on_periodic_references():
    # λ·position for a non-periodic reference; on a periodic one λ·(L/2π)(cos, sin) of each axis'
    # phase, so that a feature distance is λ times the chord: (L/π) sin(π Δ / L) per axis, 0 for Δ = L.
    ref = np.random.default_rng(4).random((24, 32, 3)).astype(np.float32)
    params = BlockCopyParams(sizes=(5,), hole_size=3, spatial_weight=0.7)
    flat = ReferenceIndex(ref, params=params, periodic=False)
    pts = np.array([[3.0, 5.0], [10.0, 1.0]])
    np.testing.assert_allclose(flat.position_features(pts), 0.7 * pts, rtol=1e-12)
    wrap = ReferenceIndex(ref, params=params, periodic=True)
    f = wrap.position_features(np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 8.0], [24.0, 32.0], [5.0, 29.0]]))
    assert f.shape == (5, 4)

    def chord(d, L):
        return L / np.pi * np.sin(np.pi * d / L)
    np.testing.assert_allclose(np.linalg.norm(f[1] - f[0]), 0.7 * chord(6, 24), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(f[2] - f[0]), 0.7 * chord(8, 32), rtol=1e-12)
    np.testing.assert_allclose(f[3], f[0], atol=1e-12)  # a whole period away: the same place
    np.testing.assert_allclose(np.linalg.norm(f[4] - f[0]), 0.7 * np.hypot(chord(5, 24), chord(3, 32)), rtol=1e-12)


def test_relight_and_calibrated_gains_at_their_bounds():
    from mitsuba_btf.synthesis.gains import calibrated_gain, relight_gain
    assert relight_gain(0.01, 1.0) == pytest.approx(0.25)  # clipped below at 1 / limit
    assert relight_gain(0.01, 1.0, limit=16.0) == pytest.approx(1 / 16)
    assert relight_gain(0.3, 1.0, limit=16.0) == pytest.approx(0.3)
    assert relight_gain(5.0, 1e-12) == 1.0 and relight_gain(5.0, 2e-12) == pytest.approx(4.0)
    # No calibration without κ or without both means; the factor (T_s / I_s)^κ is clipped both ways.
    assert calibrated_gain(2.0, 0.0, 0.4, 1.0) == 2.0 and calibrated_gain(2.0, 0.1, 0.0, 1.0) == 2.0
    assert calibrated_gain(2.0, 1e-12, 0.4, 1.0) == 2.0 and calibrated_gain(2.0, 0.1, 1e-12, 1.0) == 2.0
    assert calibrated_gain(2.0, 100.0, 1.0, 1.0) == pytest.approx(8.0)  # factor 100 clipped at 4
    assert calibrated_gain(2.0, 100.0, 1.0, 1.0, limit=16.0) == pytest.approx(32.0)
    assert calibrated_gain(2.0, 1.0, 100.0, 1.0, limit=16.0) == pytest.approx(2.0 / 16)


def test_source_map_refusals_name_the_map_and_read_the_recovery_crop(tmp_path):
    import json
    from mitsuba_btf.synthesis.config import _source_map
    from mitsuba_btf.io.images import write_image

    class Samples:  # what _source_map reads of a sample set: the images' shape
        def image(self, i):
            return np.zeros((20, 24, 3), np.float32)
    with pytest.raises(InputError, match=r"^method=coherent needs coords=MAP: the height synthesis' coordinate map$"):
        _source_map(None, None, Samples(), (8, 8))
    write_image(tmp_path / "flat.exr", np.zeros((8, 8), np.float32))
    with pytest.raises(InputError, match=r"flat\.exr: coordinate map must have \(row, col\) channels, got shape \(8, 8"):
        _source_map(tmp_path / "flat.exr", None, Samples(), (8, 8))
    c = np.zeros((8, 10, 3), np.float32)
    c[..., 0], c[..., 1], c[..., 2] = 3.0, 4.0, 99.0
    with pytest.raises(InputError, match=r"^coordinate map 10x8 differs from the height field 12x9$"):
        _source_map(c, None, Samples(), (9, 12))
    got = _source_map(c, None, Samples(), (8, 10))
    assert got.shape == (8, 10, 2) and np.all(got[..., 0] == 3.0) and np.all(got[..., 1] == 4.0)
    # Through a recovery of a 10 x 8 region at (x 2, y 1), resized to 5 x 4: exemplar pixel (r, c)
    # is sample pixel (1 + (r + 0.5) * 2 - 0.5, 2 + (c + 0.5) * 2 - 0.5).
    rec = tmp_path / "recovered"
    rec.mkdir()
    (rec / "recover.json").write_text(json.dumps({"size": [5, 4], "crop": [2, 1, 10, 8]}))
    got = _source_map(c, rec, Samples(), (8, 10))
    np.testing.assert_allclose(got[0, 0], [1 + 3.5 * 2 - 0.5, 2 + 4.5 * 2 - 0.5])
    (rec / "recover.json").write_text("{}")
    with pytest.raises(InputError, match=r"recover\.json: cannot read the recovery's size and crop"):
        _source_map(c, rec, Samples(), (8, 10))


def test_synthesizer_sample_statistics_and_surface_images(capture_set):
    """The synthesizer's per-sample figures, each against its definition."""
    from dataclasses import replace
    from mitsuba_btf.synthesis.synthesizer import LEVEL_SAMPLES, Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    s, h = _samples_and_height(capture_set)
    cfg = SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=s.settings[:2], refs=1,
                          template_albedo=False, block=SMALL, periodic=True, calibration=1.0,
                          calibration_level="absolute", cache_size=2)
    syn = Synthesizer(cfg, s)
    assert syn.template_level() == 1.0
    # The surface-plane image of a rectified sample is the sample itself; the cache keeps cache_size.
    for i in (5, 6, 7):
        np.testing.assert_array_equal(syn.surface_image(i), s.image(i))
    assert len(syn._cache) == 2
    # Means: the sample's gray mean (over the mask where there is one) and the template's mean.
    assert syn.sample_mean(3) == pytest.approx(float(to_gray(s.image(3)).mean()), rel=1e-6)
    masked = Synthesizer(cfg, s)
    masked.mask = np.zeros(s.image(3).shape[:2], bool)
    masked.mask[2:9, 4:12] = True
    assert masked.sample_mean(3) == pytest.approx(float(to_gray(s.image(3))[masked.mask].mean()), rel=1e-6)
    assert syn.sample_brightness(4) == pytest.approx(float(np.mean(syn.sample_template(4))), rel=1e-12)
    # The median level: T_s / I_s over LEVEL_SAMPLES samples spread evenly through the list, ends included.
    med = Synthesizer(replace(cfg, calibration_level="median"), s)
    n = len(s.settings)
    spread = [round(k * (n - 1) / (LEVEL_SAMPLES - 1)) for k in range(LEVEL_SAMPLES)]
    assert spread[0] == 0 and spread[-1] == n - 1
    want = np.median([med.sample_brightness(j) / med.sample_mean(j) for j in spread])
    assert med.template_level() == pytest.approx(want, rel=1e-12)


def test_only_unrotated_surface_references_of_a_coherent_block_copy_are_anchored(capture_set):
    from dataclasses import replace
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    s, h = _samples_and_height(capture_set)
    coords = np.zeros(h.shape + (2,), np.float32)
    cfg = SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=s.settings[:1], refs=1,
                          template_albedo=False, block=SMALL, periodic=True, coords=coords, coherence=0.2)
    plain, turned = ReferenceChoice(0, 1.0, 0.0), ReferenceChoice(0, 1.0, 0.0, 30.0)
    assert plain.identity and not turned.identity
    assert Synthesizer(cfg, s).anchored(plain) and not Synthesizer(cfg, s).anchored(turned)
    for other in (replace(cfg, coherence=0.0), replace(cfg, coords=None),
                  replace(cfg, method="coherent", isotropic=False)):
        assert not Synthesizer(other, s).anchored(plain)
    s.rectified = False
    assert not Synthesizer(cfg, s).anchored(plain)


def _reference_case(capture_set, **options):
    """``(samples, cfg, synthesizer, target, choice)``: a synthesizer of one setting keeping two
    references, a target near sample 3, and sample 5 turned by 40° and reflected."""
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    s, h = _samples_and_height(capture_set)
    cfg = SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=s.settings[:1], refs=1,
                          template_albedo=False, block=SMALL, periodic=True, cache_size=2, **options)
    return s, cfg, Synthesizer(cfg, s), s.settings[3] + np.array([0.0, 10.0, 0.0, 30.0]), \
        ReferenceChoice(5, 1.0, 0.1, 40.0, True)


def test_synthesizer_reference_is_the_warped_sample_with_its_own_params_and_cache(capture_set):
    from dataclasses import replace
    from mitsuba_btf.synthesis.config import REGISTERED_SPATIAL_WEIGHT
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    s, cfg, syn, t, turned = _reference_case(capture_set, registered=True)
    h = cfg.height
    ri = syn.reference(turned, t)
    w = warp_reference(s.image(5), s.settings[5], t, turned, rectified=s.rectified, periodic=True,
                       valid=syn.mask if s.rectified else None, resample=cfg.resample, irradiance=False)
    want = w.image if w.image.ndim == 3 else w.image[..., None]
    np.testing.assert_array_equal(ri.colour, want)
    assert ri.periodic is bool(s.rectified) and ri.params.spatial_weight == 0.0  # rotated: no registration
    assert ri.params.sizes == SMALL.sizes
    ident = syn.reference(ReferenceChoice(5, 1.0, 0.0), t)
    assert s.image(5).shape[:2] == h.shape
    assert ident.params.spatial_weight == REGISTERED_SPATIAL_WEIGHT  # unwarped, on the height field's grid
    # Cached by what the warp depends on: the same choice and target give the same index; a reflected
    # choice's axis follows the target's light azimuth; at most cache_size are kept.
    assert syn.reference(turned, t) is ri
    t2 = t + np.array([0.0, 0.0, 0.0, 15.0])
    assert syn.reference(ReferenceChoice(5, 1.0, 0.0), t2) is ident  # unreflected: the azimuth does not matter
    assert syn.reference(turned, t2) is not ri
    assert len(syn._cache) == 2
    assert Synthesizer(replace(cfg, periodic=False), s).reference(turned, t).periodic is False
    irr = Synthesizer(replace(cfg, irradiance=True), s)
    a = irr.reference(turned, t)
    assert irr.reference(turned, t + np.array([0.0, 0.0, 5.0, 0.0])) is not a  # the light's θ scales it


def test_synthesizer_on_a_sample_grid_takes_quadrilinear_nodes_and_folds_irradiance_into_coherent_weights(tmp_path):
    """On samples forming a regular grid, ``interpolation="quadrilinear"`` blends the grid's nodes; the
    coherent method under ``irradiance`` scales each sample by cos θ_l(target) / cos θ_l(sample)."""
    from mitsuba_btf.io.samples import SampleSet
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    grid = regular_grid(2, 4)
    rng = np.random.default_rng(3)
    imgs = {i: rng.uniform(0.1, 1.0, (12, 12, 3)).astype(np.float32) for i in range(len(grid))}
    s = SampleSet(root=tmp_path, files=[tmp_path / f"{i}.exr" for i in range(len(grid))], settings=grid,
                  _cache=dict(imgs))
    rows, cols = np.meshgrid(np.arange(12), np.arange(12), indexing="ij")
    coords = np.stack([rows, cols], axis=-1).astype(np.float32)
    targets = np.array([[20.0, 30.0, 40.0, 100.0], [50.0, -60.0, 10.0, 200.0]])
    kw = dict(samples=str(tmp_path), height=np.zeros((12, 12), np.float32), albedo=None, settings=targets,
              interpolation="quadrilinear", method="coherent", coords=coords, relight=False, block=SMALL,
              isotropic=False)
    for irradiance in (False, True):
        syn = Synthesizer(SynthesisConfig(irradiance=irradiance, **kw), s)
        assert syn.grid == (2, 4)
        for i, t in enumerate(targets):
            ch = syn.choices(i)
            want_ch = quadrilinear_choices(t, grid, (2, 4))
            assert [(c.index, c.weight) for c in ch] == [(c.index, c.weight) for c in want_ch]
            assert len(ch) > 1 and sum(c.weight for c in ch) == pytest.approx(1.0)
            res, tpl, got_ch = syn.image(i)
            assert tpl is None and got_ch == ch
            np.testing.assert_allclose(res.weights, [c.weight for c in ch])
            scale = [c.weight * (np.cos(np.radians(t[2])) / np.cos(np.radians(grid[c.index, 2])) if irradiance else 1.0)
                     for c in ch]
            want = sum(np.float32(k) * imgs[c.index] for k, c in zip(scale, ch))
            np.testing.assert_allclose(res.image, want, rtol=1e-5, atol=1e-6)


def test_synthesizer_reference_cache_keys_round_at_1e9_and_evict_the_least_recently_used(capture_set):
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    from mitsuba_btf.synthesis.reference import ReferenceChoice
    s, cfg, syn, t, turned = _reference_case(capture_set, irradiance=True)
    a = syn.reference(turned, t)
    # The key rounds its angles (rotation, the reflection's light azimuth, the light's θ) to the ninth
    # decimal: 3e-10° away, the same reference; 0.3° away, another.
    for d in (1e-11, 3e-10):
        assert syn.reference(ReferenceChoice(5, 1.0, 0.1, 40.0 + d, True), t + np.array([0, 0, d, d])) is a
    for d_rot, d_t in ((0.3, [0, 0, 0, 0]), (0, [0, 0, 0, 0.3]), (0, [0, 0, 0.3, 0])):
        syn = Synthesizer(cfg, s)
        a = syn.reference(turned, t)
        b = syn.reference(ReferenceChoice(5, 1.0, 0.1, 40.0 + d_rot, True), t + np.array(d_t))
        assert b is not a
    # Least recently used first: a used again after b, then c evicts b and keeps a.
    c_target = t + np.array([0.0, 0.0, 0.0, 5.0])
    assert syn.reference(turned, t) is a
    c = syn.reference(turned, c_target)
    assert len(syn._cache) == 2 and syn.reference(turned, t) is a and syn.reference(turned, c_target) is c
    assert all(v is not b for v in syn._cache.values())
    # One is always kept, whatever cache_size says.
    one = Synthesizer(SynthesisConfig(**{**cfg.__dict__, "cache_size": 0}), s)
    r = one.reference(turned, t)
    assert len(one._cache) == 1 and one.reference(turned, t) is r
    r2 = one.reference(turned, c_target)
    assert len(one._cache) == 1 and one.reference(turned, c_target) is r2


def test_radiometry_sentence_says_how_pixels_were_made_and_their_convention():
    from types import SimpleNamespace
    from mitsuba_btf.synthesis.driver import _radiometry
    cap = SimpleNamespace(meta={"capture": {}}, encoding="linear")
    photo = SimpleNamespace(meta={}, encoding="srgb")
    cases = [((False, "blockcopy"), "pixels are copied from the sample images"),
             ((False, "coherent"), "pixels are copied from the sample images"),
             ((True, "coherent"), "pixels are sample pixels times template shading ratios"),
             ((True, "blockcopy"), "pixels are sample pixels times one template brightness ratio per reference")]
    for (relight, method), how in cases:
        cfg = SimpleNamespace(relight=relight, method=method)
        assert _radiometry(cap, cfg) == (how + ", so values keep their radiometric convention (linear radiance"
                                         " under a unit-irradiance directional light, the capture simulator's)")
        assert _radiometry(photo, cfg) == how + ", so values keep their radiometric convention (srgb decoded to linear)"


def test_template_lobe_is_fitted_only_where_templates_can_carry_it(capture_set, monkeypatch):
    from mitsuba_btf.synthesis import config
    from mitsuba_btf.synthesis.gloss import GlossLobe
    s = load_sample_set(capture_set)
    lobe = GlossLobe(alpha=0.2, specular=0.05, diffuse_scale=0.9, gain=1.1)
    monkeypatch.setattr(config, "fit_gloss_to_recovery", lambda samples, recovered: lobe)
    tl = config._template_lobe
    for method, relight in (("blockcopy", True), ("blockcopy", False), ("coherent", True)):
        assert tl(True, s, object(), True, method, relight) == lobe.as_dict()
        assert tl("auto", s, object(), True, method, relight) == lobe.as_dict()
    # Coherent synthesis without relighting renders no template: "auto" leaves the lobe out, True refuses.
    assert tl("auto", s, object(), True, "coherent", False) is None
    with pytest.raises(InputError, match=r"template_gloss needs templates \(relight\)$"):
        tl(True, s, object(), True, "coherent", False)
    with pytest.raises(InputError, match=r"needs a recovery folder \(recovered\), templates with the albedo$"):
        tl(True, s, None, False, "blockcopy", True)
    monkeypatch.setattr(config, "fit_gloss_to_recovery", lambda samples, recovered: None)
    assert tl("auto", s, object(), True, "blockcopy", True) is None  # nothing to fit: no lobe
    assert tl(lobe, s, None, False, "coherent", False) == lobe.as_dict()  # a given lobe is kept as it is
    assert tl(False, s, object(), True, "blockcopy", True) is None and tl(None, s, None, True, "x", True) is None


def test_synthesis_description_hashes_the_coordinate_map(capture_set):
    import hashlib
    from mitsuba_btf.synthesis.config import SynthesisConfig
    s, h = _samples_and_height(capture_set)
    coords = np.random.default_rng(0).uniform(0, 10, h.shape + (2,))
    base = dict(samples=str(s.root), height=h, albedo=None, settings=s.settings[:1], refs=1, block=SMALL)
    assert SynthesisConfig(**base).describe()["coords_sha1"] is None
    d = SynthesisConfig(coords=coords, **base).describe()
    assert d["coords_sha1"] == hashlib.sha1(coords.astype(np.float32).tobytes()).hexdigest()


def test_block_copy_gains_undo_the_irradiance_scaling_and_the_albedo_colour_reaches_the_blend(capture_set, monkeypatch):
    """Under ``irradiance`` the warped references carry cos θ_l(target) / cos θ_l(sample): each brightness
    gain carries the inverse, so the gains differ from those without it by exactly that factor."""
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.synthesis import synthesizer
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    s, h = _samples_and_height(capture_set)
    albedo = read_image(capture_set / "truth" / "albedo.exr")
    seen = []
    real = synthesizer.synthesize_image
    monkeypatch.setattr(synthesizer, "synthesize_image", lambda *a, **kw: seen.append(kw) or real(*a, **kw))
    t = np.array([[20.0, 40.0, 55.0, -120.0]])
    cfg = dict(samples=str(s.root), height=h, albedo=albedo, settings=t, refs=3, template_spp=4,
               block=BlockCopyParams(sizes=(9, 5), hole_size=3, colour_weight=0.5), calibration=1.0,
               calibration_level="absolute")
    plain = Synthesizer(SynthesisConfig(irradiance=False, **cfg), s)
    _, _, ch = plain.image(0)
    lit = Synthesizer(SynthesisConfig(irradiance=True, **cfg), s)
    lit.image(0)
    g0, g1 = np.array(seen[0]["gains"]), np.array(seen[1]["gains"])
    want = np.cos(np.radians(s.settings[[c.index for c in ch], 2])) / np.cos(np.radians(t[0, 2]))
    assert np.ptp(want) > 0.05  # the references' lights differ: a wrong angle shows
    np.testing.assert_allclose(g1 / g0, want, rtol=1e-9)
    for kw, syn in ((seen[0], plain), (seen[1], lit)):
        assert kw["chroma"] is syn.target_chroma
        np.testing.assert_allclose(kw["chroma"], chromaticity(albedo), atol=1e-6)


def test_synthesis_progress_counts_every_setting_and_starts_at_the_finished_ones(capture_set, tmp_path, monkeypatch):
    from contextlib import contextmanager
    from mitsuba_btf.render.capture import load_truth
    from mitsuba_btf.synthesis import driver
    bars = []

    @contextmanager
    def bar(enabled, total, desc, initial=0, **options):
        bars.append(dict(enabled=enabled, total=total, desc=desc, initial=initial, advanced=0))
        yield lambda: bars[-1].update(advanced=bars[-1]["advanced"] + 1)

    monkeypatch.setattr(driver, "progress_bar", bar)
    truth = load_truth(capture_set)
    kw = dict(settings=regular_grid(2, 3)[::9], refs=1, block=SMALL.as_dict(), relight=False)
    n = len(kw["settings"])
    synthesize_btf(capture_set, truth["height"], tmp_path / "p.btf", limit=1, **kw)
    synthesize_btf(capture_set, truth["height"], tmp_path / "p.btf", resume=True, progress=False, **kw)
    assert bars == [dict(enabled=True, total=n, desc="synthesize", initial=0, advanced=1),
                    dict(enabled=False, total=n, desc="synthesize", initial=1, advanced=n - 1)]


def _window_maxima(ranks, cand, radius):
    """Candidates whose rank is the highest among the candidates within Chebyshev ``radius`` (loops)."""
    H, W = ranks.shape
    out = np.zeros_like(cand)
    for y in range(H):
        for x in range(W):
            if cand[y, x]:
                win = np.s_[max(0, y - radius):y + radius + 1, max(0, x - radius):x + radius + 1]
                out[y, x] = ranks[y, x] >= ranks[win][cand[win]].max()
    return out


def test_local_maxima_ignore_non_candidates_whatever_their_rank():
    from mitsuba_btf.synthesis.blockcopy import _local_maxima
    rng = np.random.default_rng(1)
    ranks = rng.permutation(20 * 24).reshape(20, 24).astype(np.int32)
    cand = rng.random((20, 24)) < 0.4
    # The lowest rank, alone among non-candidates: still a maximum.
    j = np.argwhere(ranks == 0)[0]
    ranks[tuple(j)], ranks[0, 0] = ranks[0, 0], 0
    cand[:3, :3] = False
    cand[0, 0] = True
    for r in (1, 2, 4):
        np.testing.assert_array_equal(_local_maxima(ranks, cand, r), _window_maxima(ranks, cand, r))
    assert _local_maxima(ranks, cand, 2)[0, 0]


def test_block_copy_first_pass_proposes_every_rank_maximum_one_smallest_block_apart():
    """With one size, the first pass pastes a block at every priority maximum within ``size - 1``
    (no two such blocks overlap); its counts accumulate over passes; ``prefer_large`` favours larger blocks."""
    from mitsuba_btf.synthesis.blockcopy import equalize, priority_ranks
    tpl = to_gray(_texture(40, 4))
    ref = _texture(40, 5)
    one = BlockCopyParams(sizes=(5,), hole_size=3, max_passes=1)
    res = block_copy(tpl, ReferenceIndex(ref, params=one, periodic=True), one, np.random.default_rng(8))
    ranks = priority_ranks(equalize(tpl), one, np.random.default_rng(8))
    want = int(_window_maxima(ranks, np.ones(tpl.shape, bool), 4).sum())
    assert res.stats["passes"] == 1 and res.stats["blocks"] == {5: want}
    two = BlockCopyParams(sizes=(9, 5), hole_size=3, max_passes=1)
    counts = []
    for passes in (1, 2, 3):
        p = BlockCopyParams(sizes=(9, 5), hole_size=3, max_passes=passes)
        r = block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p, np.random.default_rng(8))
        counts.append(r.stats["blocks"])
    for a, b in zip(counts, counts[1:]):  # later passes add blocks to the counts of the earlier ones
        assert all(b[n] >= a[n] for n in (9, 5)) and sum(b.values()) > sum(a.values())
    large = BlockCopyParams(sizes=(9, 5), hole_size=3, max_passes=1, prefer_large=1e6)
    r0 = block_copy(tpl, ReferenceIndex(ref, params=two, periodic=True), two, np.random.default_rng(8))
    r1 = block_copy(tpl, ReferenceIndex(ref, params=large, periodic=True), large, np.random.default_rng(8))
    assert r1.stats["blocks"][9] > r0.stats["blocks"][9]


def test_spatial_cost_wraps_on_periodic_references_only():
    p = BlockCopyParams(sizes=(5,), hole_size=3, spatial_weight=0.5)
    ref = _texture(24, 1)[:20]
    per = ReferenceIndex(ref, params=p, periodic=True)
    flat = ReferenceIndex(ref, params=p, periodic=False)
    a = np.array([[0, 0], [0, 0], [3, 5], [19, 23]])
    b = np.array([[19, 23], [10, 12], [3, 5], [0, 1]])
    np.testing.assert_allclose(per.spatial_cost(a, b), 0.25 * np.array([1 + 1, 100 + 144, 0, 1 + 2 ** 2]))
    np.testing.assert_allclose(flat.spatial_cost(a, b), 0.25 * np.array([19 ** 2 + 23 ** 2, 244, 0, 19 ** 2 + 22 ** 2]))
    off = ReferenceIndex(ref.astype(np.float64), params=BlockCopyParams(sizes=(5,), hole_size=3), periodic=True)
    assert off.colour.dtype == np.float32 and np.array_equal(off.colour, ref)  # stored as float32
    np.testing.assert_array_equal(off.spatial_cost(a, b), np.zeros(4))


def test_hole_fill_continues_copied_blocks_front_by_front_on_a_wide_template():
    """On a periodic reference every hole pixel next to a copied one has a continuation, so the fronts
    never search; the trace keeps the first front's image; with no block pass there is no mean cost."""
    tpl = to_gray(_texture(48, 6))[:24, :40]  # wider than high: rows and columns are bounded apart
    ref = _texture(40, 7)
    p = BlockCopyParams(sizes=(9, 5), hole_size=3, max_passes=1)
    res = block_copy(tpl, ReferenceIndex(ref, params=p, periodic=True), p, np.random.default_rng(2), trace=True,
                     template_periodic=False)
    st = res.stats
    assert st["hole_passes"] >= 2 and st["hole_blocks"] > 0 and st["hole_searches"] == 0
    assert set(res.stages) == {"priority", "blocks", "hole_filling", "final"}
    first, final = res.stages["hole_filling"], res.stages["final"]
    assert not np.array_equal(first, final) and np.array_equal(final, res.image)
    # The first front fills exactly the holes next to the copied blocks (4-neighbourhood); the
    # canvas starts as NaN.
    copied = ~np.isnan(res.stages["blocks"]).any(axis=-1)
    assert 0 < copied.mean() < 0.5
    near = copied.copy()
    near[1:] |= copied[:-1]
    near[:-1] |= copied[1:]
    near[:, 1:] |= copied[:, :-1]
    near[:, :-1] |= copied[:, 1:]
    np.testing.assert_array_equal(~np.isnan(first).any(axis=-1), near)
    none = BlockCopyParams(sizes=(9, 5), hole_size=3, max_passes=0)
    r0 = block_copy(tpl, ReferenceIndex(ref, params=none, periodic=True), none, np.random.default_rng(2))
    assert np.isnan(r0.stats["mean_cost"]) and r0.stats["passes"] == 0 and r0.stats["hole_passes"] > 0
    # One seed block, then fronts: every pixel is the reference pixel its source names.
    np.testing.assert_array_equal(r0.image, ref[r0.source[..., 0], r0.source[..., 1]])


def test_reference_index_takes_gray_references_and_a_given_gray_version():
    from mitsuba_btf.io.images import to_gray
    from mitsuba_btf.synthesis.blockcopy import equalize
    col = _texture(24, 3)
    g = to_gray(col)
    flat = ReferenceIndex(g, params=SMALL, periodic=True)
    assert flat.colour.shape == (24, 24, 1) and np.array_equal(flat.colour[..., 0], g)
    res = block_copy(g, flat, SMALL, np.random.default_rng(0))
    assert res.image.shape == (24, 24, 1)
    # The gray version matched against defaults to the luminance; a given one replaces it.
    np.testing.assert_array_equal(ReferenceIndex(col, params=SMALL).gray_eq, equalize(g))
    other = col[..., 2] * 2.0 + 0.1 * col[..., 0]
    np.testing.assert_array_equal(ReferenceIndex(col, params=SMALL, gray=other).gray_eq, equalize(other))


def test_reference_index_takes_blocks_whole_from_inside_a_non_periodic_reference():
    ref = _texture(24, 2)[:20]
    flat = ReferenceIndex(ref, params=SMALL, periodic=False)
    for n in (9, 5, 3):
        h = n // 2
        want = np.zeros((20, 24), bool)
        want[h:20 - h, h:24 - h] = True
        np.testing.assert_array_equal(flat.block_ok[n], want)
        assert ReferenceIndex(ref, params=SMALL, periodic=True).block_ok[n].all()
    with pytest.raises(ValueError, match=r"^reference 6x8 too small for 9x9 blocks$"):
        ReferenceIndex(ref[:8, :6], params=SMALL, periodic=False)


def test_equalize_gives_mid_ranks_exactly_with_and_without_a_mask():
    a = np.array([[0.0, 0.0, 1.0], [5.0, 2.0, 0.0]], np.float32)
    np.testing.assert_allclose(equalize(a), np.array([[1.5, 1.5, 3.5], [5.5, 4.5, 1.5]]) / 6, rtol=1e-6)
    b = np.array([[3.0, 1.0, 3.0], [1.0, 0.0, 7.0]], np.float32)  # ties after the smallest value
    np.testing.assert_allclose(equalize(b), np.array([[4.0, 2.0, 4.0], [2.0, 0.5, 5.5]]) / 6, rtol=1e-6)
    m = np.array([[False, True, True], [False, True, False]])  # the distribution of 0, 1, 2
    # Each value's (count below + count at or below) / 2 among the masked ones, / 3.
    np.testing.assert_allclose(equalize(a, m), np.array([[0.5, 0.5, 1.5], [3.0, 2.5, 0.5]]) / 3, rtol=1e-6)
    assert equalize(a, np.zeros_like(m)).tolist() == np.zeros_like(a).tolist()


@pytest.mark.parametrize("bad,message", [
    (dict(sizes=(9, 4)), r"block sizes must be odd and positive, got \(9, 4\)"),
    (dict(sizes=()), r"block sizes must be odd and positive, got \(\)"),
    (dict(hole_size=2), r"hole_size must be odd and positive, got 2"),
    (dict(hole_size=-1), r"hole_size must be odd and positive, got -1"),
    (dict(basis=0), r"basis, candidates, max_positions must be positive, max_passes >= 0"),
    (dict(candidates=0), r"basis, candidates, max_positions must be positive, max_passes >= 0"),
    (dict(max_positions=0), r"basis, candidates, max_positions must be positive, max_passes >= 0"),
    (dict(max_passes=-1), r"basis, candidates, max_positions must be positive, max_passes >= 0"),
    (dict(eps=-0.1), r"eps, spatial_weight, colour_weight and prefer_large must be >= 0"),
    (dict(prefer_large=-1.0), r"eps, spatial_weight, colour_weight and prefer_large must be >= 0"),
])
def test_block_copy_params_refuse_each_bad_value_by_name(bad, message):
    with pytest.raises(ValueError, match="^" + message + "$"):
        BlockCopyParams(**bad)


def test_block_copy_params_take_the_smallest_good_values_and_index_at_most_max_positions():
    p = BlockCopyParams(sizes=(5, 9, 5), hole_size=1, basis=1, candidates=1, max_positions=1, max_passes=0)
    assert p.sizes == (9, 5)
    ri = ReferenceIndex(_texture(64, 1), params=BlockCopyParams(sizes=(5,), hole_size=3, max_positions=100),
                        periodic=True)
    # A stride of ceil(sqrt(64² / 100)) = 7 pixels: 10 × 10 positions.
    assert len(ri.positions[5]) == 100 and set(np.unique(ri.positions[5][:, 0])) == set(range(0, 64, 7))


def test_synthesizer_builds_its_template_renderer_for_what_it_renders(capture_set, monkeypatch):
    from mitsuba_btf.synthesis import synthesizer
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    from mitsuba_btf.synthesis.gloss import GlossLobe, lobe_bsdf
    made = []

    class Recorder:
        def __init__(self, *args, **kw):
            made.append((args, kw))

    monkeypatch.setattr(synthesizer, "TemplateRenderer", Recorder)
    s, h = _samples_and_height(capture_set)
    t = np.array([[20.0, 0.0, 35.0, 10.0], [55.0, 90.0, 10.0, 0.0]])
    base = dict(samples=str(s.root), height=h, albedo=None, settings=t, refs=1, block=SMALL, template_spp=3)
    Synthesizer(SynthesisConfig(relight=False, **base))  # no sample set given: loaded from cfg.samples
    (args, kw), = made
    assert args[0] is base["height"] and args[3] == 3
    assert kw == dict(max_theta_deg=55.0, bsdf=None, albedo_key="reflectance", albedo_scale=1.0, extend="wrap",
                      normals=None)
    # Relit, the samples' own settings are rendered too; a lobe makes the templates glossy.
    lobe = GlossLobe(alpha=0.3, specular=0.04, diffuse_scale=0.8, gain=1.0).as_dict()
    syn = Synthesizer(SynthesisConfig(relight=True, template_lobe=lobe, **base), s)
    kw = made[-1][1]
    assert kw["max_theta_deg"] == max(55.0, float(np.max(s.settings[:, [0, 2]]))) > 55.0
    assert kw["bsdf"] == lobe_bsdf(lobe) and kw["albedo_key"] == "diffuse_reflectance"
    assert kw["albedo_scale"] == 0.8 and isinstance(syn.templates, Recorder)
    # Coherent synthesis without relighting renders no template at all.
    coords = np.zeros(h.shape + (2,), np.float32)
    none = Synthesizer(SynthesisConfig(relight=False, method="coherent", coords=coords, isotropic=False, **base), s)
    assert none.templates is None and len(made) == 2
    # Matching colour needs a colour to match: an RGB albedo (and RGB samples).
    colour = dict(base, block=BlockCopyParams(sizes=(9, 5), hole_size=3, colour_weight=0.5))
    with pytest.raises(InputError, match=r"colour matching \(colour_weight\) needs an RGB albedo and RGB samples$"):
        Synthesizer(SynthesisConfig(relight=False, **colour), s)
    with pytest.raises(InputError, match="needs an RGB albedo"):
        Synthesizer(SynthesisConfig(relight=False, **dict(colour, albedo=np.ones(h.shape, np.float32))), s)
    with pytest.raises(InputError, match="needs an RGB albedo"):
        Synthesizer(SynthesisConfig(relight=False, **dict(colour, albedo=np.ones(h.shape + (1,), np.float32))), s)


def test_resolve_resamples_to_the_size_asked_and_refuses_it_for_registered_synthesis(capture_set):
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.synthesis.config import SynthesisConfig
    from mitsuba_btf.synthesis.options import SynthesisOptions
    s, h = _samples_and_height(capture_set)
    a = read_image(capture_set / "truth" / "albedo.exr")
    t = s.settings[:2]
    cfg = SynthesisConfig.resolve(SynthesisOptions(size=20, settings=t), s, h, a)
    assert cfg.height.shape == (20, 20) and cfg.albedo.shape == (20, 20, 3) and h.shape != (20, 20)
    same = SynthesisConfig.resolve(SynthesisOptions(size=h.shape[0], settings=t, registered=True), s, h, a)
    assert same.height.shape == h.shape and same.registered
    with pytest.raises(InputError, match=r"^registered synthesis keeps the samples' grid: do not resample \(size\)$"):
        SynthesisConfig.resolve(SynthesisOptions(size=20, settings=t, registered=True), s, h, a)


def test_block_copy_defaults_trace_and_priority_without_levels():
    """The block copy's default parameters, its stage trace, and priorities without levels."""
    from mitsuba_btf.synthesis.blockcopy import equalize, priority_ranks
    tpl = to_gray(_texture(32, 2))
    ref = _texture(32, 3)
    ri = ReferenceIndex(ref, params=SMALL, periodic=True)
    a = block_copy(tpl, ri, SMALL)  # no generator: the one seeded 0
    np.testing.assert_array_equal(a.image, block_copy(tpl, ri, SMALL, np.random.default_rng(0)).image)
    assert a.stages == {}  # no trace, no stages
    # Without priority levels: the Harris response's order, ties broken by the generator.
    from skimage.feature import corner_harris
    flat = BlockCopyParams(sizes=(9, 5), hole_size=3, priority_levels=0)
    T = equalize(tpl)
    r = priority_ranks(T, flat, np.random.default_rng(5))
    resp = corner_harris(T.astype(np.float64), sigma=flat.harris_sigma).ravel()
    assert sorted(r.ravel().tolist()) == list(range(T.size))
    assert np.all(np.diff(resp[np.argsort(r.ravel())]) >= 0)


def test_reference_index_masks_a_periodic_reference_and_wraps_its_colour_means():
    from mitsuba_btf.synthesis.blockcopy import block_means
    ref = _texture(24, 4)
    valid = np.ones((24, 24), bool)
    valid[:, 10:13] = False
    p = BlockCopyParams(sizes=(5,), hole_size=3, colour_weight=0.5)
    ri = ReferenceIndex(ref, valid, p, periodic=True)
    # A block is taken only where it lies wholly on valid pixels, wrapping at the borders.
    for n in (5, 3):
        h = n // 2
        want = np.array([[all(valid[(y + dy) % 24, (x + dx) % 24] for dy in range(-h, h + 1) for dx in range(-h, h + 1))
                          for x in range(24)] for y in range(24)])
        np.testing.assert_array_equal(ri.block_ok[n], want)
    np.testing.assert_allclose(ri.chroma[5], block_means(chromaticity(ri.colour), 5, True), atol=1e-7)
    assert not np.allclose(ri.chroma[5], block_means(chromaticity(ri.colour), 5, False), atol=1e-5)
    # The colour cost is λ_c² |Δ chroma|².
    cand = np.array([[[3, 4], [10, 2]]])
    target = np.array([[0.05, -0.02]])
    d = ri.chroma[5][cand[..., 0], cand[..., 1]] - target[:, None]
    np.testing.assert_allclose(ri.colour_cost(5, cand, target), 0.25 * (d ** 2).sum(-1), rtol=1e-6)


def test_driver_colour_default_job_samples_and_refusal_paths(capture_set, tmp_path):
    from mitsuba_btf.execution import Executor
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.synthesis import config, driver
    from mitsuba_btf.synthesis.options import DEFAULT_COLOUR_WEIGHT, SynthesisOptions
    s = load_sample_set(capture_set)
    a = read_image(capture_set / "truth" / "albedo.exr")
    assert config._block_params(SynthesisOptions(), a, s).colour_weight == DEFAULT_COLOUR_WEIGHT > 0
    assert config._block_params(SynthesisOptions(), a[..., 0], s).colour_weight == 0.0
    assert config._block_params(SynthesisOptions(method="coherent"), a, s).colour_weight == 0.0
    # Local workers read the set from its folder: an unmodified set is not sent, a modified one refused.
    h = read_image(capture_set / "truth" / "height.exr")
    h = h[..., 0] if h.ndim == 3 else h
    cfg = config.SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=s.settings[:2], refs=1,
                                 block=SMALL)
    ex = Executor(workers=2)
    assert driver._job_samples(cfg, s, ex, 4) is None
    edited = load_sample_set(capture_set)
    edited.settings = edited.settings + 1.0
    with pytest.raises(ValueError, match="workers > 1 need the sample set as written in its folder"):
        driver._job_samples(cfg, edited, ex, 4)
    assert driver._job_samples(cfg, edited, Executor(workers=1), 4) is edited
    with pytest.raises(InputError, match=r"^template_gloss must be 'auto', a bool or a lobe, got 'maybe'$"):
        config._template_lobe("maybe", s, None, True, "blockcopy", True)


def test_synthesizer_anchors_the_unrotated_surface_reference_to_the_coordinate_map(capture_set, monkeypatch):
    from mitsuba_btf.synthesis import synthesizer
    from mitsuba_btf.synthesis.synthesizer import Synthesizer
    from mitsuba_btf.synthesis.config import SynthesisConfig
    s, h = _samples_and_height(capture_set)
    seen = []
    real = synthesizer.synthesize_image
    monkeypatch.setattr(synthesizer, "synthesize_image", lambda *a, **kw: seen.append(kw) or real(*a, **kw))
    rows, cols = np.meshgrid(np.arange(h.shape[0]), np.arange(h.shape[1]), indexing="ij")
    coords = np.stack([rows, cols], -1).astype(np.float32)
    syn = Synthesizer(SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=s.settings[[4, 9]], refs=2,
                                      block=SMALL, coords=coords, coherence=1.0, relight=False, isotropic=False), s)
    for i in (0, 1):
        _, _, ch = syn.image(i)
        anchors = seen[-1]["anchors"]
        assert len(anchors) == len(ch) and any(c.identity for c in ch)
        for c, a in zip(ch, anchors):
            assert (a is coords) if c.identity else (a is None)


def test_resolve_passes_every_option_on(capture_set):
    """The resolved configuration carries each option, and its defaults follow the inputs."""
    from dataclasses import replace
    from mitsuba_btf.io.images import read_image
    from mitsuba_btf.synthesis import config
    from mitsuba_btf.synthesis.config import REGISTERED_SPATIAL_WEIGHT, SynthesisConfig
    from mitsuba_btf.synthesis.options import SynthesisOptions
    s, h = _samples_and_height(capture_set)
    a = read_image(capture_set / "truth" / "albedo.exr")
    t = s.settings[:2]
    o = SynthesisOptions(settings=t, irradiance=True)
    cfg = SynthesisConfig.resolve(o, s, h, a)
    assert cfg.irradiance is True and cfg.block == config._block_params(o, a, s) and cfg.block.colour_weight > 0
    assert cfg.template_albedo is True and cfg.periodic is True  # an albedo; a simulated capture: periodic
    assert SynthesisConfig.resolve(SynthesisOptions(settings=t), s, h, None).template_albedo is False
    assert SynthesisConfig.resolve(replace(o, template_albedo=False), s, h, a).template_albedo is False
    assert SynthesisConfig.resolve(replace(o, template_albedo=True), s, h, a).template_albedo is True
    assert SynthesisConfig.resolve(replace(o, periodic=False), s, h, a).periodic is False
    photos = replace(s, meta={}, _cache={})
    assert SynthesisConfig.resolve(o, photos, h, a).periodic is False  # rectified photos need not tile
    # The lobe's conditions see the resolved template_albedo: only the recovery is missing.
    with pytest.raises(InputError, match=r"template_gloss needs a recovery folder \(recovered\)$"):
        SynthesisConfig.resolve(replace(o, template_gloss=True), s, h, a)
    unrect = replace(s, rectified=False, _cache={})
    with pytest.raises(InputError, match=r"needs a recovery folder \(recovered\), rectified samples$"):
        config._template_lobe(True, unrect, None, True, "blockcopy", True)
    d = replace(cfg, registered=True).describe()
    assert d["registered_spatial_weight"] == REGISTERED_SPATIAL_WEIGHT and cfg.describe()["registered_spatial_weight"] == 0.0
    with pytest.raises(InputError, match="coherent synthesis needs coords"):
        SynthesisConfig(samples=str(s.root), height=h, albedo=None, settings=t, refs=1, method="coherent",
                        isotropic=False)
    assert BlockCopyParams(sizes=(1,), hole_size=1).sizes == (1,)


def test_synthesize_btf_limit_zero_synthesizes_nothing_and_names_an_array_height(capture_set, tmp_path, monkeypatch):
    from mitsuba_btf.execution import Executor
    from mitsuba_btf.render.capture import load_truth
    from mitsuba_btf.synthesis import config, driver, synthesizer
    truth = load_truth(capture_set)
    kw = dict(settings=regular_grid(2, 3)[::9], refs=2, block=SMALL.as_dict(), relight=False, progress=False)
    b = synthesize_btf(capture_set, truth["height"], tmp_path / "p.btf", limit=0, **kw)
    assert len(b.missing()) == len(kw["settings"]) and b.meta["height_field"] == "array"
    s = load_sample_set(capture_set)
    cfg = config.SynthesisConfig(samples=str(s.root), height=truth["height"], albedo=None, settings=s.settings[:2],
                                 refs=1, block=SMALL)
    assert driver._job_samples(cfg, s, Executor(workers=2), 1) is s  # one task: run here, the set as given
    edited = load_sample_set(capture_set)
    edited.settings = edited.settings + 1.0
    with pytest.raises(ValueError, match=r"^workers > 1 need the sample set as written in its folder \(this one was modified\)$"):
        driver._job_samples(cfg, edited, Executor(workers=2), 4)
    # The Eq. 8 weights reach the blend as the choices give them.
    seen = []
    real = synthesizer.synthesize_image
    monkeypatch.setattr(synthesizer, "synthesize_image", lambda *a, **k: seen.append(a) or real(*a, **k))
    syn = synthesizer.Synthesizer(config.SynthesisConfig(samples=str(s.root), height=truth["height"], albedo=None,
                                                    settings=np.array([[25.0, 20.0, 40.0, 170.0]]), refs=3,
                                                    block=SMALL, relight=False), s)
    _, _, ch = syn.image(0)
    assert seen[-1][2] == [c.weight for c in ch] and np.ptp([c.weight for c in ch]) > 0


def test_a_prepared_template_gives_the_raw_templates_block_copy():
    """The template's side computed once (``PreparedTemplate``, shared by an image's references)
    gives each reference the block copy of the raw template: same pixels and sources, with and
    without the colour term, periodic or mirrored; a preparation for other sizes is refused."""
    from mitsuba_btf.synthesis.blockcopy import PreparedTemplate
    ref, tpl = _texture(40, 3), to_gray(_texture(32, 8))
    chroma = chromaticity(_texture(32, 8))
    for params, c in ((SMALL, None), (BlockCopyParams(sizes=(5, 3), hole_size=3, colour_weight=0.5), chroma)):
        ri = ReferenceIndex(ref, params=params, periodic=True)
        for periodic in (True, False):
            raw = block_copy(tpl, ri, params, np.random.default_rng(4), template_periodic=periodic, chroma=c)
            prep = PreparedTemplate(tpl, params, periodic, c)
            for _ in range(2):  # a second reference reuses the preparation
                got = block_copy(prep, ri, params, np.random.default_rng(4))
                np.testing.assert_array_equal(got.image, raw.image)
                np.testing.assert_array_equal(got.source, raw.source)
    # Its blocks at the border are the template's, wrapped or mirrored; its hues the chroma's block means.
    corner = np.array([[0, 0], [31, 5]])
    for periodic, mode in ((True, "wrap"), (False, "reflect")):
        prep = PreparedTemplate(tpl, SMALL, periodic, chroma)
        padded = np.pad(equalize(tpl), 4, mode=mode)
        np.testing.assert_array_equal(prep.blocks_at(9, corner)[0], padded[:9, :9])
        np.testing.assert_array_equal(prep.blocks_at(3, corner)[1], padded[34:37, 8:11])
        means = np.pad(chroma, ((2, 2), (2, 2), (0, 0)), mode="wrap" if periodic else "edge")[31:36, 5:10].mean((0, 1))
        np.testing.assert_allclose(prep.hue(5, corner)[1], means, rtol=1e-5)
    with pytest.raises(ValueError, match="prepared template was made with other block sizes"):
        block_copy(PreparedTemplate(tpl, SMALL), ReferenceIndex(ref, params=BlockCopyParams(sizes=(3,)), periodic=True),
                   BlockCopyParams(sizes=(3,)))


def _block_copy_cases():
    """Single-size block copies that exercise every term: (params, reference index, block_copy keywords)."""
    ref, tpl = _texture(40, 3), to_gray(_texture(32, 8))
    chroma = chromaticity(_texture(32, 8))
    valid = np.ones((40, 40), bool)
    valid[:6, :9] = False
    anchor = np.stack(np.meshgrid(np.arange(32.0), np.arange(32.0), indexing="ij"), -1) * 1.2
    for n, passes in ((3, 64), (5, 2), (3, 1)):
        plain = BlockCopyParams(sizes=(n,), hole_size=3, max_passes=passes)
        yield plain, ReferenceIndex(ref, params=plain, periodic=True), {}
        yield plain, ReferenceIndex(ref, valid, params=plain, periodic=False), {"template_periodic": False}
        pulled = BlockCopyParams(sizes=(n,), hole_size=3, max_passes=passes, spatial_weight=0.05)
        yield pulled, ReferenceIndex(ref, params=pulled, periodic=True), {"anchor": anchor}
        yield pulled, ReferenceIndex(ref, valid, params=pulled, periodic=False), {"anchor": anchor}
        hued = BlockCopyParams(sizes=(n,), hole_size=3, max_passes=passes, colour_weight=0.5)
        yield hued, ReferenceIndex(ref, params=hued, periodic=True), {"chroma": chroma}
    yield tpl


def test_one_size_block_phase_walks_to_the_passes_blocks(monkeypatch):
    """With one block size the greedy walk (one search batch) places exactly the blocks, passes and
    first-pass stage of the batched passes, whatever the terms and ``max_passes``."""
    from mitsuba_btf.synthesis import blockcopy
    *cases, tpl = _block_copy_cases()
    for params, ri, kw in cases:
        fast = block_copy(tpl, ri, params, np.random.default_rng(5), trace=True, **kw)
        with monkeypatch.context() as m:
            m.setattr(blockcopy, "_greedy_phase", blockcopy._pass_phase)
            slow = block_copy(tpl, ri, params, np.random.default_rng(5), trace=True, **kw)
        for key in ("passes", "blocks", "searches", "hole_passes", "hole_blocks", "hole_searches"):
            assert fast.stats[key] == slow.stats[key], (params, key)
        assert fast.stats["mean_cost"] == pytest.approx(slow.stats["mean_cost"], rel=1e-6)  # float32 cache
        for a, b in ((fast.image, slow.image), (fast.source, slow.source), (fast.size_map, slow.size_map),
                     (fast.stages["priority"], slow.stages["priority"])):
            np.testing.assert_array_equal(a, b)


def test_each_hole_pixel_takes_the_neighbour_continuation_of_least_exact_cost():
    """The first hole front, checked against the definition: every hole pixel next to a copied one
    copies the continuation of a copied 4-neighbour's source that ``ReferenceIndex.score`` rates best
    (spatial, colour and validity terms included)."""
    from mitsuba_btf.synthesis.blockcopy import PreparedTemplate
    *cases, tpl = _block_copy_cases()
    checked = 0
    for params, ri, kw in cases:
        res = block_copy(tpl, ri, params, np.random.default_rng(5), trace=True, **kw)
        prep = PreparedTemplate(tpl, params, kw.get("template_periodic", True), kw.get("chroma"))
        covered = ~np.isnan(res.stages["blocks"]).any(-1)
        H, W = covered.shape
        for y, x in zip(*np.nonzero(~covered)):
            cands = []
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                ny, nx = y + dy, x + dx
                if 0 <= ny < H and 0 <= nx < W and covered[ny, nx]:
                    c = res.source[ny, nx] - (dy, dx)
                    if ri.periodic:
                        c = np.mod(c, ri.shape)
                    elif not (0 <= c[0] < ri.shape[0] and 0 <= c[1] < ri.shape[1] and ri.block_ok[3][c[0], c[1]]):
                        continue
                    cands.append(c)
            if not cands:
                continue
            ctr = np.array([[y, x]])
            where = ctr if "anchor" not in kw else kw["anchor"][y, x][None]
            cost = ri.score(3, prep.blocks_at(3, ctr), where, np.array(cands)[None], prep.hue(3, ctr))[0]
            np.testing.assert_array_equal(res.source[y, x], cands[int(np.argmin(cost))])
            checked += 1
    assert checked > 1000


def test_greedy_rounds_are_the_rounds_of_the_parallel_greedy_passes():
    """The one-walk rounds against the passes run literally: each round selects every undecided pixel
    that outranks its undecided pixels within ``reach`` and removes their undecided neighbours."""
    from mitsuba_btf.synthesis.blockcopy_kernels import greedy_rounds
    rounds = []
    for seed, (H, W), reach in ((0, (23, 31), 2), (1, (17, 17), 4), (2, (9, 40), 1)):
        rng = np.random.default_rng(seed)
        # Smooth ranks make long chains (many rounds); the noise breaks ties.
        ranks = np.argsort(np.argsort((to_gray(_texture(48, seed))[:H, :W] + 1e-3 * rng.random((H, W))).ravel()))
        want = np.zeros(H * W, np.int32)
        undecided = np.ones((H, W), bool)
        r = 0
        grid = ranks.reshape(H, W)
        while undecided.any():
            r += 1
            joins = []
            for y, x in zip(*np.nonzero(undecided)):
                win = (slice(max(0, y - reach), y + reach + 1), slice(max(0, x - reach), x + reach + 1))
                if grid[y, x] == grid[win][undecided[win]].max():
                    joins.append((y, x))
            for y, x in joins:
                want[y * W + x] = r
            for y, x in joins:
                win = (slice(max(0, y - reach), y + reach + 1), slice(max(0, x - reach), x + reach + 1))
                sub = want.reshape(H, W)[win]
                sub[undecided[win] & (sub == 0)] = -r
                undecided[win] = False
        order = np.argsort(-ranks)
        got = greedy_rounds(order, H, W, reach)
        rounds.append(r)
        np.testing.assert_array_equal(got, want)
    assert max(rounds) > 3
