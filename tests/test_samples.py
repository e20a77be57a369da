import json

import numpy as np
import pytest

from mitsuba_btf.errors import InputError
from mitsuba_btf.io.images import read_image, srgb_to_linear, write_image, write_png
from mitsuba_btf.io.samples import (import_curet, import_light_list, load_sample_set, read_light_list,
                                    write_sample_set)
from mitsuba_btf.io.settings import read_settings_file, resolve_settings
from conftest import run_cli

SETTINGS = np.array([[0, 0, 30, 0], [20, 90, 45, 180], [40, -90, 60, 45], [10, 30, 20, -120]], float)


def make_set(tmp_path, n=4, shape=(8, 10, 3)):
    rng = np.random.default_rng(0)
    imgs = [rng.uniform(0, 1, shape).astype(np.float32) for _ in range(n)]
    return write_sample_set(tmp_path / "set", imgs, SETTINGS[:n]), imgs


def edit_json(folder, fn):
    p = folder / "samples.json"
    m = json.loads(p.read_text())
    fn(m)
    p.write_text(json.dumps(m))


def test_round_trip(tmp_path):
    folder, imgs = make_set(tmp_path)
    s = load_sample_set(folder)
    assert len(s) == 4 and s.rectified and np.allclose(s.settings, SETTINGS)
    assert np.array_equal(s.image(2), imgs[2])


def test_png_srgb_and_16bit(tmp_path):
    import imageio.v3 as iio
    a8 = np.full((4, 4), 128, np.uint8)
    iio.imwrite(tmp_path / "a.png", a8)
    assert np.isclose(read_image(tmp_path / "a.png")[0, 0], 128 / 255)
    assert np.isclose(read_image(tmp_path / "a.png", srgb=True)[0, 0], ((128 / 255 + 0.055) / 1.055) ** 2.4, atol=1e-6)
    a16 = np.full((4, 4, 3), 65535, np.uint16)
    iio.imwrite(tmp_path / "b.tiff", a16)
    assert np.allclose(read_image(tmp_path / "b.tiff"), 1.0)


# Each bad input: (how to break the set, words expected in the message, file named in the message)
def _missing_file(f): (f / "s001.exr").unlink(); return "s001.exr", "missing"
def _unknown_type(f):
    (f / "x.xyz").write_bytes(b"abc")
    edit_json(f, lambda m: m["images"][0].update(file="x.xyz")); return "x.xyz", "unknown image type"
def _truncated_exr(f):
    p = f / "s002.exr"; p.write_bytes(p.read_bytes()[:60]); return "s002.exr", "truncated"
def _truncated_png(f):
    write_png(f / "t.png", np.zeros((8, 10, 3)))
    p = f / "t.png"; p.write_bytes(p.read_bytes()[:40])
    edit_json(f, lambda m: m["images"][1].update(file="t.png")); return "t.png", "truncated"
def _sizes(f): write_image(f / "s003.exr", np.zeros((9, 10, 3))); return "s003.exr", "differs"
def _angles_missing(f): edit_json(f, lambda m: m["images"][1].pop("light")); return "samples.json", "missing 'light'"
def _angles_nan(f): edit_json(f, lambda m: m["images"][1].update(view=[float("nan"), 90.0])); return "samples.json", "NaN"
def _theta_90(f): edit_json(f, lambda m: m["images"][0].update(view=[90.0, 0.0])); return "samples.json", "out of range"
def _radians(f):
    def r(m):
        for e, c in zip(m["images"], np.radians(SETTINGS)):
            e["view"], e["light"] = [c[0], c[1]], [c[2], c[3]]
    edit_json(f, r); return "samples.json", "look like radians"
def _duplicate(f):
    edit_json(f, lambda m: m["images"][3].update(view=m["images"][1]["view"], light=m["images"][1]["light"]))
    return "samples.json", "duplicate settings"
def _empty_mask(f):
    write_png(f / "mask.png", np.zeros((8, 10)), linear=False)
    edit_json(f, lambda m: m.update(mask="mask.png")); return "mask.png", "empty"
def _no_json(f): (f / "samples.json").unlink(); return "samples.json", "missing samples.json"
def _bad_json(f): (f / "samples.json").write_text("{oops"); return "samples.json", "not valid JSON"


BAD = [_missing_file, _unknown_type, _truncated_exr, _truncated_png, _sizes, _angles_missing, _angles_nan,
       _theta_90, _radians, _duplicate, _empty_mask, _no_json, _bad_json]


