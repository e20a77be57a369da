import numpy as np
import pytest

import mitsuba_btf  # noqa: F401
import mitsuba as mi
import drjit as dr
from mitsuba_btf.compress import calibrate_btf, compress_btf, curet_abrdf, read_brdf_table
from mitsuba_btf.directions import angles_to_vector, curet_conditions, regular_grid
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.render.capture import capture_btf
from conftest import eval_one_query_at_a_time, run_cli


@pytest.fixture(scope="module")
def small_btf(tmp_path_factory):
    p = tmp_path_factory.mktemp("c") / "p.btf"
    return capture_btf("pebbles", p, regular_grid(2, 4), size=16, spp=2)


def test_full_rank_round_trip_is_exact(small_btf, tmp_path):
    c = compress_btf(small_btf, tmp_path / "full.btf", components=10 ** 6, half_basis=False)
    H, W, C = small_btf.shape
    # Clipped to the rank bound min(texels, settings x channels).
    assert c.layout == "pca" and c.meta["compression"]["components"] == min(H * W, len(small_btf) * C)
    err = max(np.abs(c.image_at(i) - small_btf.image_at(i)).max() for i in range(len(small_btf)))
    assert err < 1e-5, err


def test_per_view_factorization_round_trip_and_plugin(small_btf, tmp_path):
    from mitsuba_btf.io.btf_pca import view_groups
    g = view_groups(small_btf.settings)
    assert g.max() + 1 == len(np.unique(np.round(small_btf.settings[:, :2], 6), axis=0))
    c = compress_btf(small_btf, tmp_path / "pv.btf", components=10 ** 6, half_basis=False, per_view=True)
    assert c.meta["compression"]["groups"] == g.max() + 1
    err = max(np.abs(c.image_at(i) - small_btf.image_at(i)).max() for i in range(len(small_btf)))
    assert err < 1e-5, err
    # Per view, a few components fit better than as many global ones.
    e = {}
    for pv in (False, True):
        k = compress_btf(small_btf, tmp_path / f"k{pv}.btf", components=3, per_view=pv)
        e[pv] = np.mean([np.mean((k.image_at(i) - small_btf.image_at(i)) ** 2) for i in range(len(k))])
    assert e[True] < e[False]
    _plugin_matches(small_btf, c)


def test_truncation_error_falls_with_components(small_btf, tmp_path):
    errs = []
    for k in (2, 8, 32):
        c = compress_btf(small_btf, tmp_path / f"k{k}.btf", components=k)
        errs.append(np.mean([np.mean((c.image_at(i) - small_btf.image_at(i)) ** 2) for i in range(len(c))]))
    assert errs[0] > errs[1] > errs[2]


def test_plugin_renders_compressed_like_uncompressed(small_btf, tmp_path):
    _plugin_matches(small_btf, compress_btf(small_btf, tmp_path / "c.btf", components=10 ** 6, half_basis=False))


def _plugin_matches(small_btf, c):
    a = mi.load_dict({"type": "btf", "filename": str(small_btf.path)})
    b = mi.load_dict({"type": "btf", "filename": str(c.path)})
    rng = np.random.default_rng(0)
    n = 200
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.uv = mi.Point2f(rng.uniform(0, 1, n), rng.uniform(0, 1, n))
    wi = angles_to_vector(rng.uniform(0, 80, n), rng.uniform(-180, 180, n))
    wo = angles_to_vector(rng.uniform(0, 80, n), rng.uniform(-180, 180, n))
    si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    W = mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
    va, vb = np.array(a.eval(mi.BSDFContext(), si, W)), np.array(b.eval(mi.BSDFContext(), si, W))
    assert np.allclose(va, vb, rtol=2e-3, atol=1e-5)


def test_calibration_follows_table_and_keeps_contrast(small_btf, tmp_path):
    ts, tv = read_brdf_table("curet:4")
    assert ts.shape == (205, 4) and tv.shape == (205,) and np.allclose(tv, curet_abrdf(4))
    out = calibrate_btf(small_btf, ts, tv, tmp_path / "cal.btf")
    from mitsuba_btf.directions import eq8_weights
    idx, w, _ = eq8_weights(small_btf.settings, curet_conditions(), 4, isotropic=True)
    target = (w * np.clip(tv, 0, None)[idx]).sum(1) * np.cos(np.radians(small_btf.settings[:, 2]))
    means = np.array([out.image_at(i).mean() for i in range(len(out))])
    assert np.corrcoef(means, target)[0, 1] >= 0.99
    for i in (0, 7, 30):
        a, b = small_btf.image_at(i), out.image_at(i)
        assert np.isclose(a.std() / a.mean(), b.std() / b.mean(), rtol=5e-3)


def test_cli_and_bad_input(small_btf, tmp_path):
    r = run_cli("compress", small_btf.path, tmp_path / "k4.btf", "--components", "4", "--quiet")
    assert r.returncode == 0 and "4 components" in r.stdout, r.stderr
    r = run_cli("calibrate", small_btf.path, "--brdf", "curet:99", tmp_path / "x.btf", "--quiet")
    assert r.returncode == 2 and "CUReT sample 99" in r.stderr and not (tmp_path / "x.btf").exists()
    r = run_cli("compress", small_btf.path, tmp_path / "y.btf", "--components", "0")
    assert r.returncode == 2
    with pytest.raises(InputError):
        read_brdf_table(str(tmp_path / "none.txt"))


