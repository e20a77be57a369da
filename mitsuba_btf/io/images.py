"""Reading and writing images: linear EXR (OpenEXR) and 8/16-bit PNG/TGA/BMP/TIFF.

Arrays are float32, shape ``(H, W)`` for gray or ``(H, W, 3)`` for RGB, row 0
at the top of the image.  EXR values are linear; 8/16-bit files are scaled to
[0, 1] and, when asked, converted from sRGB to linear.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import publish

EXR_SUFFIXES = {".exr"}
LDR_SUFFIXES = {".png", ".tga", ".bmp", ".tif", ".tiff", ".jpg", ".jpeg"}


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer function on values in [0, 1]."""
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """sRGB transfer function; input clipped to [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


def to_gray(img: np.ndarray) -> np.ndarray:
    """Luminance (Rec. 709 weights, as Mitsuba's ``luminance``) of an RGB image; gray passes through."""
    img = np.asarray(img, dtype=np.float32)
    if img.ndim == 2:
        return img
    return (img[..., 0] * 0.212671 + img[..., 1] * 0.715160 + img[..., 2] * 0.072169).astype(np.float32)


_FD_LOCK = threading.Lock()
# Made once per process (a forked child makes its own: it must not share the parent's file offset),
# so that a read costs four dup2 calls, not a file creation and a library load.
_SINK: dict = {"pid": None, "file": None, "libc": None}


def _sink():
    """This process's scratch file for library messages (empty) and libc (or None)."""
    if _SINK["pid"] != os.getpid():
        try:
            import ctypes
            libc = ctypes.CDLL(None)
        except OSError:
            libc = None
        _SINK.update(pid=os.getpid(), file=tempfile.TemporaryFile(), libc=libc)
        # Kept open for the process's life (one per process), and closed at its exit.
        import atexit
        atexit.register(_SINK["file"].close)
    f = _SINK["file"]
    f.seek(0)
    f.truncate()
    return f, _SINK["libc"]


def _flush_c_streams(libc) -> None:
    """Flush C stdio buffers (where C++ libraries' std::cout lines wait) before a descriptor changes."""
    if libc is not None:
        libc.fflush(None)


@contextlib.contextmanager
def _library_messages():
    """Collect what libraries print meanwhile (a list of lines, filled on exit).

    OpenEXR prints its own diagnostics of a damaged file before it raises:
    from C++ on descriptor 2, and through Python's ``sys.stdout``.  The caller
    turns the failure into one line naming the file, so those messages are
    kept out of the terminal and out of a command's stdout (``info`` prints
    JSON there).  When the read succeeds, whatever was printed is passed on
    to stderr.
    """
    import io
    lines: list[str] = []
    # Everything happens under the lock: Mitsuba loads a scene's plugins on several threads, and
    # a thread that saved sys.stdout while another had replaced it would restore the replacement.
    with _FD_LOCK:
        sink, libc = _sink()
        py_out, py_err = sys.stdout, sys.stderr
        for s in (py_out, py_err):
            try:
                s.flush()
            except (AttributeError, OSError, ValueError):
                pass
        # C++ writes to descriptors 1 and 2 whatever Python's sys.stdout is (a capture, a pipe).
        _flush_c_streams(libc)
        saved = [(fd, os.dup(fd)) for fd in (1, 2)]
        for fd, _ in saved:
            os.dup2(sink.fileno(), fd)
        sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
        try:
            yield lines
        finally:
            caught = sys.stdout.getvalue() + sys.stderr.getvalue()
            sys.stdout, sys.stderr = py_out, py_err
            _flush_c_streams(libc)
            for fd, keep in saved:
                os.dup2(keep, fd)
                os.close(keep)
            sink.seek(0)
            lines.extend(sink.read().decode("utf-8", "replace").splitlines())
            lines.extend(caught.splitlines())


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR
    msgs: list[str] = []
    try:
        with _library_messages() as msgs, OpenEXR.File(str(path)) as f:
            ch = f.channels()
            if "RGB" in ch:
                a = ch["RGB"].pixels
            elif "RGBA" in ch:
                a = ch["RGBA"].pixels[..., :3]
            elif "Y" in ch:
                a = ch["Y"].pixels
            elif len(ch) == 1:
                a = next(iter(ch.values())).pixels
            else:
                raise InputError(path, f"EXR has channels {sorted(ch)}; expected RGB, RGBA or Y")
            a = np.array(a, dtype=np.float32)
    except InputError:
        raise
    except Exception as e:  # OpenEXR raises RuntimeError for truncated/corrupt files
        raise InputError(path, f"unreadable or truncated EXR ({e})") from None
    for line in msgs:  # a successful read's warnings stay visible
        print(line, file=sys.stderr)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    return a


def _read_ldr(path: Path, srgb: bool) -> np.ndarray:
    import imageio.v3 as iio
    try:
        a = iio.imread(path)
    except Exception as e:
        raise InputError(path, f"unreadable or truncated image ({type(e).__name__}: {e})".splitlines()[0]) from None
    if a.dtype == np.uint8:
        f = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        f = a.astype(np.float32) / 65535.0
    elif np.issubdtype(a.dtype, np.floating):
        f = a.astype(np.float32)
    else:
        raise InputError(path, f"unsupported pixel type {a.dtype}")
    if f.ndim == 3:
        if f.shape[2] == 4:
            f = f[..., :3]
        elif f.shape[2] == 2:
            f = f[..., 0]
        elif f.shape[2] == 1:
            f = f[..., 0]
    return srgb_to_linear(f) if srgb else f


def read_image(path, srgb: bool = False) -> np.ndarray:
    """Read an image as float32 ``(H, W)`` or ``(H, W, 3)``.

    Parameters
    ----------
    path : path-like
        ``.exr`` (linear) or an 8/16-bit PNG/TGA/BMP/TIFF/JPEG.
    srgb : bool
        Convert 8/16-bit values from sRGB to linear (ignored for EXR).

    Raises
    ------
    InputError
        The file is missing, of unknown type, unreadable or truncated.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "is a folder, not an image file" if path.is_dir() else "file not found")
    suf = path.suffix.lower()
    if suf in EXR_SUFFIXES:
        a = _read_exr(path)
    elif suf in LDR_SUFFIXES:
        a = _read_ldr(path, srgb)
    else:
        raise InputError(path, f"unknown image type {suf!r} (use EXR, PNG, TGA, BMP, TIFF)")
    if a.size == 0:
        raise InputError(path, "empty image")
    if not np.all(np.isfinite(a)):
        raise InputError(path, "image contains NaN or Inf values")
    return a


def _atomic_target(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def write_image(path, img: np.ndarray, half: bool = False) -> None:
    """Write a linear float image to ``.exr`` (atomically: temp file, then rename).

    Parameters
    ----------
    img : ndarray, ``(H, W)`` or ``(H, W, 3)``
    half : bool
        Store half floats instead of float32.
    """
    import OpenEXR
    path = Path(path)
    a = np.ascontiguousarray(img, dtype=np.float16 if half else np.float32)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        ch = {"Y": a}
    elif a.ndim == 3 and a.shape[2] == 3:
        ch = {"RGB": a}
    else:
        raise ValueError(f"cannot write image of shape {a.shape}")
    tmp = _atomic_target(path)
    try:
        hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(hdr, ch).write(str(tmp))
        publish(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def tonemap(img: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """Linear image → 8-bit sRGB.  ``exposure`` defaults to mapping the 99th percentile to 0.9."""
    a = np.asarray(img, dtype=np.float32)
    if exposure is None:
        p = float(np.percentile(a, 99.0)) if a.size else 1.0
        exposure = 0.9 / p if p > 0 else 1.0
    return np.round(linear_to_srgb(a * exposure) * 255.0).astype(np.uint8)


def write_png(path, img: np.ndarray, exposure: float | None = None, linear: bool = True) -> None:
    """Write an 8-bit PNG (atomically); linear input is tone-mapped with :func:`tonemap`.

    With ``linear=False`` the values in [0, 1] are written as they are (e.g. masks, weights).
    ``img`` is ``(H, W)``, ``(H, W, 1)`` (written gray), ``(H, W, 3)`` or ``(H, W, 4)``.
    """
    import imageio.v3 as iio
    path = Path(path)
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:  # one channel (a mono variant's render): a gray PNG
        a = a[..., 0]
    if a.dtype != np.uint8:
        a = tonemap(a, exposure) if linear else np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
    tmp = _atomic_target(path)
    try:
        iio.imwrite(tmp, a, extension=".png")
        publish(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
