"""The scene evaluation's own helpers (``scripts/eval_scene.py``)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import eval_scene  # noqa: E402


def test_grazing_mirror_settings_are_grazing_views_with_the_light_near_their_mirror():
    S = np.array([[75.0, 0.0, 75.0, 180.0],   # grazing, exact mirror: kept
                  [75.0, 0.0, 60.0, 170.0],   # grazing, 17° off the mirror: kept
                  [75.0, 0.0, 75.0, 0.0],     # grazing, light beside the camera (back-scatter): not
                  [45.0, 0.0, 45.0, 180.0],   # mirror, but not grazing: not
                  [60.0, 90.0, 60.0, 270.0],  # θ = 60° counts as grazing, azimuth 90°: kept
                  [75.0, 0.0, 30.0, 180.0]])  # grazing, 45° off the mirror: not
    assert eval_scene.grazing_mirror_settings(S).tolist() == [0, 1, 4]
    many = np.tile(S[:1], (30, 1))
    picked = eval_scene.grazing_mirror_settings(many, n=7)
    assert len(picked) == 7 and len(set(picked.tolist())) == 7 and np.all(np.diff(picked) > 0)


def test_scores_are_taken_on_the_display_exposed_to_the_reference():
    # The reference's 99th percentile over the object is shown at 0.8 (linear, then sRGB): a render
    # twice as bright clips at 1 there, one equal to the reference scores infinitely well, and the
    # reference itself is not scored.
    mask = np.zeros((8, 8), bool)
    mask[2:6, 2:6] = True
    ref = np.full((8, 8, 3), 0.25, np.float32)
    ref[~mask] = 9.0  # outside the object: ignored by the exposure and the scores
    imgs = {"ref": ref, "same": ref.copy(), "bright": 2 * ref}
    s = eval_scene.scores_against(imgs, "ref", mask)
    assert set(s) == {"same", "bright"}
    assert s["same"]["psnr"] == float("inf") and s["same"]["flip"] == 0.0
    srgb = eval_scene.linear_to_srgb(np.array([0.8, 1.0]))
    assert s["bright"]["psnr"] == pytest.approx(-10 * np.log10((srgb[1] - srgb[0]) ** 2), abs=0.006)
    assert s["bright"]["flip"] > 0


def test_no_two_renders_of_a_scene_share_a_sampler_seed():
    labels = ["gt", "floor", "bump", "principled", "material", "default", "aniso", "g16s"]
    for scene in ("cylinder", "sphere", "plane"):
        seeds = [eval_scene.render_seed(scene, k) for k in labels]
        assert len(set(seeds)) == len(seeds)
        eval_scene.check_seeds(scene, labels)
    assert eval_scene.render_seed("cylinder", "gt") != eval_scene.render_seed("sphere", "gt")
    assert eval_scene.render_seed("plane", "floor") == eval_scene.render_seed("plane", "floor")  # stable
    import unittest.mock as um
    with um.patch.object(eval_scene, "render_seed", lambda scene, label: 0):
        with pytest.raises(RuntimeError, match="share a render seed"):
            eval_scene.check_seeds("plane", ["gt", "default"])


def test_the_render_key_follows_the_seed_and_the_code(monkeypatch):
    a = eval_scene.render_key({"type": "diffuse"}, "plane", 64, 16, 1)
    assert a == eval_scene.render_key({"type": "diffuse"}, "plane", 64, 16, 1)
    assert a != eval_scene.render_key({"type": "diffuse"}, "plane", 64, 16, 2)
    import mitsuba_btf.runtime as rt
    monkeypatch.setattr(rt, "code_version", lambda extra=(): "other code")
    assert a != eval_scene.render_key({"type": "diffuse"}, "plane", 64, 16, 1)


def test_code_version_is_stable_and_follows_the_extra_sources(tmp_path):
    from mitsuba_btf.runtime import code_version
    v = code_version()
    assert len(v) == 40 and v == code_version()
    extra = tmp_path / "s.py"
    extra.write_text("x = 1\n")
    w = code_version(extra=[extra])
    extra.write_text("x = 2\n")
    assert w != v and code_version(extra=[extra]) != w
