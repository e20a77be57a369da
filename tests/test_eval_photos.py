"""The real-photo evaluation's own helpers (``scripts/eval_photos.py``)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import eval_photos  # noqa: E402


def test_splits_are_disjoint_sets_of_four_spread_over_the_lights():
    s12 = eval_photos.splits_for(12)
    assert [len(s) for s in s12] == [4, 4, 4] and sorted(i for s in s12 for i in s) == list(range(12))
    s8 = eval_photos.splits_for(8)
    assert all(len(s) == 4 and max(s) - min(s) >= 4 for s in s8) and len({i for s in s8 for i in s}) == 8


def test_score_is_invariant_to_the_prediction_gain_and_reads_only_the_mask():
    rng = np.random.default_rng(0)
    photo = rng.uniform(0.1, 0.6, size=(20, 24, 3))
    mask = np.zeros((20, 24), bool)
    mask[4:16, 5:19] = True
    pred = photo + 0.01 * rng.standard_normal(photo.shape)
    a, b = eval_photos.score(pred, photo, mask), eval_photos.score(3.0 * pred, photo, mask)
    assert a["psnr"] == pytest.approx(b["psnr"]) and a["ssim"] == pytest.approx(b["ssim"], abs=1e-6)
    assert a["psnr"] == pytest.approx(40.0, abs=1.0) and a["detail"] > 0.5
    spoiled = pred.copy()
    spoiled[~mask] = 9.0
    assert eval_photos.score(spoiled, photo, mask)["psnr"] == pytest.approx(a["psnr"], abs=0.2)


def test_sphere_normals_face_the_camera_at_the_centre_and_tilt_up_at_the_top():
    y, x = np.mgrid[0:41, 0:41]
    n = eval_photos.sphere_normals((y - 20) ** 2 + (x - 20) ** 2 <= 18 ** 2)
    assert np.allclose(n[20, 20], [0, 0, 1], atol=0.02)
    assert n[5, 20, 1] > 0.7 and n[20, 35, 0] > 0.7  # rows go down, the frame's y up


def _results():
    row = {"light": 3, **{m: {"psnr": 30.0 + k, "ssim": 0.9, "detail": 0.8} for k, m in enumerate(eval_photos.METHODS)}}
    splits = [{"held": [3], "rows": [row], "template_relief": 0.5}]
    return {"code_version": "ab" * 20, "objects": {"stone": {"splits": splits, "summary": eval_photos.summarize(splits)}},
            "encoding_check_gray_deg": {"linear": 4.5, "srgb": 16.0}}


def test_the_page_holds_the_json_figures_and_the_verdict(tmp_path):
    r = _results()
    eval_photos.write_doc(r, tmp_path / "p.md", "scripts/eval_photos.py --out X")
    text = (tmp_path / "p.md").read_text()
    s = r["objects"]["stone"]["summary"]
    for m in eval_photos.METHODS:
        assert f"**{s[m]['psnr']:.2f}**" in text
    best = max(eval_photos.BASELINES, key=lambda m: s[m]["psnr"])
    assert f"Best baseline: {best}" in text and "NOT met" in text and "abababababab" in text
    assert "Relief scale chosen by the samples' leave-one-out: 0.5" in text and "sRGB 16.00°" in text
