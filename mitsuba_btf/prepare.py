"""Sample-set preparation: a folder in any supported layout in, a rectified set cropped to the material out.

The ``samples`` stage of ``mitsuba-btf run`` (:mod:`mitsuba_btf.pipeline`):
:func:`import_any` reads a ``samples.json`` folder, a CUReT folder or a
light-list photo set; :func:`surface_plane_images` puts every image on one
surface-plane grid; :func:`auto_crop` finds the largest square all of them
cover; :func:`write_cropped` writes it as a rectified sample set.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .errors import InputError
from .io.samples import (SAMPLES_JSON, detect_layout, import_curet, import_light_list, load_sample_set,
                         write_sample_set)


def import_any(src: Path, work: Path):
    """Load a sample set from a folder in any supported layout (importing into ``work``)."""
    if src is None or not Path(src).is_dir():
        raise InputError(src, "sample folder not found")
    src = Path(src)
    if (src / SAMPLES_JSON).is_file():
        return load_sample_set(src)
    layout = detect_layout(src)
    if layout == "curet":
        return load_sample_set(import_curet(src, work), check_images=False)  # the importer read them all
    if layout == "lights":
        return load_sample_set(import_light_list(src, out=work), check_images=False)
    raise InputError(src, "no samples.json, CUReT images (NN-kkk.bmp) or light-list photos (NAME.NN.png)")


def surface_plane_images(s) -> tuple[list, np.ndarray]:
    """All images of a set on one surface-plane grid and the pixels all of them (and the mask) cover.

    Rectified sets pass through; view-plane sets (e.g. CUReT) are back-projected
    with their view angles and registered (:func:`mitsuba_btf.recovery.rectify_and_register`).
    """
    if s.rectified:
        m = s.mask()
        imgs = [s.image(i) for i in range(len(s))]
        return imgs, (np.ones(imgs[0].shape[:2], bool) if m is None else m)
    from .recovery import rectify_and_register
    reg = rectify_and_register(s, list(range(len(s))))
    order = np.argsort(reg.indices)
    return [reg.images[k] for k in order], reg.valid


def auto_crop(valid: np.ndarray, max_side: int = 256) -> tuple:
    """The largest square, centred on the covered region, inside ``valid``: ``x, y, w, h``."""
    H, W = valid.shape
    ys, xs = np.nonzero(valid)
    if len(ys) == 0:
        raise InputError(None, "no pixel is covered by every image and the mask")
    cy, cx = int(np.median(ys)), int(np.median(xs))
    best = 0
    for side in range(16, min(H, W, max_side) + 1, 4):
        y0, x0 = cy - side // 2, cx - side // 2
        if y0 < 0 or x0 < 0 or y0 + side > H or x0 + side > W or not valid[y0:y0 + side, x0:x0 + side].all():
            break
        best = side
    if best == 0:
        raise InputError(None, "the material region is smaller than 16x16 pixels; pass {crop}",
                         fixes={"crop": "X,Y,W,H"})
    return (cx - best // 2, cy - best // 2, best, best)


def write_cropped(s, images: list, box, dst: Path) -> None:
    """Write surface-plane ``images`` of set ``s`` cropped to ``box = x, y, w, h`` (pixels) as a rectified set."""
    x, y, w, h = (int(v) for v in box)
    H, W = images[0].shape[:2]
    if w < 16 or h < 16 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(s.root / SAMPLES_JSON, f"crop {list(box)} outside the {W}x{H} images or smaller than 16 px")
    if dst.exists():
        shutil.rmtree(dst)
    write_sample_set(dst, [im[y:y + h, x:x + w] for im in images], s.settings, rectified=True, material=s.material,
                     extra={"cropped_from": str(s.root), "crop": [x, y, w, h]})

