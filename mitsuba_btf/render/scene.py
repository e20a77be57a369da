"""Rendering of XML scenes to EXR and PNG (``mitsuba-btf render``, the pipeline's scenes stage)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.images import write_image, write_png

__all__ = ["render_scene", "denoise_image"]


def render_scene(scene_path, out, spp: int | None = None, defines: dict | None = None, passes: int = 8,
                 progress: bool = True, denoise: bool = False):
    """Render an XML scene to EXR + tone-mapped PNG, in passes so progress can be shown.

    With ``denoise`` the PNG (what people look at) is denoised by Intel Open
    Image Denoise, guided by the scene's shading normals; the EXR stays the
    raw Monte Carlo estimate (measurements use it).
    """
    import mitsuba as mi
    from ..io.atomic import check_output
    scene_path = Path(scene_path)
    check_output(out, overwrite=True)  # before the (long) scene load
    if not scene_path.is_file():
        raise InputError(scene_path, "is a folder, not a scene file" if scene_path.is_dir() else "scene file not found")
    try:
        scene = mi.load_file(str(scene_path), **(defines or {}))
    except Exception as e:  # Mitsuba reports parse/plugin errors as RuntimeError
        # The last line says what is wrong; where it is a "- detail" item (Mitsuba's
        # "[parser.cpp:N] Found unused parameters:\n  - $x=3"), the line above says of what.
        lines = [re.sub(r"^\[[\w.]+:\d+\]\s*", "", ln).strip() for ln in str(e).strip().splitlines()]
        lines = [ln for ln in lines if ln]
        msg = lines[-1] if lines else type(e).__name__
        if msg.startswith("- ") and len(lines) > 1:
            msg = f"{lines[-2]} {msg[2:]}"
        raise InputError(scene_path, msg) from None
    sensor = scene.sensors()[0]
    total = spp or sensor.sampler().sample_count()
    passes = max(1, min(passes, total))
    per = [total // passes + (1 if k < total % passes else 0) for k in range(passes)]
    acc = None
    it = range(passes)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"render {scene_path.name}", unit="pass")
    for k in it:
        img = np.array(mi.render(scene, spp=per[k], seed=k), dtype=np.float64)
        acc = img * per[k] if acc is None else acc + img * per[k]
    img = (acc / total).astype(np.float32)
    out = Path(out)
    write_image(out, img[..., :3] if img.ndim == 3 and img.shape[2] > 3 else img)
    shown = img[..., :3] if img.ndim == 3 else img
    if denoise and shown.ndim == 3:
        shown = denoise_image(shown)
    write_png(out.with_suffix(".png"), shown)
    return img


def denoise_image(img: np.ndarray) -> np.ndarray:
    """``img`` (linear RGB ``(H, W, 3)``) denoised by Intel Open Image Denoise (HDR, colour only).

    OIDN's auxiliary inputs need an albedo image, which a Python BSDF such as
    ``btf`` does not report to Mitsuba's ``aov`` integrator, so only the
    colour guides it.
    """
    import pyoidn
    out = pyoidn.denoise(np.ascontiguousarray(np.maximum(img, 0), np.float32), hdr=True)
    return np.asarray(out, dtype=np.float32)
