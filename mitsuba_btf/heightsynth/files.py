"""File output of the height synthesis: the coordinate map as an EXR."""

from __future__ import annotations

import numpy as np

__all__ = ["write_coords"]


def write_coords(path, coords: np.ndarray) -> None:
    """Write a coordinate map ``(h, w, 2)`` as an EXR with channels (row, col, 0), float32 pixels."""
    from ..io.images import write_image
    c = np.asarray(coords, dtype=np.float32)
    write_image(path, np.stack([c[..., 0], c[..., 1], np.zeros_like(c[..., 0])], -1))
