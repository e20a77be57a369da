"""Export a BTF's stored images as a compact atlas for the report's viewer.

The viewer blends stored images in the browser, so it needs every stored image
at a small size.  They are tone-mapped with **one common exposure** (so the
blend of two images is the image of a blend), encoded as 8-bit sRGB, and packed
row-major into one or more PNG sprite sheets.  ``viewer/btf-data.js`` holds the
settings table, the tile layout and the sheets as ``data:`` URIs: a page opened
from ``file://`` may read pixels of ``data:`` images but not of sibling files
(they would taint the canvas), and a classic ``<script src>`` loads from
``file://`` in every browser.  The PNG files are written beside it for
inspection.

Tile ``k`` of the atlas shows stored setting ``index[k]`` of the BTF; it lies
on sheet ``k // per_sheet`` at column ``(k % per_sheet) % cols`` and row
``(k % per_sheet) // cols``.
"""

from __future__ import annotations

import base64
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..directions import EQ8_BETA, EQ8_GAMMA, EQ8_M
from ..errors import InputError
from ..io.btf import BTF
from ..io.images import tonemap

__all__ = ["ViewerAtlas", "build_atlas", "tile_shape", "pack_sheets", "write_atlas"]

log = logging.getLogger(__name__)

DATA_JS = "btf-data.js"
DEFAULT_BUDGET_PX = 1 << 23  # all tiles together: 8 Mpx (e.g. 3600 tiles of 48 x 48)


