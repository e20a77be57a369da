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
