"""The ground-truth capture simulator: sample sets of procedural (or given) height fields.

No CUReT images are available offline, so later stages are measured on
these captures: a height field + albedo rendered by Mitsuba with its
material's BSDF under a list of settings, with cast shadows, highlights and
interreflection, written as a sample set (:mod:`mitsuba_btf.io.samples`) plus
the ground truth the images came from::

    OUT/samples.json, OUT/cKKK.exr (or sNNNN.exr), OUT/previews/*.png
    OUT/truth/height.exr    heights, pixel-spacing units
    OUT/truth/albedo.exr    linear RGB
    OUT/truth/normals.exr   x, y, z in the material frame
    OUT/contact_sheet.png   (with preview=True) ~12 settings at a glance
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..directions import curet_conditions
from ..errors import InputError
from ..execution import Executor, progress_bar
from ..io.atomic import atomic_folder
from ..io.images import read_image, tonemap, write_image, write_png
from ..materials import Material, generate, material_bsdf
from ..surface import load_albedo, load_height, normals_from_height
from .renderer import HeightFieldRenderer


def _condition_names(settings: np.ndarray) -> list[str]:
    """``cKKK.exr`` when the settings are exactly CUReT conditions, else ``sNNNN.exr``."""
    table = curet_conditions()
    names = []
    for i, c in enumerate(settings):
        d = np.abs(table - c).max(axis=1)
        k = int(np.argmin(d))
        names.append(f"c{k + 1:03d}.exr" if d[k] < 1e-6 else None)
    if all(names) and len(set(names)) == len(names):
        return names
    return [f"s{i:04d}.exr" for i in range(len(settings))]


def contact_sheet(images: list, labels: list[str], cols: int = 4, exposure: float | None = None) -> np.ndarray:
    """Tile linear images into one 8-bit sRGB sheet with a text label under each."""
    from PIL import Image, ImageDraw
    ims = [np.asarray(i, dtype=np.float32) for i in images]
    ims = [np.repeat(i[..., None], 3, 2) if i.ndim == 2 else i for i in ims]
    if exposure is None:
        p = float(np.percentile(np.concatenate([i.ravel() for i in ims]), 99.0))
        exposure = 0.9 / p if p > 0 else 1.0
    h, w = ims[0].shape[:2]
    lab = 14
    rows = (len(ims) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * (w + 4) + 4, rows * (h + lab + 4) + 4), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for k, (im, text) in enumerate(zip(ims, labels)):
        r, c = divmod(k, cols)
        x, y = 4 + c * (w + 4), 4 + r * (h + lab + 4)
        sheet.paste(Image.fromarray(tonemap(im, exposure)), (x, y))
        draw.text((x + 2, y + h + 1), text, fill=(230, 230, 230))
    return np.asarray(sheet)


def setting_label(c) -> str:
    return f"v({c[0]:.0f},{c[1]:.0f}) l({c[2]:.0f},{c[3]:.0f})"


def pick_spread(settings: np.ndarray, n: int = 12) -> list[int]:
    """Indices of ``n`` settings spread over the set (farthest-point order by Eq. 6 distance)."""
    from ..directions import setting_distance
    n = min(n, len(settings))
    chosen = [int(np.argmin(settings[:, 0] + settings[:, 2]))]
    d = setting_distance(settings, settings[chosen[0]])
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, setting_distance(settings, settings[k]))
    return chosen


@dataclass(frozen=True)
class RenderJob:
    """The task factory of a capture (:meth:`mitsuba_btf.execution.Executor.map`).

    Called once per worker process: builds the :class:`HeightFieldRenderer` of
    the material and returns the function that renders setting ``i`` of
    ``settings`` with the seed ``seed * 100003 + i`` (so an image depends on
    its index only, wherever it is rendered).
    """

    material: Material
    settings: np.ndarray
    spp: int
    max_depth: int
    seed: int
    plane: str = "surface"
    channels: str = "rgb"

    def __call__(self):
        m = self.material
        r = HeightFieldRenderer(m.height, m.albedo, m.bsdf, m.albedo_key, spp=self.spp, max_depth=self.max_depth,
                                max_theta_deg=float(self.settings[:, [0, 2]].max()),
                                view_plane=self.plane == "view")
        return lambda i: r.render(self.settings[i], plane=self.plane, channels=self.channels,
                                  seed=self.seed * 100003 + int(i))


def material_with(name: str, height, albedo=None, seed: int = 0) -> Material:
    """Built-in material ``name``'s BSDF on a given height field and albedo.

    Parameters
    ----------
    name : str
        A built-in material (:data:`mitsuba_btf.materials.MATERIALS`): its BSDF.
    height : ndarray ``(H, W)`` or path-like
        Heights, pixel units.
    albedo : ndarray ``(H, W[, 3])`` or path-like, optional
        Linear albedo; default the generator's mean albedo (of ``seed``) everywhere.
    """
    bsdf, key = material_bsdf(name)
    h = load_height(height)
    if albedo is None:
        albedo = generate(name, 8, seed).albedo.mean(axis=(0, 1))[None, None, :] * np.ones(h.shape + (1,))
    a = load_albedo(albedo, h.shape)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    return Material(name, h, a, bsdf, key, {"given_height": True})


def capture(material, out, settings, size: int = 256, seed: int = 0, rectified: bool = True,
            spp: int = 32, preview: bool = False, overwrite: bool = False, progress: bool = True,
            max_depth: int = 3, half: bool = False, workers: int = 1, scheduler: str | None = None) -> Path:
    """Render a ground-truth sample set of a material (see the module doc for the layout).

    Parameters
    ----------
    material : str or Material
        A built-in material name (its generator makes the height and albedo)
        or a :class:`~mitsuba_btf.materials.Material` (e.g. :func:`material_with`:
        a built-in BSDF on a given height field).
    out : path-like
        New folder; written atomically (temp folder, then rename).
    settings : ndarray ``(N, 4)``
        Degrees.
    size : int
        Patch side in pixels for generated materials.
    rectified : bool
        Surface-plane images (True) or view-plane, foreshortened ones.
    workers, scheduler
        Where the images are rendered (:class:`~mitsuba_btf.execution.Executor`):
        local processes, or a Dask scheduler's workers; this process writes them.
    """
    out = Path(out)
    settings = np.atleast_2d(np.asarray(settings, dtype=np.float64))
    if int(size) < 8 and not isinstance(material, Material):
        raise InputError(None, f"must be >= 8 pixels, got {size}", param="size")
    if int(spp) < 1:
        raise InputError(None, f"must be >= 1, got {spp}", param="spp")
    if int(seed) < 0:
        raise InputError(None, f"must be >= 0, got {seed}", param="seed")
    if out.exists() and not overwrite:
        raise InputError(out, "already exists (replace it with {overwrite})", fixes={"overwrite": True})
    mat = material if isinstance(material, Material) else generate(material, size, seed)
    plane = "surface" if rectified else "view"
    job = RenderJob(mat, settings, int(spp), int(max_depth), int(seed), plane)
    names = _condition_names(settings)
    with Executor(workers, scheduler) as ex, atomic_folder(out) as tmp:
        (tmp / "truth").mkdir()
        (tmp / "previews").mkdir()
        write_image(tmp / "truth" / "height.exr", mat.height)
        write_image(tmp / "truth" / "albedo.exr", mat.albedo)
        write_image(tmp / "truth" / "normals.exr", normals_from_height(mat.height))
        keep = set(pick_spread(settings)) if preview else set()
        sheet, early = {}, {}
        exposure = None
        with progress_bar(progress, len(settings), f"capture {mat.name}") as advance:
            for i, img in ex.map(job, range(len(settings)), first=0):
                write_image(tmp / names[i], img, half=half)
                if exposure is None and i != 0:
                    early[i] = img  # previews share image 0's exposure, whatever order the images come in
                else:
                    if exposure is None:
                        p = float(np.percentile(img, 99.0))
                        exposure = 0.9 / p if p > 0 else 1.0
                    for k, im in [*early.items(), (i, img)]:
                        write_png(tmp / "previews" / (names[k][:-4] + ".png"), im, exposure)
                    early.clear()
                if i in keep:
                    sheet[i] = img
                advance()
        entries = [{"file": names[i], "view": [round(float(c[0]), 6), round(float(c[1]), 6)],
                    "light": [round(float(c[2]), 6), round(float(c[3]), 6)]} for i, c in enumerate(settings)]
        meta = {"version": 1, "angles": "degrees", "rectified": bool(rectified), "encoding": "linear",
                "images": entries, "material": mat.name,
                "capture": {"simulator": "mitsuba_btf.render.capture", "size": int(mat.height.shape[0]),
                            "seed": int(seed), "spp": int(spp), "max_depth": int(max_depth),
                            "bsdf": {k: v for k, v in mat.bsdf.items()}, "albedo_key": mat.albedo_key,
                            "radiometry": "radiance under a unit-irradiance directional light"}}
        (tmp / "samples.json").write_text(json.dumps(meta, indent=1))
        if preview:
            order = sorted(sheet)
            write_png(tmp / "contact_sheet.png",
                      contact_sheet([sheet[i] for i in order], [setting_label(settings[i]) for i in order]))
    return out


def load_truth(folder) -> dict:
    """Read ``truth/`` of a capture: ``height``, ``albedo``, ``normals`` arrays."""
    t = Path(folder) / "truth"
    return {k: read_image(t / f"{k}.exr") for k in ("height", "albedo", "normals")}


def _capture_sha1(mat: Material, seed: int, spp: int, max_depth: int, channels: str) -> str:
    """Checksum of everything a captured BTF's images depend on besides their settings."""
    h = hashlib.sha1()
    for a in (mat.height, mat.albedo):
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    h.update(json.dumps([mat.bsdf, mat.albedo_key, int(seed), int(spp), int(max_depth), channels],
                        sort_keys=True, default=str).encode())
    return h.hexdigest()