def test_outputs_are_never_overwritten_nor_half_written(small_btf, tmp_path):
    import json
    import shutil
    # compress refuses an existing output: its own source, another BTF, an unrelated folder.
    keep = tmp_path / "junk"
    keep.mkdir()
    (keep / "mine.txt").write_text("keep")
    for dst in (small_btf.path, keep):
        r = run_cli("compress", small_btf.path, dst, "--components", "2", "--quiet")
        assert r.returncode == 2 and "already exists" in r.stderr and str(dst) in r.stderr
    assert (keep / "mine.txt").read_text() == "keep" and BTF.open(small_btf.path).layout == "images"
    # An output under a file is one line, exit 2 (not a traceback).
    (tmp_path / "afile").write_text("")
    r = run_cli("compress", small_btf.path, tmp_path / "afile" / "x.btf", "--components", "2")
    assert r.returncode == 2 and "not a folder" in r.stderr and "Traceback" not in r.stderr
    # calibrate on a source with a bad image: exit 2, and no half-calibrated BTF left.
    bad = tmp_path / "bad.btf"
    shutil.copytree(small_btf.path, bad)
    victim = sorted((bad / "images").iterdir())[3]
    victim.write_bytes(victim.read_bytes()[:40])
    r = run_cli("calibrate", bad, "--brdf", "curet:5", tmp_path / "c.btf", "--quiet")
    assert r.returncode == 2 and not (tmp_path / "c.btf").exists(), r.stderr
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".c.btf")]
    # A header whose settings are not rows of 4 numbers, or an image of another size.
    hdr = json.loads((bad / "btf.json").read_text())
    hdr["settings"][2] = [200, 0, "x"]
    (bad / "btf.json").write_text(json.dumps(hdr))
    with pytest.raises(InputError, match="btf.json"):
        BTF.open(bad)
    other = tmp_path / "other.btf"
    shutil.copytree(small_btf.path, other)
    shutil.copy(capture_btf("pebbles", tmp_path / "tiny.btf", regular_grid(1, 2), size=8, spp=1).image_path(0),
                other / "images" / "00001.exr")
    with pytest.raises(InputError, match="00001.exr.*damaged"):  # its size is not the logged one
        BTF.open(other).image_at(1)
    # Logged as it is (a writer of another shape), the header's shape check refuses it.
    from mitsuba_btf.io.btf import _sha1
    f = other / "images" / "00001.exr"
    with open(other / "index.jsonl", "a") as log:
        log.write(json.dumps({"i": 1, "sha1": _sha1(f), "bytes": f.stat().st_size}) + "\n")
    with pytest.raises(InputError, match="00001.exr.*header says 16x16"):
        BTF.open(other).image_at(1)


@pytest.mark.parametrize("per_view", [False, True], ids=["global", "per_view"])
@pytest.mark.parametrize("half", [True, False], ids=["half", "float"])
def test_compressed_plugin_scalar_in_process_agrees_with_the_vectorized_one(small_btf, tmp_path, per_view, half):
    """The scalar kernels of the PCA texels (their blend of the factors and reconstruction) give the
    vectorized values, with the Eq. 8 blend of several settings and with one setting; in process, so
    that coverage and mutation tools see the scalar code run.  The texel bytes are the factors' own."""
    c = compress_btf(small_btf, tmp_path / "c.btf", components=5, per_view=per_view, half_basis=half)
    m = c.model()
    K4 = 4 * -(-m.k // 4)
    P = small_btf.shape[0] * small_btf.shape[1]
    rng = np.random.default_rng(3)
    n = 4
    uv = rng.uniform(-0.5, 1.5, (n, 2))
    wi = angles_to_vector(rng.uniform(0, 75, n), rng.uniform(-180, 180, n))
    wo = angles_to_vector(rng.uniform(0, 75, n), rng.uniform(-180, 180, n))
    first = mi.variant()
    want = {}
    for mode in ("eq8", "nearest"):
        b = mi.load_dict({"type": "btf", "filename": str(c.path), "interpolation": mode})
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
        si.wi = mi.Vector3f(wi[:, 0], wi[:, 1], wi[:, 2])
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        want[mode] = np.array(b.eval(mi.BSDFContext(), si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]))).T
        assert b.texel_bytes == m.groups * P * K4 * (2 if half else 4) + len(c) * c.shape[2] * K4 * 4 + m.mean.nbytes
    assert np.abs(want["eq8"] - want["nearest"]).max() > 1e-4  # the blend is not one setting
    try:
        mitsuba_btf.set_variant("scalar_rgb")
        for mode in ("eq8", "nearest"):
            b = mi.load_dict({"type": "btf", "filename": str(c.path), "interpolation": mode})
            assert b.texel_bytes == m.groups * P * K4 * 4 + len(c) * c.shape[2] * K4 * 4 + m.mean.nbytes
            np.testing.assert_allclose(eval_one_query_at_a_time(b, uv, wi, wo), want[mode], rtol=1e-3, atol=1e-6)
    finally:
        mitsuba_btf.set_variant(first)
    assert mi.variant() == first
