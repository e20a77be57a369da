import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir():
    if not SHARED.is_dir():
        pytest.skip(f"shared data folder {SHARED} not present")
    return SHARED


def run_cli(*args, env=None, cwd=None):
    """Run ``python -m mitsuba_btf.cli`` in a subprocess; returns CompletedProcess."""
    import subprocess
    e = dict(os.environ)
    if env:
        e.update(env)
    return subprocess.run([sys.executable, "-m", "mitsuba_btf.cli", *map(str, args)], capture_output=True,
                          text=True, env=e, cwd=cwd, timeout=600)


def eval_one_query_at_a_time(bsdf, uv, wi, wo):
    """``bsdf.eval`` at each query ``(uv[i], wi[i], wo[i])`` alone, the first three channels, ``(n, 3)``:
    the form a scalar variant takes (no arrays of queries); shading normal +z."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    out = []
    for i in range(len(uv)):
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.uv = mi.Point2f(*uv[i])
        si.wi = mi.Vector3f(*wi[i])
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        out.append(np.array(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*wo[i]))).ravel()[:3])
    return np.array(out)


def random_settings(rng, n):
    """``n`` settings ``(θv, φv, θl, φl)`` in degrees, drawn uniformly (θ below 89°), ``(n, 4)``."""
    import numpy as np
    return np.column_stack([rng.uniform(0, 89, n), rng.uniform(-180, 180, n),
                            rng.uniform(0, 89, n), rng.uniform(-180, 180, n)])
