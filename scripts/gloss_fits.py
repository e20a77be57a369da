#!/usr/bin/env python
"""The templates' specular-lobe fit (:mod:`mitsuba_btf.synthesis.gloss`) on pipeline runs, per loss.

Prints, for each run folder (``run`` output: ``samples/`` and
``recovered/``), the RMS log ratio and the squared residual of the
diffuse-only fit, the residual with the best lobe of every ``alpha`` of the
grid, the lobe kept and its ``gain`` against :data:`~mitsuba_btf.synthesis.gloss.MIN_GAIN`.
These are the figures :data:`~mitsuba_btf.synthesis.gloss.MIN_GAIN` was chosen
from (on the tuning materials of ``scripts/eval_scene.py``).

Usage::

    .venv/bin/python scripts/gloss_fits.py RUN [RUN ...] [--loss log|squared]

e.g. with ``scripts/eval_scene.py --out EV``: ``EV/pebbles/run EV/roughplastic/run``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import mitsuba_btf.synthesis.gloss as gloss
from mitsuba_btf.io.samples import load_sample_set


def fit_with_trace(run: Path, loss: str) -> tuple[object, list]:
    """The lobe :func:`~mitsuba_btf.synthesis.gloss.fit_gloss_to_recovery` keeps for ``run``, and every fit it made."""
    trace = []
    inner = gloss._fit_weights

    def recording(D, S, obs, loss_, dr, sr):
        out = inner(D, S, obs, loss_, dr, sr)
        trace.append((out, np.size(obs)))
        return out
    gloss._fit_weights = recording
    try:
        lobe = gloss.fit_gloss_to_recovery(load_sample_set(run / "samples"), run / "recovered", loss=loss)
    finally:
        gloss._fit_weights = inner
    return lobe, trace


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--loss", choices=gloss.LOSSES, default=gloss.DEFAULT_LOSS)
    a = ap.parse_args(argv)
    print(f"loss {a.loss}, keep when gain >= {gloss.MIN_GAIN[a.loss]}")
    for run in a.runs:
        lobe, trace = fit_with_trace(run, a.loss)
        (_, _, r0), n = trace[0]
        per_alpha = " ".join(f"α{al:.2f}:{gloss._gain(r0, out[2], n, a.loss):+.3f}/ks{out[1]:.2f}"
                             for al, (out, _) in zip(gloss.DEFAULT_ALPHAS, trace[1:]))
        base = f"rms log {np.sqrt(r0 / n):.3f}" if a.loss == "log" else f"residual {r0:.3g}"
        kept = "matte (no lobe)" if lobe is None else \
            f"α {lobe.alpha:.2f} specular {lobe.specular:.2f} diffuse×{lobe.diffuse_scale:.2f} gain {lobe.gain:.3f}"
        print(f"{run}: diffuse-only {base}; gains {per_alpha}; kept: {kept}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
