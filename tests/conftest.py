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