@pytest.mark.parametrize("breaker", BAD, ids=[b.__name__ for b in BAD])
def test_bad_input_api(tmp_path, breaker):
    folder, _ = make_set(tmp_path)
    fname, words = breaker(folder)
    with pytest.raises(InputError) as e:
        load_sample_set(folder)
    msg = str(e.value)
    assert fname in msg and words in msg and "\n" not in msg


@pytest.mark.parametrize("breaker", [_truncated_exr, _radians, _duplicate, _empty_mask], ids=lambda b: b.__name__)
def test_bad_input_cli_exit_2(tmp_path, breaker):
    folder, _ = make_set(tmp_path)
    fname, words = breaker(folder)
    r = run_cli("validate", folder)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and fname in lines[0] and words in lines[0]


def test_too_few_images(tmp_path):
    folder, _ = make_set(tmp_path, n=2)
    with pytest.raises(InputError, match="at least 3 images"):
        load_sample_set(folder).require(3, "recovery")
    r = run_cli("validate", folder, "--min-images", "3")
    assert r.returncode == 2 and "at least 3 images" in r.stderr


def test_write_is_atomic_and_refuses_overwrite(tmp_path):
    folder, _ = make_set(tmp_path)
    with pytest.raises(InputError, match="already exists"):
        write_sample_set(folder, [np.zeros((2, 2))], [[0, 0, 10, 0]])
    with pytest.raises(ValueError):
        write_sample_set(tmp_path / "x", [np.zeros((2, 2))], [[0, 0, 10, 0]] * 2)
    assert not (tmp_path / "x").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["set"]  # no temp folders left


def test_curet_importer(tmp_path):
    import imageio.v3 as iio
    src = tmp_path / "sample08"
    src.mkdir()
    for k in (2, 11, 22):
        iio.imwrite(src / f"08-{k:03d}.bmp", np.full((6, 8, 3), 100, np.uint8))
    out = import_curet(src, tmp_path / "set")
    s = load_sample_set(out)
    assert len(s) == 3 and not s.rectified and s.encoding == "srgb"
    assert np.allclose(s.settings[0], [56.25, 0.0, 78.75, 0.0])
    (src / "08-999.bmp").write_bytes(b"x")
    with pytest.raises(InputError, match="outside CUReT"):
        import_curet(src, tmp_path / "set2")


def test_light_list_importer(shared_dir, tmp_path):
    out = import_light_list(shared_dir / "data/psm/gray", out=tmp_path / "gray")
    s = load_sample_set(out)
    assert len(s) == 12 and s.mask().sum() > 1000 and s.rectified
    L = read_light_list(shared_dir / "data/psm/lights.txt")
    from mitsuba_btf.directions import angles_to_vector
    assert np.allclose(angles_to_vector(s.settings[:, 2], s.settings[:, 3]), L, atol=1e-5)


def test_light_list_bad(tmp_path):
    (tmp_path / "l.txt").write_text("2\n0 0 1\n")
    with pytest.raises(InputError, match="header says 2"):
        read_light_list(tmp_path / "l.txt")
    (tmp_path / "l.txt").write_text("1\n0 0 -1\n")
    with pytest.raises(InputError, match="below the surface"):
        read_light_list(tmp_path / "l.txt")


def test_settings_files(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("view_theta,view_phi,light_theta,light_phi\n10,20,30,40\n0,0,45,90 # frontal\n")
    assert np.allclose(read_settings_file(p), [[10, 20, 30, 40], [0, 0, 45, 90]])
    q = tmp_path / "s.json"
    q.write_text(json.dumps([{"view": [1, 2], "light": [3, 4]}]))
    assert np.allclose(read_settings_file(q), [[1, 2, 3, 4]])
    assert resolve_settings("curet").shape == (205, 4)
    assert resolve_settings("grid:2x4").shape == (64, 4)
    p.write_text("10,20,95,0\n")
    with pytest.raises(InputError, match="out of range"):
        read_settings_file(p)


def test_settings_files_and_grids_with_bad_content(tmp_path):
    from mitsuba_btf.io.settings import resolve_settings
    cases = {"ragged.txt": "30 0 45 90\n30 0 45\n", "ragged.json": "[[30,0,45,90],[30,0,45]]",
             "strs.json": '[[30,0,45,90],[30,0,"x",90]]'}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "binary.txt").write_bytes(bytes(range(256)) * 2)
    for name in list(cases) + ["binary.txt"]:
        with pytest.raises(InputError, match=name):
            resolve_settings(str(tmp_path / name))
    # A missing file whose name has an "x" is a missing file, not a bad grid; huge grids are refused.
    with pytest.raises(InputError, match="not found"):
        resolve_settings(str(tmp_path / "nofile.txt"))
    with pytest.raises(InputError, match="at most"):
        resolve_settings("grid:100000x100000")
    assert resolve_settings("grid:2x3").shape == (36, 4)


