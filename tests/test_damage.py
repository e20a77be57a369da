"""Damaged data is never served as good: BTF images, and a pipeline's finished stages."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401  (selects the variant, registers the plugin)
from mitsuba_btf import cli
from mitsuba_btf.directions import regular_grid
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.render.capture import capture_btf


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    return capture_btf("pebbles", tmp_path_factory.mktemp("d") / "p.btf", regular_grid(2, 4), size=8, spp=1).path


@pytest.fixture
def btf(made, tmp_path):
    dst = tmp_path / "p.btf"
    shutil.copytree(made, dst)
    return dst


def _truncate(btf, i):
    p = BTF.open(btf).image_path(i)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p


def test_info_reports_a_truncated_image_by_index_and_exits_2(btf, capfd):
    assert cli.main(["info", str(btf)]) == 0
    assert json.loads(capfd.readouterr().out)["images_damaged"] == {}
    _truncate(btf, 5)
    assert cli.main(["info", str(btf)]) == 2
    out, err = capfd.readouterr()
    d = json.loads(out)
    assert list(d["images_damaged"]) == ["5"] and d["images_done"] == 63
    assert len(err.strip().splitlines()) == 1 and "setting 5" in err


def test_a_same_size_corruption_is_found_by_verify(btf, capfd):
    p = BTF.open(btf).image_path(7)
    data = bytearray(p.read_bytes())
    data[-3] ^= 0xFF
    p.write_bytes(bytes(data))
    assert cli.main(["info", str(btf)]) == 0  # sizes only: the flip is invisible
    capfd.readouterr()
    assert cli.main(["info", str(btf), "--verify"]) == 2
    assert "checksum" in json.loads(capfd.readouterr().out)["images_damaged"]["7"]


def test_an_index_without_sizes_is_checked_by_checksum(btf):
    idx = btf / "index.jsonl"
    lines = [json.loads(ln) for ln in idx.read_text().splitlines()]
    idx.write_text("".join(json.dumps({"i": e["i"], "sha1": e["sha1"]}) + "\n" for e in lines))
    _truncate(btf, 2)
    assert list(BTF.open(btf).check()["damaged"]) == [2]


def test_readers_refuse_a_damaged_image_by_name(btf, tmp_path):
    import mitsuba as mi
    from mitsuba_btf.compress import compress_btf
    from mitsuba_btf.io.ubo import export_ubo_zip
    p = _truncate(btf, 3)
    b = BTF.open(btf)
    with pytest.raises(InputError, match=r"00003\.exr.*damaged"):
        b.image_at(3)
    with pytest.raises(InputError, match=r"00003\.exr"):
        compress_btf(b, tmp_path / "c.btf", 4)
    with pytest.raises(InputError, match=r"00003\.exr"):
        export_ubo_zip(b, tmp_path / "u.zip")
    with pytest.raises(Exception, match=r"00003\.exr"):
        mi.load_dict({"type": "btf", "filename": str(btf)})
    assert not (tmp_path / "c.btf").exists() and not (tmp_path / "u.zip").exists()
    assert p.stat().st_size > 0  # nothing was "repaired" behind the user's back


def test_resume_redoes_a_damaged_image_only(btf):
    from mitsuba_btf.render.capture import capture_btf
    before = {i: BTF.open(btf).image_path(i).stat().st_mtime_ns for i in range(64)}
    good = BTF.open(btf).image_at(9).copy()
    _truncate(btf, 9)
    capture_btf("pebbles", btf, regular_grid(2, 4), size=8, spp=1, resume=True)
    b = BTF.open(btf)
    assert b.check(verify=True)["damaged"] == {} and np.array_equal(b.image_at(9), good)
    assert all(b.image_path(i).stat().st_mtime_ns == t for i, t in before.items() if i != 9)


def test_a_capture_of_other_inputs_is_not_resumed(tmp_path):
    from mitsuba_btf.errors import InputError
    from mitsuba_btf.materials import generate
    from mitsuba_btf.render.capture import capture_btf
    m = generate("pebbles", 8, 0)
    p = tmp_path / "gt.btf"
    capture_btf(m, p, regular_grid(1, 2), spp=1)
    before = BTF.open(p).image_at(0).copy()
    capture_btf(m, p, regular_grid(1, 2), spp=1, resume=True)  # the same inputs: resumed (nothing to do)
    brighter = type(m)(m.name, m.height, m.albedo * 1.1, m.bsdf, m.albedo_key)
    for other, kw in ((brighter, {}), (m, {"seed": 3}), (m, {"spp": 2})):
        with pytest.raises(InputError, match="cannot resume: capture_sha1 differs"):
            capture_btf(other, p, regular_grid(1, 2), spp=kw.pop("spp", 1), resume=True, **kw)
    assert np.array_equal(BTF.open(p).image_at(0), before)
