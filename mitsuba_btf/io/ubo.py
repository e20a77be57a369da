"""Interchange with the Bonn BTF database (UBO2003 / ATRIUM zips; UBO2014 ``.btf`` optionally).

UBO2003/ATRIUM layout: a zip of 81 × 81 = 6561 JPEGs, one per (view, light)
pair of the 81 directions ``θ = 0, 15, 30, 45, 60, 75°`` with 1, 6, 12, 18,
20, 24 azimuths per ring (:func:`ubo_directions`), named by integer degrees::

    tv{θv:03}_pv{φv:03}/NNNNN tl{θl:03} pl{φl:03} tv{θv:03} pv{φv:03}.jpg

The azimuths are taken in this package's frame (φ from +x toward +y; image
rows run down, so +y is up in the image), and the JPEGs as sRGB-encoded.
Measured values are relative (the capture's exposure): importing stores them
linearised, unscaled, and says so in the metadata (``radiometry``).  Export
resamples any BTF to the 81 × 81 directions (Eq. 8 blend) and writes 8-bit
sRGB JPEGs with the same naming, so other BTF tools can open our BTFs.

UBO2014 ``.btf`` files are read through the ``btf-extractor`` package
(``pip install 'mitsuba-btf[ubo2014]'``).
"""

from __future__ import annotations

import io
import os
import re
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..directions import EQ8_GAMMA, EQ8_M
from ..errors import InputError
from ..execution import Executor, progress_bar
from .atomic import check_output, publish
from .btf import BTF
from .images import linear_to_srgb, srgb_to_linear

UBO_RINGS = ((0, 1), (15, 6), (30, 12), (45, 18), (60, 20), (75, 24))
_NAME = re.compile(r"tl(\d{1,3}) pl(\d{1,3}) tv(\d{1,3}) pv(\d{1,3})\.(jpe?g|png)$", re.IGNORECASE)


def ubo_directions() -> np.ndarray:
    """The 81 directions of UBO2003/ATRIUM as ``(81, 2)`` [θ, φ] in degrees (φ in [0, 360))."""
    return np.array([[t, k * 360.0 / n] for t, n in UBO_RINGS for k in range(n)], dtype=np.float64)


def ubo_name(index: int, setting) -> str:
    """The zip member name of one image (integer degrees, azimuths in [0, 360))."""
    tv, pv, tl, pl = (int(round(x)) % 360 if k % 2 else int(round(x)) for k, x in enumerate(setting))
    return f"tv{tv:03d}_pv{pv:03d}/{index:05d} tl{tl:03d} pl{pl:03d} tv{tv:03d} pv{pv:03d}.jpg"


@dataclass(frozen=True)
class _DecodeJob:
    """Task factory of an import: a task is ``(index, member name)``, its result the linear image."""

    zip_path: str  # absolute: a cluster's worker runs elsewhere
    label: str  # the path as the user gave it, for messages

    def __call__(self):
        zf = zipfile.ZipFile(self.zip_path)  # one open per worker process
        return lambda task: srgb_to_linear(_read_member(zf, self.label, task[1]).astype(np.float32) / 255.0)


def _read_member(zf: zipfile.ZipFile, zip_path, name: str) -> np.ndarray:
    """One member's 8-bit pixels ``(H, W, C)``; an unreadable one raises InputError naming it."""
    import imageio.v3 as iio
    try:
        a = iio.imread(zf.read(name), extension=".jpg")
    except Exception as e:
        raise InputError(f"{zip_path}:{name}", f"unreadable image ({e})".splitlines()[0]) from None
    return a if a.ndim == 3 else a[..., None]


