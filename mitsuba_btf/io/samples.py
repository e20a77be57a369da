"""Sample sets: a folder of images of one material plus ``samples.json``.

Format (version 1)::

    {"version": 1, "angles": "degrees",
     "rectified": true,
     "encoding": "linear",            # or "srgb" for 8/16-bit files (optional, default linear)
     "images": [{"file": "c002.exr", "view": [56.25, 0.0], "light": [78.75, 0.0]}, ...],
     "mask": "mask.png",              # optional
     "material": "pebbles"}           # optional, free text

``view``/``light`` are ``[theta, phi]`` in the material frame of
:mod:`mitsuba_btf.directions`.  ``rectified`` says the images are already
resampled onto the surface plane on one common pixel grid (texel (col, row) ↔
surface point); otherwise each image lies in its view's image plane (see
:mod:`mitsuba_btf.render`, "view plane").  ``file`` paths are relative to the
folder holding ``samples.json``.

Importers turn two common layouts into this format: :func:`import_curet`
(``sampleNN/NN-kkk.bmp`` + the CUReT condition table) and
:func:`import_light_list` (a fixed frontal camera and a text file of light
vectors, like the classic photometric-stereo sets).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..directions import curet_conditions, vector_to_angles
from ..errors import InputError
from .atomic import atomic_folder, publish
from .images import read_image

SAMPLES_JSON = "samples.json"


@dataclass
class SampleSet:
    """A loaded sample set.

    Attributes
    ----------
    root : Path
        Folder of ``samples.json``.
    files : list of Path
        Image files, absolute.
    settings : ndarray, shape ``(N, 4)``
        ``[view θ, view φ, light θ, light φ]`` per image, degrees.
    rectified : bool
    encoding : str
        ``"linear"`` or ``"srgb"``.
    mask_file : Path or None
    material : str or None
    """

    root: Path
    files: list
    settings: np.ndarray
    rectified: bool = True
    encoding: str = "linear"
    mask_file: Path | None = None
    material: str | None = None
    meta: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.files)

    def image(self, i: int) -> np.ndarray:
        """Image ``i`` as linear float32 (cached)."""
        if i not in self._cache:
            self._cache[i] = read_image(self.files[i], srgb=self.encoding == "srgb")
        return self._cache[i]

    def images(self, indices=None) -> list:
        idx = range(len(self)) if indices is None else indices
        return [self.image(i) for i in idx]

    def mask(self) -> np.ndarray | None:
        """Boolean mask ``(H, W)`` (True = material), or None."""
        if self.mask_file is None:
            return None
        if "mask" not in self._cache:  # kept, so a set sent to a cluster's workers carries it
            m = read_image(self.mask_file)
            self._cache["mask"] = (m if m.ndim == 2 else m.max(axis=2)) > 0.5
        return self._cache["mask"].copy()

    def require(self, n: int, what: str) -> None:
        """Raise :class:`InputError` unless the set has at least ``n`` images."""
        if len(self) < n:
            raise InputError(self.root / SAMPLES_JSON, f"{what} needs at least {n} images, the set has {len(self)}")


def _angle_pair(path, i, entry, key):
    v = entry.get(key)
    if v is None:
        raise InputError(path, f"images[{i}]: missing {key!r} angles")
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise InputError(path, f"images[{i}].{key}: expected [theta, phi], got {v!r}")
    try:
        t, p = float(v[0]), float(v[1])
    except (TypeError, ValueError):
        raise InputError(path, f"images[{i}].{key}: angles must be numbers, got {v!r}") from None
    if not (math.isfinite(t) and math.isfinite(p)):
        raise InputError(path, f"images[{i}].{key}: angle is NaN or infinite")
    if not (0.0 <= t < 90.0):
        raise InputError(path, f"images[{i}].{key}: polar angle {t} out of range [0, 90) degrees")
    if not (-360.0 <= p <= 360.0):
        raise InputError(path, f"images[{i}].{key}: azimuth {p} out of range [-360, 360] degrees")
    return t, p


def _looks_like_radians(settings: np.ndarray) -> bool:
    # Degrees declared but every angle within radian ranges, and some azimuth or
    # polar angle is non-integer-ish and non-trivial: a table written in radians.
    if len(settings) < 2:
        return False
    thetas = settings[:, [0, 2]]
    phis = settings[:, [1, 3]]
    return bool(thetas.max() <= math.pi / 2 + 1e-6 and np.abs(phis).max() <= 2 * math.pi + 1e-6
                and (thetas.max() > 0.05 or np.abs(phis).max() > 0.05))


#: File names of the folders :func:`detect_layout` recognizes.
CURET_NAME = re.compile(r"^(\d+)-(\d{3})\.(bmp|png|tif|tiff|exr)$", re.IGNORECASE)
#: The image formats a light-list photo set may use (8/16-bit LDR through imageio, or EXR).
LIGHT_LIST_SUFFIXES = "png|tga|tif|tiff|bmp|exr|jpg|jpeg"
LIGHT_LIST_NAME = re.compile(rf"^(.+)\.(\d+)\.({LIGHT_LIST_SUFFIXES})$", re.IGNORECASE)
LIGHT_LIST_MASK = re.compile(rf"^.+\.mask\.({LIGHT_LIST_SUFFIXES})$", re.IGNORECASE)


def detect_layout(folder) -> str | None:
    """``"curet"`` (``NN-kkk.bmp`` images), ``"lights"`` (``NAME.NN.png`` photos) or None for a folder."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    names = [p.name for p in folder.iterdir()]
    if any(CURET_NAME.match(n) for n in names):
        return "curet"
    if any(LIGHT_LIST_NAME.match(n) for n in names):
        return "lights"
    return None


