"""The BTF folder's reading side (mitsuba_btf.io.btf): its summary, nearest setting, resume refusals."""

import numpy as np
import pytest

import mitsuba_btf  # noqa: F401
from mitsuba_btf.directions import regular_grid
from mitsuba_btf.errors import InputError
from mitsuba_btf.io.btf import BTF, _ranges, btf_info


def _partial(path, written, meta=None):
    S = regular_grid(1, 4)  # 16 settings: θ 45°, φ every 90°
    b = BTF.create(path, S, (3, 2, 1), meta or {})
    for i in written:
        b.write(i, np.full((3, 2, 1), 0.1 * (i + 1), np.float32))
    return BTF.open(path)


def test_ranges():
    assert _ranges([]) == ""
    assert _ranges([3]) == "3"
    assert _ranges([0, 1, 2, 3, 4, 7, 9, 10]) == "0-4, 7, 9-10"
    assert _ranges([5, 6]) == "5-6"


def test_info_reports_every_field(tmp_path):
    b = _partial(tmp_path / "p.btf", [0, 1, 2, 5, 9, 10], {"material": "x"})
    (tmp_path / "p.btf" / "images" / "00005.exr").write_bytes(b"cut")  # another size than logged
    d = b.info()
    assert d["path"] == str(tmp_path / "p.btf") and d["layout"] == "images"
    assert d["settings"] == 16 and d["shape"] == [3, 2, 1] and d["pixel_type"] == "half"
    assert d["meta"] == {"material": "x"}
    assert d["images_done"] == 5
    assert d["images_missing"] == "3-4, 6-8, 11-15"
    assert list(d["images_damaged"]) == ["5"] and "bytes" in d["images_damaged"]["5"]
    assert d["verified"] == "sizes" and d["pack"] == "none"
    assert d["view_theta_range"] == [45.0, 45.0] and d["light_theta_range"] == [45.0, 45.0]
    # Nearest other setting: one light azimuth step of 90° (Eq. 6, β = 1).
    assert d["median_neighbour_distance_deg"] == pytest.approx(90.0)
    v = btf_info(tmp_path / "p.btf", verify=True)
    assert v["verified"] == "checksums" and v["images_done"] == 5
    (tmp_path / "p.btf" / "images" / "00001.exr").write_bytes(
        (tmp_path / "p.btf" / "images" / "00002.exr").read_bytes())  # same size, other content
    assert BTF.open(tmp_path / "p.btf").info()["images_done"] == 5  # sizes alone cannot tell
    assert "checksum" in btf_info(tmp_path / "p.btf", verify=True)["images_damaged"]["1"]


def test_nearest_and_the_isotropic_mark(tmp_path):
    b = _partial(tmp_path / "n.btf", range(16))
    S = b.settings
    assert b.nearest(S[7, :2], S[7, 2:]) == 7
    q_view, q_light = [45.0, 10.0], [45.0, 100.0]  # rotated by 10° from setting (0°, 90°)
    j = b.nearest(q_view, q_light, isotropic=False)
    assert np.allclose(S[j], [45, 0, 45, 90])
    # Eq. 7 sees only the relative azimuth (90°): every setting with that difference ties, the
    # first of them wins; Eq. 6 would not pick it for a query rotated by 100°.
    rot = [45.0, 100.0], [45.0, 190.0]
    iso = b.nearest(*rot, isotropic=True)
    assert (S[iso, 3] - S[iso, 1]) % 360 == 90 and iso == min(i for i in range(16) if (S[i, 3] - S[i, 1]) % 360 == 90)
    assert b.nearest(*rot, isotropic=False) != iso
    # isotropic=None follows the BTF's mark.
    marked = _partial(tmp_path / "m.btf", range(16), {"isotropic": True})
    assert marked.nearest(*rot) == iso and b.nearest(*rot) == b.nearest(*rot, isotropic=False)


def test_resume_refusals_name_the_first_differing_setting(tmp_path):
    b = _partial(tmp_path / "r.btf", [0])
    other = b.settings.copy()
    other[3, 1] += 7.0
    with pytest.raises(InputError, match=r"settings differ \(16 there, 16 now, first at row 3: "
                                         r"\[45.0, 0.0, 45.0, -90.0\] there, \[45.0, 7.0, 45.0, -90.0\] now\)"):
        BTF.create(tmp_path / "r.btf", other, (3, 2, 1), resume=True)
    with pytest.raises(InputError, match=r"settings differ \(16 there, 15 now\)"):
        BTF.create(tmp_path / "r.btf", b.settings[:15], (3, 2, 1), resume=True)
    with pytest.raises(InputError, match=r"image shape \[3, 2, 1\] there, \[3, 2, 3\] now"):
        BTF.create(tmp_path / "r.btf", b.settings, (3, 2, 3), resume=True)


