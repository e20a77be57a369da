"""The fitted ``principled`` baseline (``scripts/fit_svbrdf.py``): its visibility masks."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import mitsuba_btf  # noqa: E402,F401
import mitsuba as mi  # noqa: E402


def test_masks_keep_cast_shadows_out_of_the_fitted_base_colour(tmp_path):
    if not mi.variant().endswith("ad_rgb") or mi.variant().startswith("scalar"):
        pytest.skip("the fit needs a vectorized AD RGB variant")
    from fit_svbrdf import fit_principled, visibility
    from mitsuba_btf.io.samples import load_sample_set, write_sample_set
    from mitsuba_btf.render import independent
    n = 32
    y, x = np.mgrid[0:n, 0:n].astype(float)
    h = 7.0 * np.exp(-((x - 16) ** 2 + (y - 16) ** 2) / (2 * 3.0 ** 2))  # a tall bump: long cast shadows
    rho = 0.5
    S = np.array([[0.0, 0.0, t, p] for t in (50.0, 70.0) for p in (0.0, 90.0, 180.0, 270.0)] + [[0, 0, 10.0, 0]])
    write_sample_set(tmp_path / "s", [np.repeat(independent.render(h, rho, s)[..., None], 3, 2) for s in S], S,
                     rectified=True, material="bump")
    samples = load_sample_set(tmp_path / "s")
    seen, lit = visibility(h, S)
    assert seen.shape == (len(S), 2, n, n) and lit.shape == (len(S), n, n)
    assert (~lit[:-1]).sum() > 100 and lit[-1].mean() > 0.9  # low lights shadow, the high one hardly
    albedo = np.full((n, n, 3), rho, np.float32)
    fits = {m: fit_principled(samples, h, albedo, steps=100, masks=m, holdout=0) for m in (True, False)}
    shadowed = (~lit[:-1]).sum(0) >= 2  # texels in the shadow of at least two of the lights
    err = {m: float(np.abs(f["base_color"][shadowed] - rho).mean()) for m, f in fits.items()}
    assert err[True] < 0.75 * err[False], err
