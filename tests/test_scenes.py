import os
from pathlib import Path

import numpy as np
import pytest

from mitsuba_btf.io.images import read_image
from mitsuba_btf.scene_assets import lathe_mesh, prepare_assets, scenes_dir, torus_mesh
from conftest import run_cli


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("assets")
    prepare_assets(d, size=16, grid=(2, 4), spp=2, progress=False, materials=("plaster",))
    return d


def test_meshes_are_closed_and_outward():
    for pos, nrm, uv, faces in (torus_mesh(nu=24, nv=12), lathe_mesh(nu=24, nv=16)):
        a, b, c = pos[faces[:, 0]], pos[faces[:, 1]], pos[faces[:, 2]]
        geo = np.cross(b - a, c - a)
        ok = np.linalg.norm(geo, axis=1) > 1e-9
        shading = nrm[faces[ok, 0]]
        assert (np.sum(geo[ok] * shading, axis=1) > 0).mean() > 0.99  # winding agrees with the normals
        assert np.all(np.isfinite(uv))


@pytest.mark.parametrize("scene,defs", [("preview_sphere.xml", ["material=plaster"]),
                                        ("fig9_cylinder.xml", ["material=plaster"])])
def test_render_cli(assets, tmp_path, scene, defs):
    out = tmp_path / "img.exr"
    args = ["render", scenes_dir() / scene, "-o", out, "--spp", "4", "-D", f"assets={assets}", "-D", "width=24",
            "-D", "height=16", "--quiet"]
    for d in defs:
        args += ["-D", d]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr[-2000:]
    img = read_image(out)
    assert img.shape[:2] == (16, 24) and np.isfinite(img).all() and img.mean() > 0
    assert (tmp_path / "img.png").is_file()


def test_render_cli_scalar_variant(assets, tmp_path):
    r = run_cli("render", scenes_dir() / "preview_sphere.xml", "-o", tmp_path / "s.exr", "--spp", "2",
                "-D", f"assets={assets}", "-D", "material=plaster", "-D", "width=8", "-D", "height=8",
                "-D", "stochastic=false", "--variant", "scalar_rgb", "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    assert read_image(tmp_path / "s.exr").mean() > 0


def test_render_cli_mono_variant_writes_a_gray_png(assets, tmp_path):
    r = run_cli("render", scenes_dir() / "preview_sphere.xml", "-o", tmp_path / "m.exr", "--spp", "2",
                "-D", f"assets={assets}", "-D", "material=plaster", "-D", "width=12", "-D", "height=8",
                "--variant", "llvm_ad_mono", "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    import imageio.v3 as iio
    png = iio.imread(tmp_path / "m.png")
    assert png.shape == (8, 12) and png.max() > 0 and read_image(tmp_path / "m.exr").mean() > 0


def test_render_cli_bad_input(tmp_path, assets):
    r = run_cli("render", tmp_path / "missing.xml", "-o", tmp_path / "x.exr")
    assert r.returncode == 2 and "missing.xml" in r.stderr and not (tmp_path / "x.exr").exists()
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><bsdf type="btf"><string name="filename" value="nowhere.btf"/></bsdf></scene>')
    r = run_cli("render", bad, "-o", tmp_path / "y.exr")
    assert r.returncode == 2 and "bad.xml" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("render", scenes_dir() / "preview_sphere.xml", "-o", tmp_path / "z.png")
    assert r.returncode == 2 and ".exr" in r.stderr
    # A -D parameter the scene does not use: the message says so and names it.
    r = run_cli("render", scenes_dir() / "preview_sphere.xml", "-o", tmp_path / "w.exr", "-D", "nosuch=3")
    assert r.returncode == 2 and "unused parameters" in r.stderr and "nosuch" in r.stderr


def test_a_given_btf_is_linked_into_the_assets_not_copied(tmp_path):
    from mitsuba_btf.directions import regular_grid
    from mitsuba_btf.io.btf import BTF
    S = regular_grid(1, 4)
    src = BTF.create(tmp_path / "out" / "material.btf", S, (8, 8, 3), {}, pixel_type="float")
    for i in range(len(S)):
        src.write(i, np.full((8, 8, 3), 0.1 * (i + 1), np.float32))
    assets = tmp_path / "out" / "assets"
    got = prepare_assets(assets, {"material": src.path}, materials=(), progress=False)
    link = assets / "material.btf"
    assert got["material"] == link and link.is_symlink() and not Path(os.readlink(link)).is_absolute()
    assert np.array_equal(BTF.open(link).image_at(3), src.image_at(3))
    # The folder holding both moves as one; a second call replaces the link.
    (tmp_path / "out").rename(tmp_path / "moved")
    assert np.array_equal(BTF.open(tmp_path / "moved" / "assets" / "material.btf").image_at(2),
                          np.full((8, 8, 3), 0.3, np.float32))
    prepare_assets(tmp_path / "moved" / "assets", {"material": tmp_path / "moved" / "material.btf"}, materials=(),
                   progress=False)
    assert (tmp_path / "moved" / "assets" / "material.btf").is_symlink()