def import_ubo_zip(zip_path, out, progress: bool = False, resume: bool = False, workers: int = 1,
                   scheduler: str | None = None) -> BTF:
    """Convert a UBO2003/ATRIUM zip into a BTF file (images linearised from sRGB).

    A member that cannot be read raises :class:`~mitsuba_btf.errors.InputError`
    naming it; the BTF this call created is then removed (a ``resume`` run
    keeps the images it already held, so that a repaired zip continues it).
    The images are decoded where ``workers`` and ``scheduler`` say
    (:class:`~mitsuba_btf.execution.Executor`; a cluster's workers read the
    zip at its path, so they need to see this machine's file) and written here.
    """
    zip_path = Path(zip_path)
    if not resume:
        check_output(out, overwrite=False, folder=True)
    if not zip_path.is_file():
        raise InputError(zip_path, "zip not found")
    try:
        zf = zipfile.ZipFile(zip_path)
    except zipfile.BadZipFile as e:
        raise InputError(zip_path, f"not a readable zip ({e})") from None
    with zf, Executor(workers, scheduler) as ex:
        members = []
        for name in zf.namelist():
            m = _NAME.search(os.path.basename(name))
            if m:
                tl, pl, tv, pv = (int(x) for x in m.groups()[:4])
                members.append(((tv, pv, tl, pl), name))
        if not members:
            raise InputError(zip_path, "no images named 'NNNNN tlTTT plPPP tvTTT pvPPP.jpg'")
        members.sort()
        settings = np.array([[tv, pv if pv <= 180 else pv - 360, tl, pl if pl <= 180 else pl - 360]
                             for (tv, pv, tl, pl), _ in members], dtype=np.float64)
        if np.any(settings[:, [0, 2]] >= 90):
            raise InputError(zip_path, "polar angle >= 90 degrees in a member name")
        shape = _read_member(zf, zip_path, members[0][1]).shape
        meta = {"source": str(zip_path), "format_in": "UBO2003/ATRIUM zip", "isotropic": False,
                "radiometry": "relative (as captured), sRGB-decoded to linear"}
        created = not Path(out).exists()
        btf = BTF.create(out, settings, shape, meta, resume=resume)
        todo = btf.missing()
        job = _DecodeJob(str(zip_path.resolve()), str(zip_path))
        try:
            with progress_bar(progress, len(settings), "import UBO", len(settings) - len(todo)) as advance:
                for (i, name), a in ex.map(job, [(i, members[i][1]) for i in todo], chunk=16):
                    if a.shape != shape:
                        raise InputError(f"{zip_path}:{name}",
                                         f"{a.shape[1]}x{a.shape[0]}, {a.shape[2]} channel(s) differs from the first "
                                         f"image's {shape[1]}x{shape[0]}, {shape[2]} channel(s)")
                    btf.write(i, a)
                    advance()
        except InputError:
            if created:  # nothing half-written: a bad member is in the input, not an interruption
                shutil.rmtree(btf.path, ignore_errors=True)
            raise
    return btf


