import json

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (selects the variant)
import mitsuba as mi
from mitsuba_btf.render import HeightFieldRenderer
from mitsuba_btf.warp import rectify
from conftest import run_cli

vectorized = not mi.variant().startswith("scalar")
needs_vec = pytest.mark.skipif(not vectorized, reason="needs a vectorized (llvm/cuda) Mitsuba variant")

SETTINGS = [(0, 0, 0, 0), (30, 45, 60, 90), (45, 120, 30, -60), (70, -90, 75, 10)]


@pytest.mark.parametrize("plane", ["surface", "view"])
def test_flat_lambertian_radiometry(plane):
    rho = 0.6
    r = HeightFieldRenderer(np.zeros((16, 16)), albedo=np.full((16, 16, 3), rho, np.float32), spp=4,
                            view_plane=plane == "view")
    for s in SETTINGS:
        img = r.render(s, plane=plane)
        expect = rho * np.cos(np.radians(s[2])) / np.pi
        assert abs(img.mean() - expect) < 0.01 * expect, (s, img.mean(), expect)
        g = r.render(s, plane=plane, channels="gray")
        assert g.shape == (16, 16) and abs(g.mean() - expect) < 0.01 * expect


def _bump(n=48, amp=8.0, sigma=4.0):
    y, x = np.mgrid[0:n, 0:n] + 0.5
    return amp * np.exp(-((x - n / 2) ** 2 + (y - n / 2) ** 2) / (2 * sigma ** 2))


def test_bump_casts_shadow_away_from_light():
    h = _bump()
    r = HeightFieldRenderer(h, albedo=np.full(h.shape + (3,), 0.5, np.float32), spp=8)
    img = r.render((0, 0, 70, 0), channels="gray")  # light from +x (columns increasing)
    row = slice(20, 28)
    left = img[row, 4:12].mean()    # cast shadow on the side away from the light (x < bump)
    right = img[row, 32:40].mean()  # the lit side beyond the bump
    flat = 0.5 * np.cos(np.radians(70)) / np.pi
    assert left < 0.3 * flat and right > 0.8 * flat
    # Light from +y (up = smaller rows): the shadow falls below the bump (larger rows).
    img = r.render((0, 0, 70, 90), channels="gray")
    assert img[36:44, 20:28].mean() < 0.3 * flat and img[8:16, 20:28].mean() > 0.8 * flat


def test_meshes_shade_with_the_height_fields_own_normals():
    from mitsuba_btf.render import heightfield_mesh
    from mitsuba_btf.surface import normals_from_height
    rng = np.random.default_rng(2)
    h = 3.0 * rng.random((12, 10))  # steep at the pixel scale, where face-normal averages differ most
    b = 3
    vn = np.array(mi.traverse(heightfield_mesh(h, border=b))["vertex_normals"]).reshape(12 + 2 * b, 10 + 2 * b, 3)
    want = np.pad(normals_from_height(h), ((b, b), (b, b), (0, 0)), mode="wrap")
    np.testing.assert_allclose(vn, want, atol=1e-6)


@needs_vec
def test_unshadowed_render_follows_the_truth_normals():
    # No shadows or interreflection, view from above: a texel's value is the Lambertian shading of
    # the truth normals, seen through the box pixel (about the [1/8, 3/4, 1/8]² footprint of recovery).
    from scipy.ndimage import gaussian_filter
    from mitsuba_btf.recovery.hfs import footprint_filter
    from mitsuba_btf.surface import normals_from_height
    h = 4.0 * gaussian_filter(np.random.default_rng(3).normal(size=(32, 32)), 1.0, mode="wrap")
    L = np.array([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))])
    want = footprint_filter(0.5 / np.pi * np.clip(normals_from_height(h) @ L, 0, None), 0.125)
    err = []
    for mitsuba_normals in (False, True):
        r = HeightFieldRenderer(h, albedo=np.full(h.shape + (3,), 0.5, np.float32), spp=64, shadows=False,
                                interreflection=False)
        if mitsuba_normals:  # what the meshes used to shade with
            r.mesh.recompute_vertex_normals()
        err.append(np.mean(np.abs(r.render((0, 0, 40, 0), channels="gray") - want)) / want.mean())
    assert err[0] < 0.07 and err[0] < 0.75 * err[1], err


