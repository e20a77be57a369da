"""Lists of settings: named sets (CUReT, grids) and settings files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..directions import curet_conditions, parse_grid, regular_grid
from ..errors import InputError


def read_settings_file(path) -> np.ndarray:
    """Read settings ``(N, 4)`` in degrees from a file.

    Accepted: a text/CSV file with four numbers per line
    (``view_theta view_phi light_theta light_phi``, degrees; a header line and
    ``#`` comments are skipped), a JSON list of ``{"view": [θ, φ], "light": [θ, φ]}``
    or of 4-lists, or a ``samples.json`` (its images' settings).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "settings file not found")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputError(path, "not a text settings file") from None
    rows = []
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(path, f"not valid JSON ({e})") from None
        if isinstance(data, dict):
            data = data.get("images", data.get("settings"))
        if not isinstance(data, list):
            raise InputError(path, "expected a list of settings")
        for i, e in enumerate(data):
            try:
                rows.append(list(e["view"]) + list(e["light"]) if isinstance(e, dict) else list(e))
            except (KeyError, TypeError):
                raise InputError(path, f"entry {i}: expected {{'view': [θ, φ], 'light': [θ, φ]}} or 4 numbers") from None
    else:
        for ln, line in enumerate(text.splitlines(), 1):
            line = line.split("#")[0].strip()
            if not line:
                continue
            parts = line.replace(",", " ").split()
            try:
                vals = [float(x) for x in parts]
            except ValueError:
                if not rows:
                    continue  # header
                raise InputError(path, f"line {ln}: not numbers: {line!r}") from None
            if len(vals) == 5:
                vals = vals[1:]  # leading condition number
            rows.append(vals)
    bad = next((i for i, r in enumerate(rows) if len(r) != 4), None)
    if bad is not None or not rows:
        where = "" if bad is None else f"row {bad + 1}: "
        raise InputError(path, f"{where}expected rows of 4 angles (view θ, φ, light θ, φ) in degrees")
    try:
        a = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, "angles must be numbers") from None
    if not np.all(np.isfinite(a)):
        raise InputError(path, "NaN or infinite angle")
    if np.any((a[:, [0, 2]] < 0) | (a[:, [0, 2]] >= 90)):
        raise InputError(path, "polar angle out of range [0, 90) degrees")
    return a


def resolve_settings(spec: str) -> np.ndarray:
    """``curet`` | ``curet92`` | ``grid:NTxNP`` (or ``NTxNP``) | a settings file → ``(N, 4)`` degrees."""
    s = spec.strip()
    if s.lower() == "curet":
        return curet_conditions()
    if s.lower() == "curet92":
        return curet_conditions(kept92_only=True)
    g = s[5:] if s.lower().startswith("grid:") else s
    looks_like_file = Path(s).suffix[1:].isalpha() or "/" in s or os.sep in s
    if s.lower().startswith("grid:") or ("x" in g.lower() and not looks_like_file and not Path(s).exists()):
        try:
            return regular_grid(*parse_grid(g))
        except ValueError as e:
            raise InputError(None, str(e)) from None
    return read_settings_file(s)
