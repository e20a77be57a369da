#!/usr/bin/env python
"""Build time of the ``btf`` plugin's lookup tables (:mod:`mitsuba_btf.plugin.candidates`), M = 4, median of 3.

For a UBO-like 81 × 81 = 6561-setting BTF, CUReT's 205 settings and a 3 × 8 grid: the
exact tables the plugin builds by default beside the former approximate 4-D table (the M
settings nearest each cell's centre), built in the same run, and the candidates per query
(``k``: the most a cell holds; each query visits only its own cell's).

    .venv/bin/python scripts/bench_lookup.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from mitsuba_btf.directions import curet_conditions, regular_grid
from mitsuba_btf.plugin.candidates import build_neighbour_table


def ubo_like() -> np.ndarray:
    """Every view with every light of UBO2003's 81 directions (θ rings 0..75°)."""
    rings = [(0, 1), (15, 6), (30, 12), (45, 18), (60, 20), (75, 24)]
    d = np.array([(t, (p + 180) % 360 - 180) for t, k in rings for p in np.arange(k) * 360 / k])
    return np.array([[*v, *lt] for v in d for lt in d])


def main() -> int:
    cases = [("UBO-like 6561, product tables (default)", ubo_like(), {}),
             ("UBO-like 6561, former approximate 4-D table", ubo_like(), {"product": False, "exact": False}),
             ("CUReT 205, exact 4-D table (default)", curet_conditions(), {}),
             ("CUReT 205, former approximate 4-D table", curet_conditions(), {"exact": False}),
             ("3x8 grid, product tables (default)", regular_grid(3, 8), {}),
             ("3x8 grid, Eq. 7 exact 3-D table (isotropic)", regular_grid(3, 8), {"isotropic": True})]
    for name, settings, kw in cases:
        times = []
        for _ in range(3):
            t = time.perf_counter()
            table = build_neighbour_table(settings, 4, **kw)
            times.append(time.perf_counter() - t)
        print(f"{name}: build {statistics.median(times):.3f} s (median of 3), candidates per query {table.k}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