def test_image_modes_follow_their_own_rules(tmp_path):
    """``BTF.image``: nearest ignores Eq. 7 even on an isotropic BTF; eq8 uses the given γ; float32 out."""
    from mitsuba_btf.directions import eq8_weights
    S = np.array([[30, 0, 30, 180], [30, 80, 30, -80], [60, 0, 30, 0]], np.float64)
    b = BTF.create(tmp_path / "i.btf", S, (2, 2, 1), {"isotropic": True})
    for i in range(3):
        b.write(i, np.full((2, 2, 1), float(i + 1), np.float32))
    b = BTF.open(tmp_path / "i.btf")
    q = ([30.0, 90.0], [30.0, -90.0])  # setting 0 rotated by 90°: Eq. 7 distance 0, Eq. 6 nearest is 1
    assert b.nearest(*q) == 0 and b.nearest(*q, isotropic=False) == 1
    assert b.image(*q, interpolation="nearest")[0, 0, 0] == 2.0  # the stored setting nearest by Eq. 6
    for gamma in (2.0, 20.0):
        idx, w, _ = eq8_weights(q[0] + q[1], S, 3, 1.0, gamma)
        want = sum(wk * (int(i) + 1) for i, wk in zip(idx[0], w[0]))
        got = b.image(*q, m=3, gamma=gamma)
        assert got.dtype == np.float32 and got[0, 0, 0] == pytest.approx(want, rel=1e-6)
    with pytest.raises(ValueError, match="quadrilinear interpolation needs a BTF on a full regular grid"):
        b.image(*q, interpolation="quadrilinear")


def test_quadrilinear_at_a_node_reads_no_other_image(tmp_path):
    b = _partial(tmp_path / "q.btf", range(16))
    for i in set(range(16)) - {7}:  # every other image damaged: none of them is needed
        (tmp_path / "q.btf" / "images" / f"{i:05d}.exr").write_bytes(b"cut")
    got = b.image(b.settings[7, :2], b.settings[7, 2:], interpolation="quadrilinear")
    assert np.allclose(got, 0.8, atol=1e-3)  # image 7 alone (weight 1; the others weigh 0)


def test_summary_of_one_setting_and_defaults_of_the_checks(tmp_path):
    one = BTF.create(tmp_path / "one.btf", np.array([[10.0, 0, 20, 0]]), (2, 2, 1), {})
    one.write(0, np.ones((2, 2, 1), np.float32))
    d = BTF.open(tmp_path / "one.btf").info()
    assert d["settings"] == 1 and "median_neighbour_distance_deg" not in d
    b = _partial(tmp_path / "d.btf", [0, 1, 2])
    p = b.image_path(1)
    raw = bytearray(p.read_bytes())
    raw[-3] ^= 0x10  # same size, other bytes
    p.write_bytes(bytes(raw))
    assert 1 not in BTF.open(tmp_path / "d.btf").done()  # checksums by default
    assert 1 in BTF.open(tmp_path / "d.btf").done(verify=False)
    assert "1" not in btf_info(tmp_path / "d.btf")["images_damaged"]  # sizes by default: cheap
    planted = [tmp_path / "d.btf" / "images" / f".{k:05d}.exr.x.tmp.exr" for k in (4, 5)]
    for q in planted:
        q.write_bytes(b"0")
    assert sorted(BTF.open(tmp_path / "d.btf").remove_temporaries()) == sorted(planted)
    assert not any(q.exists() for q in planted)


def test_median_neighbour_distance_is_the_nearest_other_setting(tmp_path):
    # Light azimuths 0, 10, 30, 60, 100°: nearest others 10, 10, 20, 30, 40 -> median 20.
    S = np.array([[0.0, 0, 40, a] for a in (0, 10, 30, 60, 100)])
    b = BTF.create(tmp_path / "nn.btf", S, (2, 2, 1), {})
    assert b.info()["median_neighbour_distance_deg"] == pytest.approx(20.0, abs=1e-6)
    # The resume refusal shows both rows to three decimals.
    S[2, 3] = 30.12345
    BTF.create(tmp_path / "r.btf", S, (2, 2, 1), {})
    other = S.copy()
    other[2, 3] = 30.45678
    with pytest.raises(InputError, match=r"first at row 2: \[0.0, 0.0, 40.0, 30.123\] there, "
                                         r"\[0.0, 0.0, 40.0, 30.457\] now"):
        BTF.create(tmp_path / "r.btf", other, (2, 2, 1), resume=True)