@dataclass
class ViewerAtlas:
    """The stored images of a BTF, small and tone-mapped, packed into sprite sheets.

    Attributes
    ----------
    settings : ndarray ``(n, 4)``
        Settings of the exported tiles, degrees (view θ, φ, light θ, φ).
    index : ndarray ``(n,)`` of int
        BTF setting index of each tile.
    tile : tuple ``(h, w)``
        Size of one tile in pixels.
    cols, per_sheet : int
        Tiles per sheet row, tiles per sheet.
    sheets : list of ndarray ``(Hs, Ws, 3)`` uint8
        sRGB sprite sheets.
    exposure : float
        The common exposure applied before the sRGB encoding.
    source_shape : tuple
        ``(H, W, C)`` of the BTF's images.
    skipped : list of int
        Settings left out because their image is not written yet.
    meta : dict
        The BTF's metadata.
    """

    settings: np.ndarray
    index: np.ndarray
    tile: tuple[int, int]
    cols: int
    per_sheet: int
    sheets: list[np.ndarray]
    exposure: float
    source_shape: tuple
    skipped: list[int] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.index)

    def tile_origin(self, k: int) -> tuple[int, int, int]:
        """``(sheet, x, y)`` of the top-left pixel of tile ``k``."""
        s, r = divmod(int(k), self.per_sheet)
        return s, (r % self.cols) * self.tile[1], (r // self.cols) * self.tile[0]

    def tile_image(self, k: int) -> np.ndarray:
        """Tile ``k`` as uint8 sRGB ``(h, w, 3)``."""
        s, x, y = self.tile_origin(k)
        h, w = self.tile
        return self.sheets[s][y:y + h, x:x + w]


def tile_shape(shape_hw: tuple[int, int], n: int, max_px: int = 128,
               budget_px: int = DEFAULT_BUDGET_PX) -> tuple[int, int]:
    """Tile size: the image size scaled down to at most ``max_px`` a side and ``budget_px`` in all.

    Parameters
    ----------
    shape_hw : tuple
        ``(H, W)`` of the stored images.
    n : int
        Number of tiles.
    max_px : int
        Longest tile side.
    budget_px : int
        Pixels of all ``n`` tiles together.

    Returns
    -------
    tuple ``(h, w)``
        Never larger than ``shape_hw``, never smaller than 1.
    """
    h, w = int(shape_hw[0]), int(shape_hw[1])
    scale = min(1.0, max_px / max(h, w), math.sqrt(budget_px / max(1, n * h * w)))
    return max(1, round(h * scale)), max(1, round(w * scale))


def _as_rgb(img: np.ndarray) -> np.ndarray:
    """``(H, W, C)`` with C in {1, 3} → ``(H, W, 3)``."""
    if img.ndim == 2:
        img = img[..., None]
    return np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img[..., :3]


def _downscale(img: np.ndarray, tile: tuple[int, int]) -> np.ndarray:
    """Linear-light, anti-aliased resize of ``(H, W, 3)`` to ``tile``."""
    if img.shape[:2] == tuple(tile):
        return img
    from skimage.transform import resize
    return resize(img, tile + (img.shape[2],), order=1, anti_aliasing=True,
                  preserve_range=True).astype(np.float32)


def _load_tiles(btf: BTF, tile: tuple[int, int]) -> tuple[np.ndarray, list[int], list[int]]:
    """All written images of ``btf``, linear RGB at ``tile`` size: ``(tiles, index, skipped)``."""
    tiles, index, skipped = [], [], []
    for i in range(len(btf)):
        try:
            img = btf.image_at(i)
        except InputError:
            skipped.append(i)
            continue
        tiles.append(_downscale(_as_rgb(np.asarray(img, dtype=np.float32)), tile))
        index.append(i)
    if not tiles:
        return np.zeros((0,) + tile + (3,), np.float32), index, skipped
    return np.stack(tiles), index, skipped


def common_exposure(tiles: np.ndarray, percentile: float = 99.0, target: float = 0.9,
                    max_samples: int = 1 << 22) -> float:
    """One exposure for all tiles: maps their ``percentile`` to ``target`` (as :func:`tonemap`)."""
    a = tiles.reshape(-1)
    if a.size > max_samples:
        a = a[:: a.size // max_samples + 1]
    p = float(np.percentile(a, percentile)) if a.size else 0.0
    return target / p if p > 0 and np.isfinite(p) else 1.0


def pack_sheets(tiles: np.ndarray, max_sheet_px: int = 4096) -> tuple[list[np.ndarray], int, int]:
    """Pack uint8 tiles ``(n, h, w, 3)`` row-major into sheets of at most ``max_sheet_px`` a side.

    Returns
    -------
    sheets : list of ndarray
    cols : int
        Tiles per sheet row (about ``sqrt(n)`` for a small atlas).
    per_sheet : int
        Tiles per sheet.
    """
    n, h, w = tiles.shape[:3]
    cols = max(1, min(math.ceil(math.sqrt(max(n, 1))), max_sheet_px // w))
    rows = max(1, max_sheet_px // h)
    per_sheet = cols * rows
    sheets = []
    for start in range(0, max(n, 1), per_sheet):
        chunk = tiles[start:start + per_sheet]
        nrow = max(1, math.ceil(len(chunk) / cols))
        sheet = np.zeros((nrow * h, cols * w, 3), np.uint8)
        for r, t in enumerate(chunk):
            y, x = (r // cols) * h, (r % cols) * w
            sheet[y:y + h, x:x + w] = t
        sheets.append(sheet)
    return sheets, cols, per_sheet


def build_atlas(btf: BTF | str | Path, max_px: int = 128, budget_px: int = DEFAULT_BUDGET_PX,
                exposure: float | None = None, max_sheet_px: int = 4096) -> ViewerAtlas:
    """Read every written image of a BTF into a :class:`ViewerAtlas`.

    Parameters
    ----------
    btf : BTF or path-like
    max_px : int
        Longest tile side; larger images are downscaled (in linear light).
    budget_px : int
        Pixels of all tiles together; a BTF with many settings gets smaller tiles.
    exposure : float, optional
        Common exposure; default maps the 99th percentile of all tiles to 0.9.
    max_sheet_px : int
        Longest sheet side.

    Raises
    ------
    InputError
        The BTF cannot be opened or has no written image.
    """
    b = btf if isinstance(btf, BTF) else BTF.open(btf)
    h, w = b.shape[:2]
    tile = tile_shape((h, w), len(b), max_px, budget_px)
    tiles, index, skipped = _load_tiles(b, tile)
    if not index:
        raise InputError(b.path, "BTF has no written image to show")
    if skipped:
        log.warning("%s: %d of %d images not written yet; the viewer leaves them out",
                    b.path, len(skipped), len(b))
    exp = float(exposure) if exposure is not None else common_exposure(tiles)
    sheets, cols, per_sheet = pack_sheets(tonemap(tiles, exp), max_sheet_px)
    return ViewerAtlas(settings=b.settings[index].copy(), index=np.asarray(index, dtype=np.int64),
                       tile=tile, cols=cols, per_sheet=per_sheet, sheets=sheets, exposure=exp,
                       source_shape=tuple(b.shape), skipped=skipped, meta=dict(b.meta))


def _png_bytes(img: np.ndarray) -> bytes:
    import imageio.v3 as iio
    return iio.imwrite("<bytes>", img, extension=".png")


def viewer_data(atlas: ViewerAtlas, sheet_files: list[str], sheet_bytes: list[bytes],
                m: int = EQ8_M, beta: float = EQ8_BETA, gamma: float = EQ8_GAMMA) -> dict:
    """The object the page's script reads as ``window.BTF_VIEWER_DATA``."""
    return {
        "version": 1,
        "settings": atlas.settings.tolist(),
        "index": atlas.index.tolist(),
        "tile": {"w": atlas.tile[1], "h": atlas.tile[0]},
        "cols": atlas.cols,
        "perSheet": atlas.per_sheet,
        "sheets": [{"file": f, "width": int(s.shape[1]), "height": int(s.shape[0]),
                    "src": "data:image/png;base64," + base64.b64encode(b).decode("ascii")}
                   for f, s, b in zip(sheet_files, atlas.sheets, sheet_bytes)],
        "exposure": atlas.exposure,
        "m": int(m), "beta": float(beta), "gamma": float(gamma),
    }


def write_atlas(atlas: ViewerAtlas, folder: str | Path, m: int = EQ8_M, beta: float = EQ8_BETA,
                gamma: float = EQ8_GAMMA) -> dict:
    """Write the sheets (``atlas-000.png`` ...) and ``btf-data.js`` into ``folder``.

    Returns
    -------
    dict
        The viewer data written (see :func:`viewer_data`).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files, blobs = [], []
    for k, sheet in enumerate(atlas.sheets):
        name = f"atlas-{k:03d}.png"
        blob = _png_bytes(sheet)
        (folder / name).write_bytes(blob)
        files.append(name)
        blobs.append(blob)
    data = viewer_data(atlas, files, blobs, m, beta, gamma)
    text = "/* BTF viewer data, written by mitsuba_btf.report */\nwindow.BTF_VIEWER_DATA = " \
        + json.dumps(data, separators=(",", ":")) + ";\n"
    (folder / DATA_JS).write_text(text, encoding="utf-8")
    return data
