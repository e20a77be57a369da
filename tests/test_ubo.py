import zipfile

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.io.ubo import export_ubo_zip, import_ubo_zip, ubo_directions, ubo_name
from conftest import run_cli


def test_ubo_directions():
    d = ubo_directions()
    assert d.shape == (81, 2)
    assert [int((d[:, 0] == t).sum()) for t in (0, 15, 30, 45, 60, 75)] == [1, 6, 12, 18, 20, 24]
    assert ubo_name(7, [15, 300, 45, 20]) == "tv015_pv300/00007 tl045 pl020 tv015 pv300.jpg"


def test_export_import_round_trip(tmp_path):
    # A BTF whose images are smooth functions of the setting, on the UBO directions themselves.
    d = ubo_directions()
    S = np.array([[v[0], v[1] if v[1] <= 180 else v[1] - 360, l[0], l[1] if l[1] <= 180 else l[1] - 360]
                  for v in d for l in d])
    btf = BTF.create(tmp_path / "src.btf", S, (8, 8, 3), {}, pixel_type="float")
    y, x = np.mgrid[0:8, 0:8] / 8.0
    tex = np.stack([0.2 + 0.5 * x, 0.3 + 0.4 * y, 0.5 + 0.2 * x * y], -1).astype(np.float32)
    for i, s in enumerate(S):
        btf.write(i, tex * (0.3 + 0.7 * np.cos(np.radians(s[2]))))
    out = export_ubo_zip(btf, tmp_path / "ubo.zip", m=1)
    with zipfile.ZipFile(out) as zf:
        names = zf.namelist()
    assert len(names) == 6561 and "tv000_pv000/00000 tl000 pl000 tv000 pv000.jpg" in names
    back = import_ubo_zip(out, tmp_path / "back.btf")
    assert len(back) == 6561
    i = back.nearest([30, 60], [45, 100])
    j = btf.nearest([30, 60], [45, 100])
    assert np.allclose(back.settings[i], btf.settings[j])
    assert np.abs(back.image_at(i) - btf.image_at(j)).max() < 0.03  # 8-bit JPEG round trip
    r = run_cli("info", tmp_path / "back.btf")
    assert r.returncode == 0 and '"settings": 6561' in r.stdout


def test_bad_zip(tmp_path):
    (tmp_path / "x.zip").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable zip"):
        import_ubo_zip(tmp_path / "x.zip", tmp_path / "o.btf")
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as zf:
        zf.writestr("readme.txt", "hi")
    r = run_cli("ubo", "import", tmp_path / "empty.zip", tmp_path / "o.btf")
    assert r.returncode == 2 and "no images" in r.stderr and not (tmp_path / "o.btf").exists()


def test_bad_member_leaves_no_partial_btf(tmp_path):
    """A member that is not a JPEG: one-line error naming it; the BTF this run began is gone."""
    import io

    import imageio.v3 as iio
    good = io.BytesIO()
    iio.imwrite(good, np.full((8, 8, 3), 128, np.uint8), extension=".jpg")
    with zipfile.ZipFile(tmp_path / "u.zip", "w") as zf:
        zf.writestr(ubo_name(0, [0, 0, 0, 0]), good.getvalue())
        zf.writestr(ubo_name(1, [0, 0, 15, 0]), good.getvalue())
        zf.writestr(ubo_name(2, [0, 0, 30, 0]), b"not a jpeg")
    r = run_cli("ubo", "import", tmp_path / "u.zip", tmp_path / "o.btf")
    assert r.returncode == 2 and "tl030" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "o.btf").exists()


def test_bad_first_member_and_channel_mismatch(tmp_path):
    import io

    import imageio.v3 as iio

    def jpeg(a):
        b = io.BytesIO()
        iio.imwrite(b, a, extension=".jpg")
        return b.getvalue()
    rgb, gray = jpeg(np.full((8, 8, 3), 128, np.uint8)), jpeg(np.full((8, 8), 128, np.uint8))
    with zipfile.ZipFile(tmp_path / "first.zip", "w") as zf:
        zf.writestr(ubo_name(0, [0, 0, 0, 0]), b"not a jpeg")
        zf.writestr(ubo_name(1, [0, 0, 15, 0]), rgb)
    r = run_cli("ubo", "import", tmp_path / "first.zip", tmp_path / "a.btf")
    assert r.returncode == 2 and "first.zip:" in r.stderr and "tl000" in r.stderr, r.stderr
    assert not (tmp_path / "a.btf").exists()
    with zipfile.ZipFile(tmp_path / "gray.zip", "w") as zf:
        zf.writestr(ubo_name(0, [0, 0, 0, 0]), rgb)
        zf.writestr(ubo_name(1, [0, 0, 15, 0]), rgb)
        zf.writestr(ubo_name(2, [0, 0, 30, 0]), gray)
    r = run_cli("ubo", "import", tmp_path / "gray.zip", tmp_path / "g.btf")
    assert r.returncode == 2 and "tl030" in r.stderr and "channel" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "g.btf").exists()


def test_cli_export_exposure_scales_the_values(tmp_path):
    from mitsuba_btf.directions import regular_grid
    S = regular_grid(2, 4)
    src = BTF.create(tmp_path / "g.btf", S, (4, 4, 3), {}, pixel_type="float")
    for i in range(len(S)):
        src.write(i, np.full((4, 4, 3), 0.1, np.float32))
    for exposure in ("1", "3.14159"):
        r = run_cli("ubo", "export", tmp_path / "g.btf", tmp_path / f"e{exposure}.zip", "--exposure", exposure,
                    "--quiet")
        assert r.returncode == 0, r.stderr
    one = import_ubo_zip(tmp_path / "e1.zip", tmp_path / "one.btf")
    pi = import_ubo_zip(tmp_path / "e3.14159.zip", tmp_path / "pi.btf")
    a, b = one.image_at(100).mean(), pi.image_at(100).mean()
    assert a == pytest.approx(0.1, rel=0.03) and b / a == pytest.approx(np.pi, rel=0.03)
    r = run_cli("ubo", "import", tmp_path / "e1.zip", tmp_path / "x.btf", "--exposure", "2")
    assert r.returncode == 2 and "--exposure" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.btf").exists()
    r = run_cli("ubo", "export", tmp_path / "g.btf", tmp_path / "z.zip", "--exposure", "0")
    assert r.returncode == 2 and "--exposure" in r.stderr and not (tmp_path / "z.zip").exists()


def test_export_into_a_missing_folder_creates_it(tmp_path):
    from mitsuba_btf.directions import regular_grid
    S = regular_grid(1, 4)
    src = BTF.create(tmp_path / "g.btf", S, (4, 4, 3), {}, pixel_type="float")
    for i in range(len(S)):
        src.write(i, np.full((4, 4, 3), 0.1, np.float32))
    r = run_cli("ubo", "export", tmp_path / "g.btf", tmp_path / "missing" / "dir" / "p.zip", "--quiet")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "missing" / "dir" / "p.zip").is_file()
    assert [f.name for f in (tmp_path / "missing" / "dir").iterdir()] == ["p.zip"]  # no temporary left