@needs_vec
def test_shadows_switch():
    h = _bump()
    r = HeightFieldRenderer(h, albedo=np.full(h.shape + (3,), 0.5, np.float32), spp=4, shadows=False)
    img = r.render((0, 0, 70, 0), channels="gray")
    flat = 0.5 * np.cos(np.radians(70)) / np.pi
    assert img[20:28, 4:12].mean() > 0.8 * flat  # no cast shadow


def test_rectified_views_line_up():
    rng = np.random.default_rng(0)
    n = 48
    alb = np.full((n, n, 3), 0.2, np.float32)
    for _ in range(25):
        r0, c0 = rng.integers(0, n - 3, 2)
        alb[r0:r0 + 3, c0:c0 + 3] = 0.9
    h = 0.3 * rng.normal(size=(n, n))
    r = HeightFieldRenderer(h, albedo=alb, spp=8)
    ref = r.render((0, 0, 0, 0), channels="gray")
    for s in [(45, 0, 0, 0), (60, 90, 20, 45), (50, -135, 30, 180)]:
        img = r.render(s, channels="gray")
        c0 = np.corrcoef(ref.ravel(), img.ravel())[0, 1]
        shifted = max(np.corrcoef(np.roll(ref, k, ax).ravel(), img.ravel())[0, 1] for k in (-2, 2) for ax in (0, 1))
        assert c0 > 0.85 and c0 > shifted + 0.2, (s, c0, shifted)