def _header(tmp_path, **change):
    """A valid header written to a fresh BTF folder, with ``change`` applied (None removes a key)."""
    b = _partial(tmp_path / "h.btf", [])
    h = dict(b.header)
    for k, v in change.items():
        if v is None:
            h.pop(k)
        else:
            h[k] = v
    import json
    (tmp_path / "h.btf" / "btf.json").write_text(json.dumps(h))
    return tmp_path / "h.btf"


@pytest.mark.parametrize("change,message", [
    ({"format": "other"}, "not a version-1 mitsuba-btf header"),
    ({"version": 99}, "not a version-1 mitsuba-btf header"),
    ({"format": None}, "not a version-1 mitsuba-btf header"),
    ({"settings": None}, "header lacks 'settings'"),
    ({"shape": None}, "header lacks 'shape'"),
    ({"settings": [[1, 2, "x", 4]]}, "settings must be rows of 4 numbers and shape a list of integers"),
    ({"shape": [3, "two", 1]}, "settings must be rows of 4 numbers and shape a list of integers"),
    ({"settings": [[1, 2, 3]]}, r"settings must be a non-empty list of \[θv, φv, θl, φl\] rows of finite degrees"),
    ({"settings": [1, 2, 3, 4]}, "settings must be a non-empty list"),
    ({"settings": []}, "settings must be a non-empty list"),
    ({"settings": [[1, 2, 3, float("nan")]]}, "settings must be a non-empty list"),
    ({"shape": [3, 2]}, r"shape must be \[H, W, C\] of positive integers, got \[3, 2\]"),
    ({"shape": [3, 0, 1]}, r"shape must be \[H, W, C\] of positive integers, got \[3, 0, 1\]"),
    ({"layout": "tiles"}, "unknown layout 'tiles' \\(expected 'images' or 'pca'\\)"),
])
def test_open_refuses_a_malformed_header_naming_it(tmp_path, change, message):
    from mitsuba_btf.io.btf import BTF_VERSION
    assert BTF_VERSION == 1
    path = _header(tmp_path, **change)
    with pytest.raises(InputError, match=message) as e:
        BTF.open(path)
    assert e.value.path == str(path / "btf.json")


