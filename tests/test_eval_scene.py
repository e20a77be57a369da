"""The scene evaluation's own helpers (``scripts/eval_scene.py``)."""

import sys
from pathlib import Path

import numpy as np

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
