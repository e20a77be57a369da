"""The layout rule of BTF synthesis: at the samples' own layout, each texel is read at its own sample point."""

import json

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (selects the variant)
from mitsuba_btf.directions import direction_distance, eq8_weights, setting_distance
from mitsuba_btf.io.images import read_image, write_image
from mitsuba_btf.io.samples import load_sample_set, write_sample_set
from mitsuba_btf.render.heightfield import heightfield_arrays
from mitsuba_btf.render.renderer import HeightFieldRenderer
from mitsuba_btf.synthesis import SynthesisOptions, synthesize_btf
from mitsuba_btf.synthesis.config import SynthesisConfig
from mitsuba_btf.synthesis.synthesizer import Synthesizer
from mitsuba_btf.synthesis.template import sink_outside

N = 40
LIGHTS = np.array([[0, 0, 30, 0], [0, 0, 30, 90], [0, 0, 30, 180], [0, 0, 30, -90], [0, 0, 15, 45],
                   [0, 0, 45, -135]], float)
HELD = np.array([0, 0, 35, 30], float)


def _scene():
    """A non-periodic photo-like patch: pebbles on a slope, a textured albedo, a disc mask."""
    y, x = np.mgrid[0:N, 0:N].astype(np.float64)
    rng = np.random.default_rng(4)
    h = 0.05 * x
    for cy, cx in rng.uniform(6, N - 6, size=(7, 2)):
        h += 3.0 * np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / 8.0)
    alb = np.clip(0.5 + 0.15 * rng.standard_normal((N, N, 3)), 0.1, 0.9)
    mask = (y - N / 2) ** 2 + (x - N / 2) ** 2 < (0.45 * N) ** 2
    h[~mask] = h[mask].min()  # an object on a floor: outside the mask is no surface of it
    return h.astype(np.float32), alb.astype(np.float32), mask


@pytest.fixture(scope="module")
def photo_set(tmp_path_factory):
    """Samples rendered under LIGHTS (with the held-out truth), and a recovery folder holding the true height."""
    root = tmp_path_factory.mktemp("layout")
    h, alb, mask = _scene()
    r = HeightFieldRenderer(h, albedo=alb, spp=64, border=0)
    imgs = [r.render(s, seed=1 + k) for k, s in enumerate(LIGHTS)]
    write_sample_set(root / "samples", imgs, LIGHTS, mask=mask)
    rec = root / "rec"
    rec.mkdir()
    write_image(rec / "height.exr", h)
    write_image(rec / "albedo.exr", alb)
    from mitsuba_btf.surface import normals_from_height
    write_image(rec / "normals.exr", normals_from_height(h, periodic=False))
    (rec / "recover.json").write_text(json.dumps({"size": [N, N], "crop": None}))
    return {"samples": root / "samples", "rec": rec, "h": h, "alb": alb, "mask": mask,
            "held": r.render(HELD, seed=99), "imgs": imgs}


def _btf(p, out, **kw):
    opts = {"recovered": p["rec"], "template_gloss": None, "pixel_type": "float", "progress": False, **kw}
    return synthesize_btf(p["samples"], p["rec"] / "height.exr", out, albedo=p["rec"] / "albedo.exr", **opts)


def _psnr_in(a, b, mask):
    return 10 * np.log10(1.0 / np.mean((a[mask] - b[mask]) ** 2))


def test_at_a_samples_own_setting_the_layout_rule_gives_the_sample_itself(photo_set, tmp_path):
    p = photo_set
    own = _btf(p, tmp_path / "own", settings=LIGHTS[[1, 4]], refs=1)
    assert own.meta["params"]["layout_copy"] == "own" and own.meta["params"]["isotropic"] is False
    for n, k in enumerate((1, 4)):
        assert np.allclose(own.image_at(n), p["imgs"][k], atol=1e-6)
    off = _btf(p, tmp_path / "off", settings=LIGHTS[[1, 4]], refs=1, layout_copy="off")
    assert "layout_copy" not in off.meta["params"]
    assert not np.allclose(off.image_at(0)[p["mask"]], p["imgs"][1][p["mask"]], atol=1e-3)


def test_the_layout_rule_predicts_a_held_out_light_better_than_the_free_block_copy(photo_set, tmp_path):
    p = photo_set
    own = _btf(p, tmp_path / "own", settings=HELD[None])
    off = _btf(p, tmp_path / "off", settings=HELD[None], layout_copy="off")
    m = p["mask"]
    a, b = _psnr_in(own.image_at(0), p["held"], m), _psnr_in(off.image_at(0), p["held"], m)
    assert a > 30 and a > b + 6, (a, b)


def _config(p, **kw):
    s = load_sample_set(p["samples"])
    o = SynthesisOptions(settings=HELD[None], recovered=p["rec"], template_gloss=None, **kw)
    return s, o