def test_view_plane_rectifies_to_surface_plane():
    n = 64
    y, x = np.mgrid[0:n, 0:n]
    alb = (0.3 + 0.5 * (((x // 8) + (y // 8)) % 2)).astype(np.float32)
    r = HeightFieldRenderer(np.zeros((n, n)), albedo=alb, spp=8, view_plane=True)
    s = (50, 30, 20, 0)
    surf = r.render(s, channels="gray")
    back = rectify(r.render(s, plane="view", channels="gray"), 50, 30, mode="wrap")
    inner = (slice(16, 48), slice(16, 48))
    assert np.corrcoef(surf[inner].ravel(), back[inner].ravel())[0, 1] > 0.95


@needs_vec
def test_templates_compile_once():
    rng = np.random.default_rng(1)
    r = HeightFieldRenderer(rng.normal(size=(32, 32)), spp=4)
    r.render((10, 0, 20, 0))
    before = dict(r.kernel_stats)
    settings = np.column_stack([rng.uniform(0, 80, 10), rng.uniform(-180, 180, 10),
                                rng.uniform(0, 80, 10), rng.uniform(-180, 180, 10)])
    for i, s in enumerate(settings):
        r.render(s, seed=i)
    assert r.kernel_stats["launches"] > before["launches"]
    assert r.kernel_stats["compiled"] == before["compiled"], r.kernel_stats


@needs_vec
def test_tracer_matches_mitsuba_path_integrator():
    from mitsuba_btf.materials import generate
    from mitsuba_btf.directions import angles_to_vector
    m = generate("pebbles", 40, 3)
    r = HeightFieldRenderer(m.height, m.albedo, m.bsdf, m.albedo_key, spp=64)
    s = (35, 20, 55, -70)
    mine = r.render(s)
    scene = mi.load_dict({
        "type": "scene", "hf": r.mesh, "integrator": {"type": "path", "max_depth": 3},
        "light": {"type": "directional", "direction": (-angles_to_vector(s[2], s[3])).tolist(), "irradiance": 1.0},
        "sensor": {"type": "orthographic", "near_clip": 1e-4, "far_clip": 1e7, "to_world": r._sensor_to_world(s[0], s[1], "surface"),
                   "film": {"type": "hdrfilm", "width": 40, "height": 40, "pixel_format": "rgb", "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 64}}})
    ref = np.array(mi.render(scene))[..., :3]
    assert abs(mine.mean() - ref.mean()) < 0.01 * ref.mean()
    assert np.corrcoef(mine.ravel(), ref.ravel())[0, 1] > 0.99


def test_interreflection_brightens_crevices():
    y, x = np.mgrid[0:32, 0:32]
    h = 6.0 * np.sin(2 * np.pi * x / 8.0)  # deep periodic grooves
    alb = np.full((32, 32, 3), 0.8, np.float32)
    lit = HeightFieldRenderer(h, alb, spp=16, max_depth=4, indirect_every=1).render((0, 0, 30, 90), channels="gray")
    direct = HeightFieldRenderer(h, alb, spp=16, interreflection=False).render((0, 0, 30, 90), channels="gray")
    assert lit.mean() > 1.05 * direct.mean()


def test_capture_cli(tmp_path):
    out = tmp_path / "cap"
    r = run_cli("capture", "plaster", out, "--size", "24", "--conditions", "grid:2x3", "--spp", "2", "--preview", "--quiet")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "samples.json").read_text())
    assert len(meta["images"]) == 36 and meta["rectified"] is True
    for f in ("truth/height.exr", "truth/albedo.exr", "truth/normals.exr", "contact_sheet.png", "previews/s0000.png"):
        assert (out / f).is_file(), f
    assert run_cli("validate", out).returncode == 0
    # A given height field, unrectified.
    out2 = tmp_path / "cap2"
    r = run_cli("capture", "roughplastic", out2, "--height", out / "truth/height.exr", "--conditions", "curet92",
                "--spp", "1", "--unrectified", "--quiet")
    assert r.returncode == 0, r.stderr
    meta2 = json.loads((out2 / "samples.json").read_text())
    assert meta2["rectified"] is False and len(meta2["images"]) == 92 and meta2["images"][0]["file"].startswith("c")


def test_capture_bad_input(tmp_path):
    r = run_cli("capture", "velvet", tmp_path / "x")
    assert r.returncode == 2 and "unknown material" in r.stderr and not (tmp_path / "x").exists()
    (tmp_path / "h.exr").write_bytes(b"garbage")
    r = run_cli("capture", "plaster", tmp_path / "y", "--height", tmp_path / "h.exr")
    assert r.returncode == 2 and "h.exr" in r.stderr and not (tmp_path / "y").exists()
    r = run_cli("capture", "plaster", tmp_path / "z", "--conditions", tmp_path / "missing.csv")
    assert r.returncode == 2 and "missing.csv" in r.stderr and not (tmp_path / "z").exists()


@pytest.mark.parametrize("spp, strata", [(4, (2, 2)), (8, (2, 4)), (6, (2, 3)), (5, (1, 5))])
def test_a_pixels_samples_fall_one_in_each_stratum(spp, strata):
    """The film positions of a pixel's samples are jittered in a kx × ky grid: every stratum holds one
    sample, and the samples stay inside their pixel."""
    import drjit as dr
    if not HeightFieldRenderer(np.zeros((6, 5), np.float32), spp=spp).vectorized:
        pytest.skip("the wavefront tracer needs a vectorized variant")
    r = HeightFieldRenderer(np.zeros((6, 5), np.float32), spp=spp)
    r.sampler.seed(3, 6 * 5 * spp)
    ray = r._rays(0.0, 0.0, "surface", spp)
    x, y = (np.asarray(c.numpy()).reshape(6 * 5, spp) for c in (ray.o.x, ray.o.y))
    col, row = np.arange(30) % 5, np.arange(30) // 5
    fx, fy = x - col[:, None], (6 - y) - row[:, None]   # offsets inside the pixel, y down
    assert fx.min() >= 0 and fx.max() < 1 and fy.min() >= 0 and fy.max() < 1
    kx, ky = strata
    cell = np.floor(fx * kx).astype(int) * ky + np.floor(fy * ky).astype(int)
    assert all(sorted(c) == list(range(spp)) for c in cell)


def test_one_sample_in_indirect_every_carries_the_interreflection_from_any_lane():
    """Per pixel exactly spp / indirect_every samples continue the path; which lanes they are changes
    from pixel to pixel and with the seed, so the interreflection is not gathered from one stratum."""
    r = HeightFieldRenderer(np.zeros((16, 16), np.float32), spp=4, indirect_every=2)
    if not r.vectorized:
        pytest.skip("the wavefront tracer needs a vectorized variant")
    n = 16 * 16 * 4
    c0 = np.asarray(r._carries(n, 4, seed=1).numpy()).reshape(256, 4)
    c1 = np.asarray(r._carries(n, 4, seed=2).numpy()).reshape(256, 4)
    assert (c0.sum(1) == 2).all() and (c1.sum(1) == 2).all()
    share = c0.mean(0)
    assert np.all(np.abs(share - 0.5) < 0.1)       # every lane carries about half the time
    assert not np.array_equal(c0, c1)