def test_import_with_a_broken_image_leaves_no_sample_set(tmp_path):
    src = tmp_path / "cu"
    src.mkdir()
    (src / "01-001.bmp").write_bytes(b"")
    r = run_cli("import", "curet", src, "--out", tmp_path / "out")
    assert r.returncode == 2 and "01-001.bmp" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_python_importers_check_images_and_keep_an_earlier_set(tmp_path):
    """The importers themselves (not only the CLI) refuse a broken image, leaving what was there."""
    good = tmp_path / "cu"
    good.mkdir()
    write_image(good / "01-001.exr", np.full((8, 8, 3), 0.5, np.float32))
    before = import_curet(good, tmp_path / "set")
    text = (before / "samples.json").read_text()
    (good / "01-002.bmp").write_bytes(b"BM broken")
    with pytest.raises(InputError, match="01-002.bmp"):
        import_curet(good, tmp_path / "set")
    assert (before / "samples.json").read_text() == text  # the earlier set is untouched
    assert sorted(p.name for p in before.iterdir()) == ["samples.json"]
    ps = tmp_path / "ps"
    ps.mkdir()
    (ps / "lights.txt").write_text("2\n0 0 1\n0.5 0 1\n")
    write_image(ps / "obj.00.exr", np.full((8, 8, 3), 0.5, np.float32))
    (ps / "obj.01.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(InputError, match="obj.01.png"):
        import_light_list(ps, out=tmp_path / "ps_set")
    assert not (tmp_path / "ps_set").exists()
    (ps / "obj.01.png").rename(ps / "obj.05.png")  # an index the 2-light list does not have
    with pytest.raises(InputError, match="index 5"):
        import_light_list(ps, out=tmp_path / "ps_set")
    assert not (tmp_path / "ps_set").exists()


def test_import_errors_name_the_input_and_clean_up_nested_outputs(tmp_path):
    cu = tmp_path / "cu"
    cu.mkdir()
    write_image(cu / "01-001.exr", np.full((8, 8, 3), 0.5, np.float32))
    (cu / "01-002.bmp").write_bytes(b"BM broken")
    with pytest.raises(InputError) as e:
        import_curet(cu, tmp_path / "n1" / "n2" / "n3")
    assert e.value.path == str(cu / "01-002.bmp")  # a path that exists, not one through the removed folders
    assert not (tmp_path / "n1").exists()
    (cu / "01-002.bmp").unlink()
    write_image(cu / "01-001.png", np.full((8, 8, 3), 0.5, np.float32))  # condition 1 twice
    with pytest.raises(InputError, match="duplicate settings") as e:
        import_curet(cu, tmp_path / "dup")
    assert e.value.path == str(cu) and ".check" not in str(e.value)
    (cu / "01-001.png").unlink()
    (tmp_path / "deep" / "a").mkdir(parents=True)
    (tmp_path / "link").symlink_to(tmp_path / "deep" / "a")  # image paths must hold through the link
    assert len(load_sample_set(import_curet(cu, tmp_path / "link"))) == 1


def test_read_image_tells_a_folder_from_a_missing_file(tmp_path):
    with pytest.raises(InputError, match="is a folder, not an image file"):
        read_image(tmp_path)
    with pytest.raises(InputError, match="file not found"):
        read_image(tmp_path / "none.exr")


def test_reads_on_many_threads_leave_stdout_and_stderr_as_they_were(tmp_path):
    """Mitsuba loads plugins (and so reads their EXRs) on several threads at once."""
    import os
    import sys
    from concurrent.futures import ThreadPoolExecutor
    rng = np.random.default_rng(0)
    files = []
    for i in range(8):
        files.append(tmp_path / f"{i}.exr")
        write_image(files[-1], rng.uniform(0, 1, (16, 16, 3)).astype(np.float32))
    before = (sys.stdout, sys.stderr, os.fstat(1).st_ino, os.fstat(2).st_ino)
    with ThreadPoolExecutor(8) as ex:
        imgs = list(ex.map(read_image, files * 50))
    assert len(imgs) == 400
    assert (sys.stdout, sys.stderr, os.fstat(1).st_ino, os.fstat(2).st_ino) == before


def _photo_set(folder, indices, ext="png", n_lights=5):
    """A light-list photo set: ``NAME.NN.ext`` for the given light indices, a mask and a light list."""
    import imageio.v3 as iio
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    for i in indices:
        iio.imwrite(folder / f"obj.{i:02d}.{ext}", rng.integers(0, 255, (12, 14, 3), dtype=np.uint8))
    iio.imwrite(folder / f"obj.mask.{ext}", np.full((12, 14), 255, np.uint8))
    L = [[0.1 * k, 0.05, 1.0] for k in range(n_lights)]
    (folder / "lights.txt").write_text(f"{n_lights}\n" + "\n".join(" ".join(map(str, v)) for v in L) + "\n")
    return folder


@pytest.mark.parametrize("ext", ["png", "tga", "tif", "jpg"])
def test_light_list_import_reads_any_imageio_format_and_skips_lights_without_a_photo(tmp_path, ext):
    f = _photo_set(tmp_path / "p", [0, 2, 3], ext=ext)
    s = load_sample_set(import_light_list(f, out=tmp_path / "s"))
    assert len(s) == 3 and s.mask_file is not None and s.mask().all()
    L = read_light_list(f / "lights.txt")
    from mitsuba_btf.directions import angles_to_vector
    # Each photo keeps its own light: light 1 and 4 have no photo and are skipped.
    assert np.allclose(angles_to_vector(s.settings[:, 2], s.settings[:, 3]), L[[0, 2, 3]], atol=1e-5)


def test_light_list_import_encoding_and_refusals(tmp_path):
    f = _photo_set(tmp_path / "p", [0, 1])
    s = load_sample_set(import_light_list(f, out=tmp_path / "lin"))
    t = load_sample_set(import_light_list(f, out=tmp_path / "srgb", encoding="srgb"))
    assert s.encoding == "linear" and t.encoding == "srgb"
    assert np.allclose(t.image(0), srgb_to_linear(s.image(0)), atol=1e-6)
    with pytest.raises(InputError, match="encoding.*'linear' or 'srgb'"):
        import_light_list(f, out=tmp_path / "x", encoding="gamma")
    _photo_set(tmp_path / "q", [0, 7])
    with pytest.raises(InputError, match="index 7 has no light"):
        import_light_list(tmp_path / "q", out=tmp_path / "y")
    assert not (tmp_path / "y").exists()


def test_import_cli_encoding_flag(tmp_path):
    f = _photo_set(tmp_path / "p", [0, 1])
    r = run_cli("import", "lights", str(f), "--out", str(tmp_path / "s"), "--encoding", "srgb")
    assert r.returncode == 0, r.stderr
    assert load_sample_set(tmp_path / "s").encoding == "srgb"
    r = run_cli("import", "curet", str(f), "--encoding", "srgb")
    assert r.returncode == 2 and "--encoding" in r.stderr and "lights layout" in r.stderr


def test_validate_lists_every_problem_of_a_photo_folder_one_per_line(tmp_path):
    import imageio.v3 as iio
    f = _photo_set(tmp_path / "p", [0, 1, 2], n_lights=2)
    iio.imwrite(f / "obj.03.png", np.zeros((9, 14, 3), np.uint8))  # another size, and no light 3
    (f / "obj.1.png").write_bytes((f / "obj.01.png").read_bytes())  # light 1 twice
    (f / "obj.04.png").write_bytes((f / "obj.00.png").read_bytes()[:60])  # truncated
    r = run_cli("validate", str(f))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and all(ln.startswith("mitsuba-btf: error: ") for ln in lines), r.stderr
    text = "\n".join(lines)
    for what in ("obj.02.png: index 2 has no light", "obj.03.png: index 3 has no light", "named twice",
                 "obj.04.png: unreadable or truncated", "obj.03.png: size 14x9 differs"):
        assert what in text, (what, text)
    assert not (f / "samples.json").exists()
    ok = _photo_set(tmp_path / "q", [0, 1])
    r = run_cli("validate", str(ok))
    assert r.returncode == 0 and "imports" in r.stdout and "mitsuba-btf import lights" in r.stdout
    (ok / "lights.txt").unlink()
    r = run_cli("validate", str(ok))
    assert r.returncode == 2 and "no lights.txt" in r.stderr
    r = run_cli("validate", str(ok), "--lights", str(f / "lights.txt"))
    assert r.returncode == 0, r.stderr