def capture_btf(material, out, settings, size: int = 64, seed: int = 0, spp: int = 16,
                height: np.ndarray | None = None, albedo: np.ndarray | None = None, channels: str = "rgb",
                pixel_type: str = "half", progress: bool = False, resume: bool = False, max_depth: int = 3,
                workers: int = 1, scheduler: str | None = None):
    """Render a ground-truth BTF file straight from the capture simulator.

    The rendered images of a material (or a given height field with a named
    material's BSDF) under ``settings`` are the BTF: what a perfect synthesis
    would produce.  Used to test the ``btf`` plugin and as the reference of
    later stages.  Resumable like any BTF write; rendered where ``workers`` and
    ``scheduler`` say (:class:`~mitsuba_btf.execution.Executor`), written here.
    """
    from ..io.btf import BTF
    settings = np.atleast_2d(np.asarray(settings, dtype=np.float64))
    if isinstance(material, Material):
        mat = material
    elif height is not None:
        bsdf, key = material_bsdf(material)
        a = np.ones(np.shape(height) + (3,), np.float32) * 0.5 if albedo is None else np.asarray(albedo, np.float32)
        mat = Material(material, np.asarray(height, np.float32), a, bsdf, key, {"given_height": True})
    else:
        mat = generate(material, size, seed)
    H, W = mat.height.shape
    shape = (H, W, 3 if channels == "rgb" else 1)
    meta = {"material": mat.name, "source": "capture simulator (ground truth)", "seed": int(seed),
            "spp": int(spp), "isotropic": False,
            "capture_sha1": _capture_sha1(mat, seed, spp, max_depth, channels)}
    with Executor(workers, scheduler) as ex:
        btf = BTF.create(out, settings, shape, meta, pixel_type=pixel_type, resume=resume,
                         must_match=("capture_sha1",))
        todo = btf.missing()
        job = RenderJob(mat, settings, int(spp), int(max_depth), int(seed), channels=channels)
        with progress_bar(progress, len(settings), f"btf {mat.name}", len(settings) - len(todo)) as advance:
            for i, img in ex.map(job, todo):
                btf.write(i, img)
                advance()
    return btf
