"""The BTF file: a folder holding the settings table, one image per setting, and metadata.

Layout (``NAME.btf/``)::

    btf.json        header: version, settings table (N x 4, degrees), image shape,
                    pixel type, layout, metadata (material, source sample set,
                    height field used, radiometric convention, isotropy, parameters)
    images/00000.exr ... one EXR per setting (half or float; linear radiance),
                    rectified to the surface plane: texel (col, row) <-> surface point
    index.jsonl     append-only log, one line per finished image:
                    {"i": 12, "sha1": "...", "bytes": 24779}

Each image is written to a temporary file and renamed into place, then its
SHA-1 and size are appended to ``index.jsonl``; so a writer killed at any
moment (even ``kill -9``) leaves only finished images, and on resume an image
counts as done only when its file exists and its checksum matches the log (a
truncated, corrupt or unlogged image is redone).  Reading one setting opens
one file, and refuses it when its size is not the logged one
(:meth:`BTF.check` tells every damaged image; by checksum with ``verify``).

Images follow the radiometric convention of :mod:`mitsuba_btf.render`:
outgoing radiance under a unit-irradiance directional light (the stored
value includes cos θ_light).

Compressed BTFs (``layout: "pca"``) keep the same header with their factors
instead of ``images/``; :class:`BTF` reads both.

A BTF of many images loads faster packed (:meth:`BTF.pack`, ``mitsuba-btf pack``)::

    texels.npy      every image, half floats, (N, H, W, C): read memory-mapped by
                    :meth:`BTF.load_all` instead of N EXR decodes
    texels.json     what the pack was made from: the SHA-1 of ``index.jsonl`` at
                    packing time, the file's size and SHA-1

The images stay the source of truth: a pack whose ``index.jsonl`` has changed
since (an image rewritten), or whose size or header is not the recorded one,
is not used (the images are decoded instead, with a warning), and
:meth:`BTF.check` with ``verify`` compares its checksum.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..directions import (EQ8_BETA, EQ8_GAMMA, EQ8_M, eq8_weights, quadrilinear_weights, regular_grid_order,
                          resolve_interpolation, setting_distance)
from ..errors import InputError
from ..execution import progress_bar
from .atomic import atomic_folder, write_json_atomic
from .images import read_image, write_image

BTF_VERSION = 1
HEADER = "btf.json"
INDEX = "index.jsonl"
PACK = "texels.npy"
PACK_INFO = "texels.json"
RADIOMETRY = ("outgoing radiance under a directional light of unit irradiance normal to its direction; "
              "a flat Lambertian surface of albedo rho gives rho*cos(theta_light)/pi")


def _sha1(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _size_mismatch(path: Path, logged) -> str | None:
    """``"N bytes, index.jsonl logged M"`` when ``path``'s size is not the logged one (None: same, or none logged)."""
    if logged is None:
        return None
    actual = path.stat().st_size
    return None if actual == logged else f"{actual} bytes, index.jsonl logged {logged}"


def _first_differing(a: np.ndarray, b: np.ndarray) -> str:
    """``", first at row i: [...] there, [...] now"`` for two settings tables of equal length ("" otherwise)."""
    if a.shape != b.shape:
        return ""
    i = int(np.argmax(np.any(np.abs(a - b) > 1e-5, axis=1)))
    return f", first at row {i}: {a[i].round(3).tolist()} there, {b[i].round(3).tolist()} now"