def test_the_layout_rule_holds_only_where_the_output_lies_on_the_samples(photo_set, tmp_path):
    p = photo_set
    s, o = _config(p)
    assert SynthesisConfig.resolve(o, s, p["h"], p["alb"]).layout
    # Another height field on the same grid is not the samples' layout.
    assert not SynthesisConfig.resolve(o, s, p["h"] * 1.01, p["alb"]).layout
    for kw in ({"layout_copy": "off"}, {"size": 32}, {"relight": False}, {"irradiance": True}):
        s2, o2 = _config(p, **kw)
        assert not SynthesisConfig.resolve(o2, s2, p["h"], p["alb"]).layout, kw
    ident = np.stack(np.meshgrid(np.arange(N), np.arange(N), indexing="ij"), -1).astype(np.float32)
    s3, o3 = _config(p, coords=ident)
    assert not SynthesisConfig.resolve(o3, s3, p["h"], p["alb"]).layout  # "own" does not follow a map
    s4, o4 = _config(p, coords=ident, layout_copy="map")
    cfg = SynthesisConfig.resolve(o4, s4, p["h"] * 1.01, p["alb"])
    assert cfg.layout and cfg.describe()["layout_copy"] == "map"
    with pytest.raises(Exception, match="layout_copy"):
        SynthesisOptions(layout_copy="sometimes")


def test_layout_references_are_the_nearest_directions_unrotated(photo_set):
    p = photo_set
    s, o = _config(p, refs=2)
    syn = Synthesizer(SynthesisConfig.resolve(o, s, p["h"], p["alb"]), s)
    syn.cfg.settings = np.array([[0, 0, 8, 0]], float)
    ch = syn.choices(0)
    # Light 4 (15° at azimuth 45°) is 11° from the target; by Eq. 6's coordinates it is 46° away,
    # farther than light 0 (30° at azimuth 0: 22°).
    assert [c.index for c in ch] == [4, 0] and all(c.identity for c in ch)
    assert syn.cfg.isotropic is False


def test_templates_sink_what_lies_outside_the_mask(photo_set):
    p = photo_set
    s, o = _config(p)
    h = p["h"].copy()
    h[~p["mask"]] = 50.0  # a wall where the recovery had no surface
    syn = Synthesizer(SynthesisConfig.resolve(o, s, p["h"], p["alb"]), s)
    # A patch of photos has no known surroundings: the templates continue it by a floor, not periodically.
    assert syn.templates.renderer.extend == "lowest"
    s2, o2 = _config(p, layout_copy="off")
    assert Synthesizer(SynthesisConfig.resolve(o2, s2, p["h"], p["alb"]), s2).templates.renderer.extend == "wrap"
    th = syn.template_height()
    assert np.array_equal(th[p["mask"]], p["h"][p["mask"]])
    assert np.all(th[~p["mask"]] == p["h"][p["mask"]].min())
    assert np.array_equal(sink_outside(h, p["mask"])[~p["mask"]], np.full((~p["mask"]).sum(), h[p["mask"]].min()))
    assert np.array_equal(sink_outside(h, None), h) and np.array_equal(sink_outside(h, np.ones_like(p["mask"])), h)
    with pytest.raises(ValueError, match="differ in size"):
        sink_outside(h, p["mask"][:-1])


def test_a_floor_extension_casts_no_shadow_onto_the_patch():
    h = np.zeros((16, 16), np.float32)
    h[:, -1] = 20.0  # a high column at the patch's right edge: wrapped, it stands left of column 0
    pos, nrm, _, _ = heightfield_arrays(h, border=4, extend="lowest")
    z = pos[:, 2].reshape(24, 24)
    assert np.all(z[:, :4] == 0) and np.all(z[:4] == 0) and np.allclose(nrm.reshape(24, 24, 3)[:4, :, 2], 1)
    pos_w, _, _, _ = heightfield_arrays(h, border=4, extend="wrap")
    assert np.all(pos_w[:, 2].reshape(24, 24)[4:-4, 3] == 20)
    with pytest.raises(ValueError, match="extend must be one of"):
        heightfield_arrays(h, border=2, extend="mirror")
    light = [0, 0, 60, 180]  # light from -x: the wrapped column would shadow the left of the patch
    lit_floor = HeightFieldRenderer(h, border=8, extend="lowest", spp=4).render(light, channels="gray")
    lit_wrap = HeightFieldRenderer(h, border=8, extend="wrap", spp=4).render(light, channels="gray")
    assert lit_floor[:, :4].min() > 0.5 * lit_floor[:, 6:10].mean()
    assert lit_wrap[:, :4].mean() < 0.5 * lit_floor[:, :4].mean()


def test_direction_distance_is_the_angle_between_the_directions():
    a = np.array([0, 0, 6, 0], float)
    b = np.array([0, 0, 6, 180], float)
    assert direction_distance(a, b) == pytest.approx(np.radians(12))
    assert setting_distance(a, b) == pytest.approx(np.radians(180))
    c = np.array([20, 40, 30, 40], float)
    d = np.array([25, 40, 50, 40], float)  # equal azimuths: Eq. 6 and the direction distance agree
    assert direction_distance(c, d, beta=2.0) == pytest.approx(float(setting_distance(c, d, beta=2.0)))
    idx, w, dist = eq8_weights(a, np.stack([b, [0, 0, 30, 0]]), m=2, directions=True)
    assert idx[0, 0] == 0 and dist[0, 0] == pytest.approx(np.radians(12))
    with pytest.raises(ValueError, match="not both"):
        eq8_weights(a, b[None], isotropic=True, directions=True)


