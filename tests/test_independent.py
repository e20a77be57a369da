"""The independent numpy renderer (mitsuba_btf.render.independent) against Mitsuba where both apply."""

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (variant)
from mitsuba_btf.render import HeightFieldRenderer
from mitsuba_btf.render.independent import GGXLobe, normals, render

SETTINGS = ([0, 0, 0, 0], [30, 0, 45, 90], [60, 120, 30, -60], [45, -30, 70, 150])


def _bump(size=48, amp=4.0, sigma=6.0):
    y, x = np.mgrid[0:size, 0:size].astype(float)
    return amp * np.exp(-((x - size / 2) ** 2 + (y - size / 2) ** 2) / (2 * sigma ** 2))


def test_a_flat_lambertian_plane_is_rho_cos_over_pi_as_in_mitsuba():
    h = np.zeros((16, 16))
    mi = HeightFieldRenderer(h, np.full((16, 16, 3), 0.5, np.float32), spp=4, max_depth=2)
    for c in SETTINGS:
        img = render(h, 0.5, c)
        want = 0.5 * np.cos(np.radians(c[2])) / np.pi
        assert np.allclose(img, want, rtol=1e-6)
        assert np.allclose(mi.render(c)[..., 0], img, rtol=2e-3)


def test_a_flat_ggx_mirror_lobe_matches_mitsuba_roughconductor():
    h = np.zeros((12, 12))
    for alpha in (0.15, 0.4):
        mi = HeightFieldRenderer(h, None, {"type": "roughconductor", "material": "none", "distribution": "ggx",
                                           "alpha": alpha}, spp=4, max_depth=2)
        for c in ([30, 0, 30, 180], [45, 0, 50, 170], [20, 40, 60, -130], [60, 0, 60, 180]):
            ours = render(h, 0.0, c, lobe=GGXLobe(alpha, 1.0, None)).mean()
            theirs = mi.render(c)[..., 0].mean()
            assert ours == pytest.approx(theirs, rel=0.01), (alpha, c)


def test_a_bump_without_shadows_matches_mitsuba_pixel_for_pixel():
    h = _bump()
    mi = HeightFieldRenderer(h, np.full(h.shape + (3,), 0.6, np.float32), spp=64, max_depth=2, shadows=False)
    for c in SETTINGS:
        ours = render(h, 0.6, c, shadows=False, samples=4)
        theirs = mi.render(c, seed=3)[..., 0]
        err = np.abs(ours - theirs).mean() / theirs.mean()
        assert err < 0.01, (c, err)
    # The normals it shades with: the field's central differences at the texel centres, in the
    # material frame (x along columns, y against rows).
    n = normals(h)
    d_row, d_col = np.gradient(h)
    norm = np.sqrt(1 + d_col ** 2 + d_row ** 2)
    inner = np.s_[1:-1, 1:-1]
    assert np.allclose(n[..., 0][inner], (-d_col / norm)[inner], atol=1e-5)
    assert np.allclose(n[..., 1][inner], (d_row / norm)[inner], atol=1e-5)
    assert n[24, 30, 0] > 0.1 and n[30, 24, 1] < -0.1  # right of the top faces +x; below it in the image, -y


def test_cast_shadows_fall_where_mitsuba_puts_them():
    h = _bump(amp=6.0, sigma=4.0)
    mi = HeightFieldRenderer(h, np.full(h.shape + (3,), 0.6, np.float32), spp=64, max_depth=2)
    for c in ([0, 0, 75, 180], [0, 0, 70, 60]):
        lit = render(h, 0.6, c, shadows=False, samples=4)
        ours = render(h, 0.6, c, samples=4)
        theirs = mi.render(c, seed=1)[..., 0]
        shadow_ours = ours < 0.5 * lit
        shadow_mi = theirs < 0.5 * lit
        assert shadow_ours.sum() > 40  # a real shadow
        assert (shadow_ours ^ shadow_mi).sum() <= 0.15 * shadow_ours.sum(), c


def test_seen_points_follow_parallax_and_shadows():
    from mitsuba_btf.render.independent import seen_points
    # A raised flat plateau: seen from overhead every pixel shows its own texel, all lit.
    h = np.full((32, 32), 2.0)
    u, v, lit = seen_points(h, [0, 0, 30, 0])
    rows, cols = np.mgrid[0:32, 0:32]
    assert np.allclose(u, (cols + 0.5) / 32) and np.allclose(v, (rows + 0.5) / 32) and lit.all()
    # Seen at 45° along +x, a plateau 2 px above the mean plane is seen 2 px toward +x (parallax).
    u, v, _ = seen_points(h, [45, 0, 0, 0])
    assert np.allclose(u * 32 - (cols + 0.5), 2.0, atol=1e-3) and np.allclose(v, (rows + 0.5) / 32)
    # A tall bump lit from low on one side shadows the other side, as the renderer's own shadows do.
    b = _bump(amp=6.0, sigma=4.0)
    _, _, lit = seen_points(b, [0, 0, 75, 180])
    unshadowed = render(b, 0.6, [0, 0, 75, 180], shadows=False, samples=1)
    dark = (render(b, 0.6, [0, 0, 75, 180], samples=1) < 0.5 * unshadowed) | (unshadowed == 0)  # shadowed or facing away
    assert (~lit).sum() > 40 and ((~lit) ^ dark).sum() <= 0.05 * dark.sum()
