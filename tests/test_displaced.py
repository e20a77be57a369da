"""A height field as real geometry on a scene object (``mitsuba_btf.render.displaced``)."""

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401
import mitsuba as mi

from mitsuba_btf.render.displaced import Surface, displaced_arrays, displaced_mesh


def test_surface_sizes_keep_the_texel_and_refuse_nonsense():
    s = Surface("rectangle", 256, 128, 2.0)
    assert s.tiles((64, 32)) == (8.0, 2.0)
    assert s.texel_world() == pytest.approx(4.0 / 256)
    assert s.tile_world((64, 32)) == pytest.approx(0.5)
    c = Surface("cylinder", 100, 40, 0.5)
    assert c.length_u == pytest.approx(np.pi) and c.length_v == pytest.approx(2.0)
    with pytest.raises(ValueError, match="kind"):
        Surface("torus", 8, 8, 1.0)
    with pytest.raises(ValueError, match="2x2"):
        Surface("rectangle", 1, 8, 1.0)


def test_vertices_sit_on_the_object_moved_along_its_normal_by_the_height():
    h = np.zeros((4, 4))
    h[1, 2] = 2.0
    s = Surface("rectangle", 8, 8, 1.0)
    pos, nrm, uv, faces = displaced_arrays(s, h)
    # One texel of margin on every side of the 8 x 8 texels.
    assert pos.shape == (100, 3) and faces.shape == (2 * 81, 3)
    grid = pos.reshape(10, 10, 3)
    # Texel (row 1, col 2) of the patch and its repeats: uv (2.5/8, 1.5/8) -> x = -1 + 2u, y = -1 + 2v.
    assert grid[2, 3, :2] == pytest.approx([-1 + 2 * 2.5 / 8, -1 + 2 * 1.5 / 8])
    assert grid[2, 3, 2] == pytest.approx(2.0 * s.texel_world())
    assert grid[6, 7, 2] == pytest.approx(2.0 * s.texel_world()) and grid[2, 4, 2] == 0.0
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    # Faces are counter-clockwise seen from +z: their normals point out of the object.
    a, b, c = (pos[faces[:, k]] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)
    cyl = Surface("cylinder", 16, 4, 1.0)
    pos, nrm, uv, faces = displaced_arrays(cyl, np.zeros((4, 4)))
    assert np.allclose(np.hypot(pos[:, 0], pos[:, 1]), 1.0, atol=1e-6)
    a, b, c = (pos[faces[:, k]] for k in range(3))
    outward = np.sum(np.cross(b - a, c - a) * (a + b + c) * [1, 1, 0], axis=1)
    assert np.all(outward > 0) and faces.max() < len(pos)  # the seam closes onto the first column


def _render(surface, obj, spp=32, seed=0):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": 3},
         "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[0, -5, 1.6], target=[0, 0, 0],
                                                                              up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 96, "height": 72}, "sampler": {"type": "independent",
                                                                                      "sample_count": spp}},
         "light": {"type": "point", "position": [-3, 3, 2.0], "intensity": {"type": "rgb", "value": 40}},
         "object": obj}
    return np.array(mi.render(mi.load_dict(d), seed=seed))[..., :3]


def test_the_displaced_relief_casts_the_shadows_its_btf_shows(tmp_path):
    # An asymmetric relief (a sawtooth in x, a ramp in y) captured as a BTF and rendered on a plane
    # through the plugin must match its displaced geometry far better than the geometry mirrored in
    # either direction: the frames of the mesh and of the plugin agree.
    from mitsuba_btf.materials import Material
    from mitsuba_btf.render.capture import capture_btf
    n = 16
    y, x = np.mgrid[0:n, 0:n]
    h = 2.5 * ((x % 8) / 8.0) + 2.0 * ((y % 8) / 8.0) ** 2
    h -= h.mean()
    m = Material("saw", h.astype(np.float32), np.full((n, n, 3), 0.6, np.float32), {"type": "diffuse"},
                 "reflectance")
    capture_btf(m, tmp_path / "saw.btf", _grid(), spp=4)
    s = Surface("rectangle", 128, 128, 2.0)
    tu, tv = s.tiles(h.shape)
    btf = _render(s, s.shape_dict({"type": "btf", "filename": str(tmp_path / "saw.btf"),
                                   "to_uv": mi.ScalarTransform4f().scale([tu, tv, 1])}), seed=1)
    grey = {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.6}}
    err = {k: float(np.mean((btf - _render(s, displaced_mesh(s, hh, grey), seed=2)) ** 2))
           for k, hh in (("same", h), ("rows", h[::-1]), ("cols", h[:, ::-1]))}
    assert err["same"] < 0.5 * err["rows"] and err["same"] < 0.5 * err["cols"], err


def _grid():
    from mitsuba_btf.io.settings import resolve_settings
    return resolve_settings("grid:3x8")