def test_choose_relief_takes_the_scale_whose_templates_predict_the_left_out_samples():
    from mitsuba_btf.synthesis.layout import RELIEF_SCALES, choose_relief
    from mitsuba_btf.synthesis.coherent import identity_coords
    rng = np.random.default_rng(5)
    base = rng.uniform(0.2, 0.8, size=(16, 18, 3)).astype(np.float32)
    settings = np.array([[0, 0, 20, a] for a in range(0, 360, 45)], float)
    shade = rng.uniform(0.3, 1.0, size=(len(settings), 16, 18)).astype(np.float32)

    def templates(scale, idx):  # scale 0.5 is the samples' own shading; the others differ
        return [shade[k] ** (1.0 + 4 * abs(scale - 0.5)) for k in idx]

    images = lambda k: base * shade[k][..., None]  # noqa: E731
    best, errors = choose_relief(templates, images, settings, identity_coords((16, 18)), None, 2, 1.0, 8.0)
    assert best == 0.5 and set(errors) == set(RELIEF_SCALES)
    # The ratio's floor keeps even the right templates from being exact; the wrong ones are far worse.
    assert errors[0.5] < 0.3 * min(v for k, v in errors.items() if k != 0.5)
    valid = np.zeros((16, 18), bool)
    valid[:4] = True
    assert choose_relief(templates, images, settings, identity_coords((16, 18)), valid, 2, 1.0, 8.0)[0] == 0.5


def test_the_templates_take_the_recovered_normals_and_the_relief_that_predicts_the_samples(photo_set):
    p = photo_set
    s, o = _config(p)
    cfg = SynthesisConfig.resolve(o, s, p["h"], p["alb"])
    # The recovery here is the true relief, which cast the samples' shadows: auto keeps it whole.
    assert cfg.template_relief == 1.0
    assert np.array_equal(cfg.template_normals, read_image(p["rec"] / "normals.exr"))
    d = cfg.describe()
    assert d["template_relief"] == 1.0 and len(d["normals_sha1"]) == 40
    s2, o2 = _config(p, template_relief=0.25)
    assert SynthesisConfig.resolve(o2, s2, p["h"], p["alb"]).template_relief == 0.25
    s3, o3 = _config(p, layout_copy="off")
    off = SynthesisConfig.resolve(o3, s3, p["h"], p["alb"])
    assert off.template_normals is None and "template_relief" not in off.describe()
    for bad in (-1.0, "flat", float("nan")):
        with pytest.raises(Exception, match="template_relief"):
            SynthesisOptions(template_relief=bad)


def test_the_command_line_passes_the_layout_options_and_registered(photo_set, tmp_path):
    from conftest import run_cli
    p = photo_set
    (tmp_path / "s.txt").write_text("0 0 35 30\n")
    common = ["synthesize", p["samples"], "--height", p["rec"] / "height.exr", "--albedo", p["rec"] / "albedo.exr",
              "--recovered", p["rec"], "--settings", tmp_path / "s.txt", "--no-template-gloss", "--workers", "1",
              "--quiet"]
    r = run_cli(*common, tmp_path / "a.btf", "--template-relief", "0.25")
    assert r.returncode == 0, r.stderr[-2000:]
    params = json.loads((tmp_path / "a.btf" / "btf.json").read_text())["meta"]["params"]
    assert params["layout_copy"] == "own" and params["template_relief"] == 0.25
    r = run_cli(*common, tmp_path / "b.btf", "--layout-copy", "off", "--registered")
    assert r.returncode == 0, r.stderr[-2000:]
    params = json.loads((tmp_path / "b.btf" / "btf.json").read_text())["meta"]["params"]
    assert "layout_copy" not in params and params["registered"] is True


def test_outside_the_mask_the_references_are_blended_as_they_are(photo_set, tmp_path):
    p = photo_set
    b = _btf(p, tmp_path / "b", settings=HELD[None], refs=1)
    s = load_sample_set(p["samples"])
    from mitsuba_btf.synthesis import choose_references
    k = choose_references(HELD, s.settings, 1, directions=True)[0].index
    out = ~p["mask"]
    assert np.allclose(b.image_at(0)[out], p["imgs"][k][out], atol=1e-6)
    assert not np.allclose(b.image_at(0)[p["mask"]], p["imgs"][k][p["mask"]], atol=1e-3)  # relit inside


def test_the_relighting_ratio_keeps_a_change_of_light_level_exact():
    # A lower light darkens every pixel by one factor: the ratio is that factor everywhere, shadows
    # included; a floor shared by both templates would pull it toward 1 (a brighter BTF).
    from mitsuba_btf.synthesis.coherent import RATIO_MAX, relight_ratio
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, 1.0, (16, 16)).astype(np.float32)
    s[:4] = 0.0  # shadowed in both
    for k in (0.25, 0.6, 2.0):
        assert np.allclose(relight_ratio(k * s, s), k, rtol=1e-5)
    assert np.all(relight_ratio(100 * s, s) <= RATIO_MAX)