def test_open_refuses_missing_folder_header_and_bad_json(tmp_path):
    with pytest.raises(InputError, match="BTF not found \\(expected a folder with btf.json\\)") as e:
        BTF.open(tmp_path / "none.btf")
    assert e.value.path == str(tmp_path / "none.btf")
    (tmp_path / "empty.btf").mkdir()
    with pytest.raises(InputError, match="missing BTF header") as e:
        BTF.open(tmp_path / "empty.btf")
    assert e.value.path == str(tmp_path / "empty.btf" / "btf.json")
    path = _header(tmp_path)
    (path / "btf.json").write_text("{oops")
    with pytest.raises(InputError, match="not valid JSON"):
        BTF.open(path)
    (path / "btf.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(InputError, match="not valid JSON"):
        BTF.open(path)


def test_open_reads_what_create_wrote(tmp_path):
    S = np.array([[10.1234567, 20.0, 30.0, -40.0], [0.0, 0.0, 45.0, 90.0]])
    b = BTF.create(tmp_path / "c.btf", S, (4, 5), {"material": "m"}, pixel_type="float")
    o = BTF.open(tmp_path / "c.btf")
    assert o.shape == (4, 5, 1) and b.shape == (4, 5, 1)  # a 2-D shape gets one channel
    assert o.pixel_type == "float" and o.layout == "images" and o.meta == {"material": "m"}
    np.testing.assert_array_equal(o.settings, np.round(S, 6))
    h = o.header
    assert h["format"] == "mitsuba-btf" and h["version"] == 1 and h["angles"] == "degrees"
    assert h["plane"] == "surface" and "radiance" in h["radiometry"]
    assert sorted(p.name for p in (tmp_path / "c.btf").iterdir()) == ["btf.json", "images", "index.jsonl"]
    assert (tmp_path / "c.btf" / "index.jsonl").read_text() == ""
    assert BTF.create(tmp_path / "d.btf", S, (4, 5, 3)).meta == {} and BTF.open(tmp_path / "d.btf").pixel_type == "half"


def test_create_refuses_an_existing_folder_a_pixel_type_and_other_inputs(tmp_path):
    S = regular_grid(1, 4)
    with pytest.raises(ValueError, match="pixel_type must be 'half' or 'float'"):
        BTF.create(tmp_path / "p.btf", S, (3, 2, 1), pixel_type="int")
    assert not (tmp_path / "p.btf").exists()
    b = BTF.create(tmp_path / "x.btf", S, (3, 2, 1), {"sha": "a"})
    b.write(2, np.full((3, 2, 1), 0.5, np.float32))
    with pytest.raises(InputError, match=r"already exists \(pass resume=True to continue it, or remove it\)") as e:
        BTF.create(tmp_path / "x.btf", S, (3, 2, 1))
    assert e.value.path == str(tmp_path / "x.btf")
    with pytest.raises(InputError, match=r"cannot resume: sha differs \('a' there, 'b' now\): made from other inputs"):
        BTF.create(tmp_path / "x.btf", S, (3, 2, 1), {"sha": "b"}, resume=True, must_match=("sha",))
    with pytest.raises(InputError, match=r"cannot resume: sha differs \('a' there, None now\)"):
        BTF.create(tmp_path / "x.btf", S, (3, 2, 1), None, resume=True, must_match=("sha",))
    # Settings within 1e-5° of the stored ones, and meta keys outside must_match, resume.
    r = BTF.create(tmp_path / "x.btf", S + 5e-6, (3, 2), {"sha": "a", "note": "new"}, resume=True, must_match=("sha",))
    assert r.done() == {2} and r.meta == {"sha": "a"}


def test_image_at_reads_one_logged_image_or_says_why_not(tmp_path):
    b = _partial(tmp_path / "i.btf", [0, 1, 4])
    np.testing.assert_array_equal(b.image_at(1), np.full((3, 2, 1), np.float16(0.2), np.float32))
    assert b.image_at(4).dtype == np.float32 and b.image_at(4).shape == (3, 2, 1)
    for i in (-1, 16):
        with pytest.raises(IndexError, match=rf"setting index {i} outside 0\.\.15"):
            b.image_at(i)
    with pytest.raises(InputError, match="image of setting 2 not written yet") as e:
        b.image_at(2)
    assert e.value.path == str(b.image_path(2))
    b.image_path(0).write_bytes(b.image_path(0).read_bytes() + b"x")
    with pytest.raises(InputError, match=r"image of setting 0 is damaged: .*bytes.*\(a resumed synthesis redoes it\)"):
        BTF.open(b.path).image_at(0)
    # An image of another shape than the header's (written behind the BTF's back, then logged).
    from mitsuba_btf.io.images import write_image
    c = BTF.create(tmp_path / "s.btf", regular_grid(1, 4), (3, 2, 1))
    c.write(0, np.zeros((3, 2, 1), np.float32))
    write_image(c.image_path(0), np.zeros((2, 3), np.float32))
    c.path.joinpath("index.jsonl").write_text("")  # no logged size: the shape check speaks
    with pytest.raises(InputError, match=r"image is 3x2x1, the BTF's header says 2x3x1"):
        BTF.open(c.path).image_at(0)


def test_a_header_without_optional_fields_reads_with_their_defaults(tmp_path):
    path = _header(tmp_path, meta=None, layout=None, pixel_type=None)
    b = BTF.open(path)
    assert b.meta == {} and b.layout == "images" and b.pixel_type == "half" and len(b) == 16
    assert b.shape == (3, 2, 1) and b.settings.shape == (16, 4)


def test_pack_refuses_a_compressed_btf_and_holds_the_images_as_half_floats(tmp_path):
    import json
    b = _partial(tmp_path / "k.btf", range(16))
    path = b.pack()
    assert path == b.path / "texels.npy"
    a = np.load(path)
    assert a.dtype == np.float16 and a.shape == (16, 3, 2, 1)
    for i in (0, 7, 15):
        np.testing.assert_array_equal(a[i], b.image_at(i).astype(np.float16))
    info = json.loads((b.path / "texels.json").read_text())
    assert set(info) == {"index_sha1", "bytes", "sha1"} and info["bytes"] == path.stat().st_size
    assert not list(b.path.glob(".*tmp"))
    pca = _header(tmp_path / "pca", layout="pca")
    with pytest.raises(InputError, match="a 'pca' BTF has no images to pack") as e:
        BTF.open(pca).pack()
    assert e.value.path == str(pca / "btf.json")


def test_write_takes_2d_images_and_refuses_other_shapes(tmp_path):
    b = BTF.create(tmp_path / "w.btf", regular_grid(1, 4), (3, 2, 1))
    b.write(1, np.full((3, 2), 0.25, np.float32))  # a gray image without its channel axis
    np.testing.assert_array_equal(BTF.open(b.path).image_at(1), np.full((3, 2, 1), 0.25, np.float32))
    with pytest.raises(ValueError, match=r"^image 3: shape \(2, 2, 1\) differs from the BTF's \(3, 2, 1\)$"):
        b.write(3, np.zeros((2, 2, 1)))


def test_missing_checks_checksums_by_default(tmp_path):
    b = _partial(tmp_path / "m.btf", [0, 1, 2])
    p1, p2 = b.image_path(1), b.image_path(2)
    p1.write_bytes(p2.read_bytes())  # same size as logged, other content
    assert b.missing() == [1] + list(range(3, 16)) and b.missing(verify=True) == b.missing()
    assert b.missing(verify=False) == list(range(3, 16))


def test_image_defaults_are_the_plugins(tmp_path):
    """Eq. 8's defaults are the plugin's (M 4, β 1, γ 8), and ``auto`` picks quadrilinear on a
    full regular grid, Eq. 8 on any other set."""
    from mitsuba_btf.directions import eq8_weights
    b = _partial(tmp_path / "e.btf", range(16))
    view, light = [40.0, 20.0], [50.0, 130.0]
    idx, w, _ = eq8_weights(view + light, b.settings, 4, 1.0, 8.0)
    want = sum(wk * b.image_at(int(i)) for i, wk in zip(idx[0], w[0]))
    np.testing.assert_allclose(b.image(view, light, interpolation="eq8"), want, rtol=1e-6)
    assert not np.allclose(b.image(view, light, interpolation="eq8", m=2), want, rtol=1e-3)
    np.testing.assert_allclose(b.image(view, light), b.image(view, light, interpolation="quadrilinear"))
    assert not np.allclose(b.image(view, light), want, rtol=1e-3)
    part = BTF.create(tmp_path / "p.btf", b.settings[:15], (3, 2, 1), {})
    for i in range(15):
        part.write(i, np.full((3, 2, 1), 0.1 * (i + 1), np.float32))
    np.testing.assert_allclose(part.image(view, light), part.image(view, light, interpolation="eq8"))


def test_refusals_name_their_file_and_pack_shows_its_progress(tmp_path):
    b = _partial(tmp_path / "r.btf", range(16))
    hp = str(b.path / "btf.json")
    for kw in ({"settings": b.settings[:15], "shape": (3, 2, 1)}, {"settings": b.settings, "shape": (3, 2, 3)}):
        with pytest.raises(InputError, match="cannot resume") as e:
            BTF.create(b.path, kw["settings"], kw["shape"], resume=True)
        assert e.value.path == hp
    with pytest.raises(InputError, match="cannot resume: sha differs") as e:
        BTF.create(b.path, b.settings, (3, 2, 1), {"sha": "x"}, resume=True, must_match=("sha",))
    assert e.value.path == hp
    from conftest import run_cli
    r = run_cli("pack", b.path)  # the command shows the pack's progress bar
    assert r.returncode == 0 and "pack" in r.stderr and "16/16" in r.stderr, r.stderr
    # Missing alone, or damaged alone, is enough to refuse a pack, which names the BTF's folder.
    for case in ("missing", "damaged"):
        u = _partial(tmp_path / f"{case}.btf", range(16) if case == "damaged" else range(15))
        if case == "damaged":
            u.image_path(4).write_bytes(b"cut")
        with pytest.raises(InputError, match=r"^.*: cannot pack: 1 of 16 images missing or damaged") as e:
            u.pack()
        assert e.value.path == str(u.path)
    # A pack whose size is not the recorded one says both sizes.
    import json
    info = json.loads((b.path / "texels.json").read_text())
    (b.path / "texels.json").write_text(json.dumps({**info, "bytes": info["bytes"] + 1}))
    with pytest.warns(UserWarning, match=rf"texels\.npy is {info['bytes']} bytes, texels\.json recorded {info['bytes'] + 1}"):
        assert BTF.open(b.path).packed() is None
    c = _partial(tmp_path / "two.btf", [])
    c2 = BTF.create(tmp_path / "pair.btf", c.settings[:2], (3, 2, 1))
    assert c2.info()["median_neighbour_distance_deg"] == pytest.approx(90.0)  # two settings have neighbours
    # Image shape mismatch names the image file.
    from mitsuba_btf.io.images import write_image
    write_image(c2.image_path(0), np.zeros((2, 3), np.float32))
    with pytest.raises(InputError, match="the BTF's header says") as e:
        c2.image_at(0)
    assert e.value.path == str(c2.image_path(0))