def load_sample_set(folder, check_images: bool = True) -> SampleSet:
    """Read and validate a sample set folder.

    Parameters
    ----------
    folder : path-like
        Folder containing ``samples.json`` (or the path of the JSON file itself).
    check_images : bool
        Open every image to check it is readable and, for rectified sets, that
        all share one size.  Pixels are kept in the set's cache.

    Raises
    ------
    InputError
        One line naming the file and the problem (see module doc).
    """
    folder = Path(folder)
    jpath = folder if folder.suffix == ".json" else folder / SAMPLES_JSON
    root = jpath.parent
    if not root.is_dir():
        raise InputError(root, "sample set folder not found")
    if not jpath.is_file():
        layout = detect_layout(root)
        hint = ("" if layout is None else
                f"; it holds {'CUReT images' if layout == 'curet' else 'light-list photos'}: describe them with "
                f"`mitsuba-btf import {layout} {root} --out FOLDER`, then give FOLDER (`mitsuba-btf run` imports "
                f"them itself)")
        raise InputError(jpath, "missing samples.json" + hint)
    try:
        meta = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(jpath, f"not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise InputError(jpath, "expected a JSON object")
    if meta.get("version", 1) != 1:
        raise InputError(jpath, f"unsupported version {meta.get('version')!r} (this reader knows 1)")
    units = meta.get("angles", "degrees")
    if units not in ("degrees", "radians"):
        raise InputError(jpath, f"'angles' must be 'degrees' or 'radians', got {units!r}")
    enc = meta.get("encoding", "linear")
    if enc not in ("linear", "srgb"):
        raise InputError(jpath, f"'encoding' must be 'linear' or 'srgb', got {enc!r}")
    entries = meta.get("images")
    if not isinstance(entries, list) or not entries:
        raise InputError(jpath, "no images listed")
    files, settings = [], []
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "file" not in e:
            raise InputError(jpath, f"images[{i}]: expected an object with 'file', 'view', 'light'")
        f = root / e["file"]
        if not f.is_file():
            raise InputError(f, f"listed in {jpath.name} as images[{i}] but missing")
        if units == "radians":
            e = dict(e, view=[math.degrees(float(x)) for x in e.get("view", [])] or None,
                     light=[math.degrees(float(x)) for x in e.get("light", [])] or None)
        vt, vp = _angle_pair(jpath, i, e, "view")
        lt, lp = _angle_pair(jpath, i, e, "light")
        files.append(f)
        settings.append([vt, vp, lt, lp])
    settings = np.array(settings, dtype=np.float64)
    if units == "degrees" and _looks_like_radians(settings):
        raise InputError(jpath, "angles look like radians (all within [0, pi/2] x [-2pi, 2pi]) but 'angles' says degrees")
    key = np.round(np.column_stack([settings[:, 0], np.mod(settings[:, 1], 360), settings[:, 2],
                                    np.mod(settings[:, 3], 360)]), 4)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dup = sorted(int(first[j]) for j in np.nonzero(counts > 1)[0])[0]
        others = [i for i in range(len(key)) if np.all(key[i] == key[dup])]
        raise InputError(jpath, f"duplicate settings: images {others} share view {settings[dup, :2].tolist()} light {settings[dup, 2:].tolist()}")
    mask_file = None
    if meta.get("mask"):
        mask_file = root / meta["mask"]
        if not mask_file.is_file():
            raise InputError(mask_file, "mask listed in samples.json but missing")
    s = SampleSet(root=root, files=files, settings=settings, rectified=bool(meta.get("rectified", True)),
                  encoding=enc, mask_file=mask_file, material=meta.get("material"), meta=meta)
    if check_images:
        shape = None
        for i, f in enumerate(files):
            a = s.image(i)
            if s.rectified:
                if shape is None:
                    shape = a.shape[:2]
                elif a.shape[:2] != shape:
                    raise InputError(f, f"size {a.shape[1]}x{a.shape[0]} differs from {shape[1]}x{shape[0]} of {files[0].name} in a rectified set")
        if mask_file is not None:
            m = s.mask()
            if not m.any():
                raise InputError(mask_file, "mask is empty (no pixel marks material)")
            if shape is not None and m.shape != shape:
                raise InputError(mask_file, f"mask size {m.shape[1]}x{m.shape[0]} differs from the images' {shape[1]}x{shape[0]}")
    return s


def write_sample_set(folder, images: list, settings, rectified: bool = True, names=None,
                     mask=None, material: str | None = None, extra: dict | None = None,
                     half: bool = False, overwrite: bool = False) -> Path:
    """Write images and ``samples.json`` as a new folder, atomically.

    Everything is written into a temporary sibling folder that is renamed into
    place at the end, so an interrupted write leaves nothing half-written.

    Parameters
    ----------
    images : list of ndarray
        Linear float images.
    settings : array_like, shape ``(N, 4)``
        Degrees.
    names : list of str, optional
        File names (default ``s000.exr``, ...).
    mask : ndarray of bool, optional
    """
    from .images import write_image, write_png
    folder = Path(folder)
    settings = np.asarray(settings, dtype=np.float64)
    if len(images) != len(settings):
        raise ValueError("one setting per image required")
    if folder.exists() and not overwrite:
        raise InputError(folder, "already exists (pass {overwrite} to replace it)", fixes={"overwrite": True})
    with atomic_folder(folder) as tmp:
        entries = []
        for i, (img, c) in enumerate(zip(images, settings)):
            name = names[i] if names else f"s{i:03d}.exr"
            write_image(tmp / name, img, half=half)
            entries.append({"file": name, "view": [round(float(c[0]), 6), round(float(c[1]), 6)],
                            "light": [round(float(c[2]), 6), round(float(c[3]), 6)]})
        meta = {"version": 1, "angles": "degrees", "rectified": bool(rectified), "encoding": "linear",
                "images": entries}
        if mask is not None:
            write_png(tmp / "mask.png", np.asarray(mask, dtype=np.float32), linear=False)
            meta["mask"] = "mask.png"
        if material:
            meta["material"] = material
        if extra:
            meta.update(extra)
        (tmp / SAMPLES_JSON).write_text(json.dumps(meta, indent=1))
    return folder


def _rel(path, out: Path) -> str:
    """``path`` relative to ``out``, through symlinks as the filesystem will follow them."""
    return os.path.relpath(Path(path).resolve(), out.resolve())


def _publish_checked(out: Path, meta: dict, source: Path) -> Path:
    """Write ``out/samples.json`` only once the set it describes loads with every image.

    The JSON is checked under a temporary name, so a broken image leaves
    neither a new set that names it nor a changed earlier one; folders
    created here for it are removed again if they stayed empty.  Errors name
    the image, or ``source`` (the imported folder), never the temporary file.
    """
    top = None  # the outermost folder this call creates
    if not out.exists():
        top = out
        while not top.parent.exists():
            top = top.parent
    out.mkdir(parents=True, exist_ok=True)
    # Checked under this name, then renamed into place: the check file is the write.
    tmp = out / ("." + SAMPLES_JSON + ".check.json")
    tmp.write_text(json.dumps(meta, indent=1))
    try:
        load_sample_set(tmp)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if top is not None:
            for d in [out, *out.parents]:
                if d.exists() and not any(d.iterdir()):
                    d.rmdir()
                if d == top:
                    break
        if isinstance(e, InputError):
            where = source if e.path == str(tmp) else os.path.normpath(e.path) if e.path else None
            raise InputError(where, e.problem.replace(f" in {tmp.name}", "")) from None
        raise
    publish(tmp, out / SAMPLES_JSON)
    return out


def _check_import_out(out) -> None:
    """An importer's ``out`` (a folder for samples.json) refused before the images are read."""
    if out is not None:
        from .atomic import check_output
        check_output(out, overwrite=True, folder=True)


def import_curet(folder, out=None) -> Path:
    """Describe a CUReT material folder (``sampleNN/NN-kkk.bmp``) as a sample set.

    The view/light angles come from the shipped CUReT condition table
    (:func:`mitsuba_btf.directions.curet_conditions`).  CUReT images are camera
    images (not rectified) and 8-bit, taken as sRGB-encoded.

    Parameters
    ----------
    folder : path-like
        The ``sampleNN`` folder.
    out : path-like, optional
        Where to write ``samples.json`` (default: into ``folder``); image paths
        are written relative to it.

    Raises
    ------
    InputError
        For a missing folder, no or misnamed images, or an image that cannot
        be read; then nothing is written (an earlier ``samples.json`` stays).
    """
    folder = Path(folder)
    _check_import_out(out)
    if not folder.is_dir():
        raise InputError(folder, "CUReT folder not found")
    table = curet_conditions()
    found = []
    for f in sorted(folder.iterdir()):
        m = CURET_NAME.match(f.name)
        if m:
            k = int(m.group(2))
            if not 1 <= k <= 205:
                raise InputError(f, f"condition number {k} outside CUReT's 1-205")
            found.append((k, f))
    if not found:
        raise InputError(folder, "no CUReT images named NN-kkk.bmp")
    out = Path(out) if out else folder
    entries = []
    for k, f in found:
        c = table[k - 1]
        entries.append({"file": _rel(f, out), "view": [float(c[0]), float(c[1])],
                        "light": [float(c[2]), float(c[3])], "curet_condition": k})
    meta = {"version": 1, "angles": "degrees", "rectified": False, "encoding": "srgb",
            "images": entries, "material": folder.name,
            "source": "CUReT (Dana et al., ACM TOG 1999)"}
    return _publish_checked(out, meta, folder)


def read_light_list(path) -> np.ndarray:
    """Read a light list: a count, then one ``x y z`` light vector per line → ``(N, 3)``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "light list not found")
    try:
        rows = [l.split() for l in path.read_text().splitlines() if l.strip() and not l.lstrip().startswith("#")]
        if rows and len(rows[0]) == 1:
            n = int(rows[0][0])
            rows = rows[1:]
            if len(rows) != n:
                raise InputError(path, f"header says {n} lights, found {len(rows)}")
        L = np.array([[float(x) for x in r[:3]] for r in rows], dtype=np.float64)
    except ValueError as e:
        raise InputError(path, f"not a list of 'x y z' light vectors ({e})") from None
    if L.ndim != 2 or L.shape[1] != 3 or len(L) == 0:
        raise InputError(path, "no light vectors")
    if np.any(L[:, 2] <= 0):
        raise InputError(path, "light below the surface (z <= 0)")
    return L / np.linalg.norm(L, axis=1, keepdims=True)


def light_list_problems(folder, lights=None) -> list[InputError]:
    """Everything that keeps a light-list photo folder from importing, one :class:`InputError` each.

    Checks what :func:`import_light_list` needs: a readable light list (here
    or in the parent folder), photos named ``NAME.NN.EXT`` whose ``NN`` each
    name a light of the list once, every photo readable and of one size, and
    a mask (if any) of that size with material in it.  An empty list means
    the folder imports.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return [InputError(folder, "folder not found")]
    problems: list[InputError] = []
    if lights is None:
        lights = next((c for c in (folder / "lights.txt", folder.parent / "lights.txt") if c.is_file()), None)
    L = None
    if lights is None:
        problems.append(InputError(folder, "no lights.txt here or in the parent folder"))
    else:
        try:
            L = read_light_list(lights)
        except InputError as e:
            problems.append(e)
    photos, masks, seen = [], [], {}
    for f in sorted(folder.iterdir()):
        if LIGHT_LIST_MASK.match(f.name):
            masks.append(f)
        elif (m := LIGHT_LIST_NAME.match(f.name)):
            idx = int(m.group(2))
            if idx in seen:
                problems.append(InputError(f, f"light index {idx} is named twice (also {seen[idx].name})"))
                continue
            seen[idx] = f
            if L is not None and idx >= len(L):
                problems.append(InputError(f, f"index {idx} has no light in {lights} ({len(L)} lights)"))
            photos.append(f)
    if not photos:
        problems.append(InputError(folder, "no images named NAME.NN.EXT (NN: the light's index; EXT: png, tga, "
                                           "tif, bmp, jpg, exr)"))
    if len(masks) > 1:
        problems.append(InputError(folder, "more than one mask: " + ", ".join(m.name for m in masks)))
    shapes = {}
    for f in photos + masks[:1]:
        try:
            shapes[f] = read_image(f).shape[:2]
        except InputError as e:
            problems.append(e)
    sizes = [shapes[f] for f in photos if f in shapes]
    if sizes:
        first = sizes[0]
        for f in photos:
            if f in shapes and shapes[f] != first:
                problems.append(InputError(f, f"size {shapes[f][1]}x{shapes[f][0]} differs from the first photo's "
                                              f"{first[1]}x{first[0]}"))
        if masks and masks[0] in shapes:
            if shapes[masks[0]] != first:
                problems.append(InputError(masks[0], f"mask size {shapes[masks[0]][1]}x{shapes[masks[0]][0]} "
                                                     f"differs from the photos' {first[1]}x{first[0]}"))
            else:
                m = read_image(masks[0])
                if not np.any((m if m.ndim == 2 else m.max(axis=2)) > 0.5):
                    problems.append(InputError(masks[0], "mask is empty (no pixel marks material)"))
    return problems


def import_light_list(folder, lights=None, out=None, encoding: str = "linear") -> Path:
    """Describe a fixed-frontal-camera photo set with a light list as a sample set.

    Expects ``NAME.NN.EXT`` images (NN = the light's index in the list, from
    0; EXT any of PNG, TGA, TIFF, BMP, JPEG with 8 or 16 bits, or EXR) and
    optionally ``NAME.mask.EXT``.  The list may hold more lights than there
    are images: the images present name the lights they use, so a set with
    some photos held out or discarded imports as it is.  The light list is found as ``lights.txt`` in
    the folder or its parent unless given.  Light vectors are taken in the
    camera frame x = right, y = up, z = toward the camera, which is the
    material frame for a frontal camera (checked on the gray sphere of the
    classic set: fitted lights agree within ~3°).  The view is (0°, 0°) and
    the set is rectified (the image plane is the surface plane).  Pixel values
    are taken as linear by default: on the classic set's matte sphere they fit
    a Lambertian model far better so (photometric stereo 7° vs 18° mean
    error with sRGB decoding); pass ``encoding="srgb"`` for gamma-encoded photos.
    Every image is read before ``samples.json`` is written: a broken one
    raises :class:`~mitsuba_btf.errors.InputError` and nothing is written.
    """
    folder = Path(folder)
    _check_import_out(out)
    if not folder.is_dir():
        raise InputError(folder, "folder not found")
    if lights is None:
        for cand in (folder / "lights.txt", folder.parent / "lights.txt"):
            if cand.is_file():
                lights = cand
                break
        else:
            raise InputError(folder, "no lights.txt here or in the parent folder (pass {lights})",
                             fixes={"lights": "FILE"})
    L = read_light_list(lights)
    imgs, mask = [], None
    for f in sorted(folder.iterdir()):
        if LIGHT_LIST_MASK.match(f.name):
            mask = f
            continue
        m = LIGHT_LIST_NAME.match(f.name)
        if m:
            imgs.append((int(m.group(2)), f))
    if not imgs:
        raise InputError(folder, "no images named NAME.NN.EXT (NN: the light's index; EXT: png, tga, tif, bmp, jpg, exr)")
    if encoding not in ("linear", "srgb"):
        raise InputError(None, f"must be 'linear' or 'srgb', got {encoding!r}", param="encoding")
    seen: dict = {}
    for idx, f in imgs:
        if idx in seen:
            raise InputError(f, f"light index {idx} is named twice (also {seen[idx].name})")
        seen[idx] = f
    out = Path(out) if out else folder
    th, ph = vector_to_angles(L)
    entries = []
    for idx, f in sorted(imgs):
        if idx >= len(L):
            raise InputError(f, f"index {idx} has no light in {lights}")
        entries.append({"file": _rel(f, out), "view": [0.0, 0.0],
                        "light": [round(float(th[idx]), 6), round(float(ph[idx]), 6)]})
    meta = {"version": 1, "angles": "degrees", "rectified": True, "encoding": encoding,
            "images": entries, "material": folder.name, "lights_file": _rel(lights, out)}
    if mask is not None:
        meta["mask"] = _rel(mask, out)
    return _publish_checked(out, meta, folder)