@dataclass(frozen=True)
class _ExportJob:
    """Task factory of an export: a task is a target index ``k``, its result the JPEG bytes.

    Each worker opens the BTF at its path (a cluster's workers need to see it)
    and keeps about 256 MiB of decoded images, since consecutive targets
    share most of their Eq. 8 neighbours.
    """

    btf_path: str
    idx: np.ndarray
    wts: np.ndarray
    exposure: float
    quality: int

    def __call__(self):
        import functools
        btf = BTF.open(self.btf_path)
        packed = btf.packed()
        if packed is not None:
            fetch = lambda i: np.asarray(packed[i], np.float32)  # noqa: E731  (pages shared between workers)
        else:
            per_image = int(np.prod(btf.shape)) * 4
            fetch = functools.lru_cache(maxsize=max(16, 2 ** 28 // per_image))(btf.image_at)
        return lambda k: _encode_target(fetch, self.idx[k], self.wts[k], self.exposure, self.quality)


def _encode_target(fetch, idx, wts, exposure: float, quality: int) -> bytes:
    """The Eq. 8 blend of the stored images ``idx`` with weights ``wts``, as 8-bit sRGB JPEG bytes."""
    import imageio.v3 as iio
    img = sum(w * fetch(int(i)) for i, w in zip(idx, wts))
    img = img if img.shape[2] == 3 else np.repeat(img, 3, 2)
    enc = np.round(linear_to_srgb(img * exposure) * 255).astype(np.uint8)
    buf = io.BytesIO()
    iio.imwrite(buf, enc, extension=".jpg", quality=quality, subsampling=0)  # 4:4:4 chroma
    return buf.getvalue()


def export_ubo_zip(btf: BTF, out, m: int = EQ8_M, gamma: float = EQ8_GAMMA, exposure: float = 1.0, quality: int = 95,
                   progress: bool = False, workers: int = 1, scheduler: str | None = None) -> Path:
    """Resample a BTF to the 81 × 81 UBO directions (Eq. 8) and write a UBO2003-style zip.

    ``exposure`` scales linear values before sRGB encoding (values above 1 clip).  The zips
    carry no absolute scale: with ``exposure`` 1 a pixel decodes (sRGB) to this package's value,
    the outgoing radiance under a unit-irradiance light (``ρ cos θl / π`` for a Lambertian plane),
    which :func:`import_ubo_zip` reads back unscaled.  A reader that takes ``pixel / π`` as that
    value (e.g. ``pixel^2.2 / π``) renders such a zip π× darker: export with ``exposure=π`` for it.

    The images are blended and encoded where ``workers`` and ``scheduler`` say
    (:class:`~mitsuba_btf.execution.Executor`; a cluster's workers open the BTF
    at its path) and the zip is written here, its members in the UBO order
    whatever order they are finished in, so the file's bytes do not depend on either.
    """
    from ..directions import eq8_weights, wrap_deg
    if not (np.isfinite(exposure) and exposure > 0):
        raise InputError(None, f"must be a finite number > 0, got {exposure}", param="exposure")
    out = check_output(out, overwrite=False)
    d = ubo_directions()
    pairs = [(v, l) for v in d for l in d]
    targets = np.array([[v[0], wrap_deg(v[1]), l[0], wrap_deg(l[1])] for v, l in pairs])
    idx, wts, _ = eq8_weights(targets, btf.settings, m, gamma=gamma)
    job = _ExportJob(str(Path(btf.path).resolve()), idx, wts, float(exposure), int(quality))
    with Executor(workers, scheduler) as ex:
        out.parent.mkdir(parents=True, exist_ok=True)  # as render, compress and ubo import do
        fd, tmp = tempfile.mkstemp(prefix="." + out.name + ".", dir=out.parent if str(out.parent) else ".")
        os.close(fd)
        try:
            with progress_bar(progress, len(pairs), "export UBO") as advance, \
                    zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
                pending, nxt = {}, 0
                for k, data in ex.map(job, range(len(pairs)), chunk=81):
                    pending[k] = data
                    while nxt in pending:  # members in the UBO order: the zip's bytes do not depend on timing
                        v, l = pairs[nxt]
                        zf.writestr(ubo_name(nxt, [v[0], v[1], l[0], l[1]]), pending.pop(nxt))
                        nxt += 1
                    advance()
            publish(tmp, out)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return out


def import_ubo2014(path, out, progress: bool = False) -> BTF:
    """Convert a UBO2014 ``.btf`` into a BTF file via ``btf-extractor`` (optional dependency)."""
    try:
        from btf_extractor import Ubo2014
    except ImportError:
        raise InputError(path, "reading UBO2014 .btf needs the optional 'btf-extractor' package "
                               "(pip install 'mitsuba-btf[ubo2014]')") from None
    path = Path(path)
    check_output(out, overwrite=False, folder=True)
    if not path.is_file():
        raise InputError(path, "file not found")
    src = Ubo2014(str(path))
    angles = sorted(src.angles_set)  # (tl, pl, tv, pv) in degrees
    settings = np.array([[tv, pv if pv <= 180 else pv - 360, tl, pl if pl <= 180 else pl - 360]
                         for tl, pl, tv, pv in angles], dtype=np.float64)
    first = src.angles_to_image(*angles[0])
    btf = BTF.create(out, settings, first.shape[:2] + (3,),
                     {"source": str(path), "format_in": "UBO2014", "isotropic": False,
                      "radiometry": "relative (as captured, linear)"})
    it = btf.missing()
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="import UBO2014", unit="img")
    for i in it:
        bgr = np.asarray(src.angles_to_image(*angles[i]), dtype=np.float32)
        btf.write(i, bgr[..., ::-1])
    return btf
