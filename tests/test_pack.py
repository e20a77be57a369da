"""The packed layout of a BTF (texels.npy): the same images, loaded memory-mapped; never served stale."""

import json
import warnings

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401
from mitsuba_btf.directions import regular_grid
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF, PACK, PACK_INFO
from conftest import run_cli


def _btf(path, n_missing=0):
    S = regular_grid(1, 3)
    b = BTF.create(path, S, (5, 4, 3), {})
    rng = np.random.default_rng(1)
    for i in range(len(S) - n_missing):
        b.write(i, rng.uniform(0, 1, (5, 4, 3)).astype(np.float32))
    return BTF.open(path)


def test_pack_loads_the_same_images_memory_mapped(tmp_path):
    b = _btf(tmp_path / "a.btf")
    decoded = b.load_all()
    r = run_cli("pack", tmp_path / "a.btf", "--quiet")
    assert r.returncode == 0, r.stderr
    b = BTF.open(tmp_path / "a.btf")
    packed = b.load_all()
    assert isinstance(packed, np.memmap) and not packed.flags.writeable
    assert packed.dtype == np.float16 and np.array_equal(packed, decoded)
    assert b.info(verify=True)["pack"] == "ok"
    assert b.load_all(np.float32).dtype == np.float32  # other types decode the images


def test_a_changed_damaged_or_stale_pack_is_not_served(tmp_path):
    b = _btf(tmp_path / "a.btf")
    decoded = b.load_all()
    b.pack()
    # Bytes flipped inside: sizes agree, so loading uses it; a verified check tells.
    p = tmp_path / "a.btf" / PACK
    raw = bytearray(p.read_bytes())
    raw[-3] ^= 0xFF
    p.write_bytes(bytes(raw))
    assert "checksum" in BTF.open(tmp_path / "a.btf").info(verify=True)["pack"]
    # Truncated: not used, the images are decoded instead, with a warning.
    p.write_bytes(bytes(raw[:-10]))
    with pytest.warns(UserWarning, match="pack is not used"):
        got = BTF.open(tmp_path / "a.btf").load_all()
    assert not isinstance(got, np.memmap) and np.array_equal(got, decoded)
    # Another header of the same size (the images transposed): reported and not used.
    b = BTF.open(tmp_path / "a.btf")
    b.pack()
    np.save(p, np.ascontiguousarray(np.swapaxes(decoded, 1, 2)))
    assert (tmp_path / "a.btf" / PACK).stat().st_size == json.loads((tmp_path / "a.btf" / PACK_INFO).read_text())["bytes"]
    assert "not float16" in BTF.open(tmp_path / "a.btf").info()["pack"]
    with pytest.warns(UserWarning, match="not float16"):
        assert BTF.open(tmp_path / "a.btf").packed() is None
    # An image rewritten after packing: the pack is dropped with it.
    b = BTF.open(tmp_path / "a.btf")
    b.pack()
    new = np.full((5, 4, 3), 0.25, np.float32)
    b.write(2, new)
    assert not (tmp_path / "a.btf" / PACK).exists() and not (tmp_path / "a.btf" / PACK_INFO).exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = BTF.open(tmp_path / "a.btf").load_all()
    assert np.array_equal(again[2], new.astype(np.float16))
    # index.jsonl changed by another writer (the pack left in place): stale, not used.
    b.pack()
    with open(tmp_path / "a.btf" / "index.jsonl", "a") as f:
        f.write(json.dumps({"i": 0, "sha1": "0" * 40, "bytes": 1}) + "\n")
    with pytest.warns(UserWarning, match="index.jsonl changed"):
        assert BTF.open(tmp_path / "a.btf").packed() is None


def test_a_pack_cut_short_is_removed_on_resume(tmp_path):
    b = _btf(tmp_path / "a.btf")
    cut = tmp_path / "a.btf" / f".{PACK}.tmp"
    cut.write_bytes(b"\x93NUMPY partial")
    assert BTF.open(tmp_path / "a.btf").packed() is None  # never read
    again = BTF.create(tmp_path / "a.btf", b.settings, b.shape, {}, resume=True)
    assert not cut.exists() and len(again.check()["done"]) == len(b)


def test_an_unfinished_btf_is_not_packed(tmp_path):
    b = _btf(tmp_path / "u.btf", n_missing=2)
    (tmp_path / "u.btf" / "images" / "00000.exr").write_bytes(b"cut")  # and one damaged
    with pytest.raises(InputError, match="3 of 9 images missing or damaged"):
        b.pack()
    assert not (tmp_path / "u.btf" / PACK).exists() and not list((tmp_path / "u.btf").glob(".*tmp"))
    r = run_cli("pack", tmp_path / "u.btf")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_the_plugin_renders_a_packed_btf_like_the_images(tmp_path):
    import mitsuba as mi
    from test_plugin import _eval, _random_dirs
    _btf(tmp_path / "a.btf")
    scene = {"type": "btf", "filename": str(tmp_path / "a.btf"), "filter": "nearest"}
    rng = np.random.default_rng(2)
    q = (rng.uniform(0, 1, (64, 2)), _random_dirs(rng, 64), _random_dirs(rng, 64))
    before = _eval(mi.load_dict(scene), *q)
    BTF.open(tmp_path / "a.btf").pack()
    after = _eval(mi.load_dict(scene), *q)
    assert before.max() > 0 and np.array_equal(before, after)