class BTF:
    """A BTF on disk (see the module doc).  Open with :meth:`open`, create with :meth:`create`.

    Attributes
    ----------
    path : Path
    settings : ndarray ``(N, 4)``, degrees
    shape : tuple ``(H, W, C)``
    meta : dict
        The header's metadata.
    """

    def __init__(self, path: Path, header: dict):
        self.path = Path(path)
        self.header = header
        self.settings = np.asarray(header["settings"], dtype=np.float64).reshape(-1, 4)
        self.shape = tuple(header["shape"])
        self.meta = header.get("meta", {})
        self.layout = header.get("layout", "images")
        self.pixel_type = header.get("pixel_type", "half")
        self._model = None
        self._sizes = None  # logged image sizes, read on the first image_at
        self._grid = False  # regular_grid_order of the settings, found on the first use

    # -- creation --------------------------------------------------------------
    @classmethod
    def create(cls, path, settings, shape, meta: dict | None = None, pixel_type: str = "half",
               resume: bool = False, must_match: tuple = ()) -> "BTF":
        """Create a new BTF folder, or reopen an unfinished one with ``resume=True``.

        Parameters
        ----------
        settings : array_like ``(N, 4)``
            Degrees.
        shape : tuple
            ``(H, W)`` or ``(H, W, C)`` of every image.
        pixel_type : ``"half"`` | ``"float"``
        resume : bool
            Reopen an existing BTF with the same settings and shape instead of
            refusing; its finished images are kept.
        must_match : tuple of str
            Keys of ``meta`` that identify what the images are of (a checksum
            of the inputs): resuming a BTF whose values differ, or that lacks
            them, is refused, so that no image of other inputs is kept.
        """
        path = Path(path)
        settings = np.asarray(settings, dtype=np.float64).reshape(-1, 4)
        shape = tuple(int(x) for x in shape) + ((1,) if len(shape) == 2 else ())
        if pixel_type not in ("half", "float"):
            raise ValueError("pixel_type must be 'half' or 'float'")
        header = {"version": BTF_VERSION, "format": "mitsuba-btf", "layout": "images",
                  "settings": settings.round(6).tolist(), "shape": list(shape), "pixel_type": pixel_type,
                  "angles": "degrees", "plane": "surface", "radiometry": RADIOMETRY, "meta": meta or {}}
        if path.exists():
            if not resume:
                raise InputError(path, "already exists (pass {resume} to continue it, or remove it)",
                                 fixes={"resume": True})
            old = cls.open(path)
            if tuple(old.shape) != shape:
                raise InputError(path / HEADER, f"cannot resume: image shape {list(old.shape)} there, "
                                                f"{list(shape)} now")
            if old.settings.shape != settings.shape or not np.allclose(old.settings, settings, atol=1e-5):
                raise InputError(path / HEADER, f"cannot resume: settings differ ({len(old.settings)} there, "
                                                f"{len(settings)} now" + _first_differing(old.settings, settings)
                                 + ")")
            for k in must_match:
                if old.meta.get(k) != (meta or {}).get(k):
                    raise InputError(path / HEADER, f"cannot resume: {k} differs ({old.meta.get(k)!r} there, "
                                                    f"{(meta or {}).get(k)!r} now): made from other inputs")
            old.remove_temporaries()
            return old
        with atomic_folder(path) as tmp:
            (tmp / "images").mkdir()
            write_json_atomic(tmp / HEADER, header)
            (tmp / INDEX).touch()
        return cls(path, header)

    @classmethod
    def open(cls, path) -> "BTF":
        """Open a BTF folder (raises :class:`InputError` naming the file on a bad one)."""
        path = Path(path)
        hp = path / HEADER
        if not path.is_dir():
            raise InputError(path, "BTF not found (expected a folder with btf.json)")
        if not hp.is_file():
            raise InputError(hp, "missing BTF header")
        try:
            header = json.loads(hp.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(hp, f"not valid JSON ({e})") from None
        if header.get("format") != "mitsuba-btf" or header.get("version") != BTF_VERSION:
            raise InputError(hp, f"not a version-{BTF_VERSION} mitsuba-btf header")
        for k in ("settings", "shape"):
            if k not in header:
                raise InputError(hp, f"header lacks {k!r}")
        try:
            st = np.asarray(header["settings"], dtype=np.float64)
            shape = tuple(int(x) for x in header["shape"])
        except (TypeError, ValueError):
            raise InputError(hp, "settings must be rows of 4 numbers and shape a list of integers") from None
        # JSON cannot hold a 0 × 4 array: an empty list is 1-D, so the shape test also refuses it.
        if st.ndim != 2 or st.shape[1] != 4 or not np.all(np.isfinite(st)):
            raise InputError(hp, "settings must be a non-empty list of [θv, φv, θl, φl] rows of finite degrees")
        if len(shape) != 3 or min(shape) < 1:
            raise InputError(hp, f"shape must be [H, W, C] of positive integers, got {header['shape']!r}")
        if header.get("layout", "images") not in ("images", "pca"):
            raise InputError(hp, f"unknown layout {header.get('layout')!r} (expected 'images' or 'pca')")
        return cls(path, header)

    # -- writing ---------------------------------------------------------------
    def image_path(self, i: int) -> Path:
        return self.path / "images" / f"{int(i):05d}.exr"

    def remove_temporaries(self) -> list:
        """Delete the hidden temporary files that writers killed mid-image left in ``images/``.

        Image writes go to ``.NAME.*`` beside their target and are renamed into
        place; a kill between the two leaves the temporary behind.  Resuming
        removes them, so they neither pile up nor count toward the BTF's size.
        A :meth:`pack` killed before its rename leaves ``.texels.npy.tmp``:
        removed too.  Returns the removed paths.
        """
        gone = []
        for p in [*(self.path / "images").glob(".*"), self.path / f".{PACK}.tmp"]:  # and a pack cut short
            if p.is_file():
                p.unlink(missing_ok=True)
                gone.append(p)
        return gone

    def _log(self) -> dict:
        """``{index: (sha1, bytes or None)}`` from ``index.jsonl`` (the last line of an index wins)."""
        done = {}
        p = self.path / INDEX
        if p.is_file():
            for line in p.read_text().splitlines():
                try:
                    e = json.loads(line)
                    done[int(e["i"])] = (str(e["sha1"]), None if e.get("bytes") is None else int(e["bytes"]))
                except (ValueError, KeyError, TypeError):
                    continue  # a line cut short by a kill: that image is redone
        return done

    def _damage(self, i: int, entry, verify: bool) -> str | None:
        """Why logged image ``i`` cannot be served (None: intact).

        Without ``verify`` the file's size is compared with the logged one (a
        stat); an entry logged before sizes were (no ``bytes``) is checked by
        its checksum, as everything is with ``verify``.
        """
        sha, size = entry
        p = self.image_path(i)
        if not p.is_file():
            return "file missing (logged as written)"
        wrong_size = _size_mismatch(p, size)
        if wrong_size:
            return wrong_size
        if (verify or size is None) and _sha1(p) != sha:
            return "checksum differs from index.jsonl"
        return None

    def check(self, verify: bool = False) -> dict:
        """The state of every image: ``{"done": [...], "missing": [...], "damaged": {i: reason}}``.

        ``missing``: not written yet (never logged); ``damaged``: logged as
        written but its file is gone, of another size than logged or (with
        ``verify``, and always for entries without a logged size) of another
        checksum.  A compressed (``pca``) BTF has no image files: all done.
        """
        if self.layout != "images":
            return {"done": list(range(len(self))), "missing": [], "damaged": {}}
        log = self._log()
        done, missing, damaged = [], [], {}
        for i in range(len(self)):
            if i not in log:
                missing.append(i)
                continue
            why = self._damage(i, log[i], verify)
            if why is None:
                done.append(i)
            else:
                damaged[i] = why
        return {"done": done, "missing": missing, "damaged": damaged}

    def write(self, i: int, img: np.ndarray) -> None:
        """Store the image of setting ``i`` (atomic; then logged with its checksum)."""
        img = np.asarray(img, dtype=np.float32)
        if img.ndim == 2:
            img = img[..., None]
        if img.shape != self.shape:
            raise ValueError(f"image {i}: shape {img.shape} differs from the BTF's {self.shape}")
        p = self.image_path(i)
        (self.path / PACK_INFO).unlink(missing_ok=True)  # a pack no longer holds every image as stored
        (self.path / PACK).unlink(missing_ok=True)
        write_image(p, img[..., 0] if self.shape[2] == 1 else img, half=self.pixel_type == "half")
        digest = _sha1(p)
        # No fsync: a killed process loses nothing the OS has accepted; after a power cut
        # an unlogged or mismatching image is simply redone on resume.
        with open(self.path / INDEX, "a") as f:
            f.write(json.dumps({"i": int(i), "sha1": digest, "bytes": p.stat().st_size}) + "\n")
        self._sizes = None

    def done(self, verify: bool = True) -> set:
        """Indices whose image is finished and intact: size (with ``verify``: checksum) as logged."""
        return set(self.check(verify)["done"])

    def missing(self, verify: bool = True) -> list:
        """Indices still to do (corrupt or truncated images count as missing)."""
        d = self.done(verify)
        return [i for i in range(len(self.settings)) if i not in d]

    def update_meta(self, **kw) -> None:
        self.meta.update(kw)
        self.header["meta"] = self.meta
        write_json_atomic(self.path / HEADER, self.header)

    # -- reading ---------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.settings)

    def model(self):
        """The compressed model of a ``pca`` BTF (loaded on first use)."""
        if self._model is None:
            from .btf_pca import load_model  # compressed layout lives beside this one
            self._model = load_model(self)
        return self._model

    def image_at(self, i: int) -> np.ndarray:
        """Image of stored setting ``i``, float32 ``(H, W, C)``."""
        if not 0 <= i < len(self):
            raise IndexError(f"setting index {i} outside 0..{len(self) - 1}")
        if self.layout == "pca":
            return self.model().image(i)
        p = self.image_path(i)
        if not p.is_file():
            raise InputError(p, f"image of setting {i} not written yet")
        if self._sizes is None:
            self._sizes = {k: size for k, (_, size) in self._log().items()}
        wrong_size = _size_mismatch(p, self._sizes.get(i))
        if wrong_size:
            raise InputError(p, f"image of setting {i} is damaged: {wrong_size} (a resumed synthesis redoes it)")
        a = read_image(p)
        a = a[..., None] if a.ndim == 2 else a
        if a.shape != tuple(self.shape):
            raise InputError(p, f"image is {a.shape[1]}x{a.shape[0]}x{a.shape[2]}, the BTF's header says "
                                f"{self.shape[1]}x{self.shape[0]}x{self.shape[2]}")
        return a

    def nearest(self, view, light, isotropic: bool | None = None) -> int:
        """Index of the stored setting nearest to (view, light) by Eq. 6 (or Eq. 7)."""
        idx, _, _ = eq8_weights(list(view) + list(light), self.settings, 1, isotropic=self._iso(isotropic))
        return int(idx[0, 0])

    def _iso(self, isotropic):
        return bool(self.meta.get("isotropic", False)) if isotropic is None else bool(isotropic)

    def image(self, view, light, interpolation: str = "auto", m: int = EQ8_M, beta: float = EQ8_BETA,
              gamma: float = EQ8_GAMMA) -> np.ndarray:
        """The BTF image for a view and light direction, each ``[θ, φ]`` in degrees.

        The modes and defaults are the ``btf`` plugin's (without its texel
        rotation): ``"eq8"`` blends the ``m`` nearest settings with the Eq. 8
        weights (Eq. 6 distances); ``"nearest"`` returns the stored image of
        the nearest setting (exact at a stored setting); ``"quadrilinear"``
        interpolates the 16 surrounding nodes of a full regular grid BTF;
        ``"auto"`` is ``quadrilinear`` on a full regular grid, else ``eq8``.
        """
        t = list(view) + list(light)
        if self._grid is False:
            self._grid = regular_grid_order(self.settings)
        interpolation = resolve_interpolation(interpolation, self.settings, self._grid)
        if interpolation == "nearest":
            return self.image_at(self.nearest(view, light, isotropic=False))
        if interpolation == "eq8":
            idx, w, _ = eq8_weights(t, self.settings, m, beta, gamma)
            idx, w = idx[0], w[0]
        else:
            if self._grid is None:
                raise ValueError("quadrilinear interpolation needs a BTF on a full regular grid")
            n_theta, n_phi, order = self._grid
            g, w = quadrilinear_weights(t, n_theta, n_phi)
            idx = order[g]
        return sum(wk * self.image_at(int(i)) for i, wk in zip(idx, w) if wk > 0).astype(np.float32)

    def load_all(self, dtype=np.float16) -> np.ndarray:
        """All images as one array ``(N, H, W, C)`` (for the plugin).

        Half floats from a valid pack (:meth:`pack`) come memory-mapped and
        read-only, without decoding the images.
        """
        if np.dtype(dtype) == np.float16:
            packed = self.packed()
            if packed is not None:
                return packed
        out = np.empty((len(self),) + self.shape, dtype=dtype)
        for i in range(len(self)):
            out[i] = self.image_at(i)
        return out

    # -- the packed layout -----------------------------------------------------
    def pack(self, progress: bool = False) -> Path:
        """Write every image into ``texels.npy`` (half floats) for fast loading (see the module doc).

        Every image must be written and intact (sizes as logged).  The pack is
        written to a temporary file and renamed into place, then described in
        ``texels.json``; a kill at any moment leaves no pack or a complete one.
        """
        if self.layout != "images":
            raise InputError(self.path / HEADER, f"a {self.layout!r} BTF has no images to pack")
        state = self.check()
        if state["missing"] or state["damaged"]:
            bad = len(state["missing"]) + len(state["damaged"])
            raise InputError(self.path, f"cannot pack: {bad} of {len(self)} images missing or damaged "
                                        "(finish or redo them first: resume the run that writes them)")
        index_sha1 = _sha1(self.path / INDEX)
        (self.path / PACK_INFO).unlink(missing_ok=True)
        tmp = self.path / f".{PACK}.tmp"
        with progress_bar(progress, len(self), "pack") as advance, \
                open(tmp, "wb") as f:  # streamed, one image at a time: memory stays one image
            np.lib.format.write_array_header_2_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float16)),
                                                     "fortran_order": False, "shape": (len(self),) + self.shape})
            for i in range(len(self)):
                f.write(np.ascontiguousarray(self.image_at(i), dtype=np.float16).tobytes())
                advance()
        os.replace(tmp, self.path / PACK)
        # The npy header holds the dtype and shape (checked on every use); this file what the header cannot.
        write_json_atomic(self.path / PACK_INFO, {"index_sha1": index_sha1, "bytes": (self.path / PACK).stat().st_size,
                                                  "sha1": _sha1(self.path / PACK)})
        return self.path / PACK

    def _open_pack(self, verify: bool = False) -> tuple[np.ndarray | None, str | None]:
        """``(pack, None)`` memory-mapped when it can be used, else ``(None, why)`` (``"none"``: there is none)."""
        info_p, pack_p = self.path / PACK_INFO, self.path / PACK
        if not info_p.is_file():
            return None, "none"
        try:
            info = json.loads(info_p.read_text())
            if not pack_p.is_file():
                return None, f"{PACK} missing"
            if pack_p.stat().st_size != int(info["bytes"]):
                return None, f"{PACK} is {pack_p.stat().st_size} bytes, {PACK_INFO} recorded {info['bytes']}"
            if _sha1(self.path / INDEX) != info["index_sha1"]:
                return None, f"{INDEX} changed since packing"
            a = np.load(pack_p, mmap_mode="r")
            if a.dtype != np.float16 or a.shape != (len(self),) + self.shape:
                return None, f"{PACK} holds {a.dtype} {a.shape}, not float16 {(len(self),) + self.shape}"
            if verify and _sha1(pack_p) != info["sha1"]:
                return None, f"{PACK} checksum differs from {PACK_INFO}"
        except (OSError, ValueError, KeyError, TypeError) as e:
            return None, f"unreadable {PACK_INFO} or {PACK} ({e})"
        return a, None

    def packed(self) -> np.ndarray | None:
        """The pack, memory-mapped read-only ``(N, H, W, C)`` float16, or None (none, or not usable: warned)."""
        a, why = self._open_pack()
        if why not in (None, "none"):
            import warnings
            warnings.warn(f"{self.path}: the pack is not used ({why}); decoding the images", stacklevel=2)
        return a

    def info(self, verify: bool = False) -> dict:
        """Summary for ``mitsuba-btf info FILE``, with the images' state (:meth:`check`)."""
        d = {"path": str(self.path), "layout": self.layout, "settings": len(self),
             "shape": list(self.shape), "pixel_type": self.pixel_type, "meta": self.meta}
        if self.layout == "images":
            c = self.check(verify)
            d["images_done"] = len(c["done"])
            d["images_missing"] = _ranges(c["missing"])
            d["images_damaged"] = {str(i): why for i, why in c["damaged"].items()}
            d["verified"] = "checksums" if verify else "sizes"
            why = self._open_pack(verify)[1]
            d["pack"] = "none" if why == "none" else "ok" if why is None else f"not used: {why}"
        s = self.settings
        d["view_theta_range"] = [float(s[:, 0].min()), float(s[:, 0].max())]
        d["light_theta_range"] = [float(s[:, 2].min()), float(s[:, 2].max())]
        if len(s) > 1:
            nn = [np.partition(setting_distance(s, s[i]), 1)[1] for i in range(min(len(s), 200))]
            d["median_neighbour_distance_deg"] = float(np.degrees(np.median(nn)))
        return d


def btf_info(path, verify: bool = False) -> dict:
    """``mitsuba-btf info FILE``: a BTF's summary (``verify``: images checked by checksum)."""
    return BTF.open(path).info(verify)


def _ranges(indices) -> str:
    """``"0-4, 7, 9-10"`` for sorted indices ("" for none)."""
    from itertools import groupby
    runs = [[i for _, i in g] for _, g in groupby(enumerate(indices), key=lambda t: t[1] - t[0])]
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 1 else str(r[0]) for r in runs)
