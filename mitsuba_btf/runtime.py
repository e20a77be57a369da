"""Mitsuba variant selection and libLLVM discovery.

drjit's LLVM backend loads a shared ``libLLVM`` at the first use of an LLVM
array.  drjit 1.5 *aborts the whole process* (LLVM "Cannot select fminimum")
with libLLVM-15, Debian 12's default, while libLLVM-19 works.  An abort
cannot be caught, so the library has to be chosen **before** drjit
initialises its LLVM backend: this module looks at the version in the file
name, refuses the known-bad ones, and sets ``DRJIT_LIBLLVM_PATH`` to the
newest good one it finds.

Order of choice (first that applies):

1. ``MITSUBA_BTF_VARIANT`` environment variable, taken as given;
2. ``cuda_ad_rgb`` when a CUDA driver with at least one device is usable;
3. ``llvm_ad_rgb`` when a usable libLLVM is found;
4. ``scalar_rgb``, with a one-line warning that says how to get the fast variant.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field

#: libLLVM major versions that drjit 1.5 runs with.  19 was measured here;
#: 16-20 are the versions drjit 1.5 was released against.  15 and older
#: abort on ``llvm.minimum`` instruction selection (measured with 15).
LLVM_GOOD_MAJOR = range(16, 21)

#: Folders searched after ``ldconfig -p`` (Debian/Ubuntu multiarch, Fedora, llvm.org builds).
LLVM_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/lib/x86_64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)

_LLVM_NAME = re.compile(r"libLLVM(?:-(\d+)(?:[.\d]*)?\.(?:so|dylib)|\.(?:so|dylib)\.(\d+))")


@dataclass
class RuntimeChoice:
    """Outcome of :func:`choose_variant`: what was picked and why."""

    variant: str
    reason: str
    libllvm: str | None = None
    libllvm_version: int | None = None
    warnings: list[str] = field(default_factory=list)


def llvm_major_from_path(path: str) -> int | None:
    """Major LLVM version encoded in a library file name, or ``None``.

    Recognises ``libLLVM-15.so``, ``libLLVM-15.so.1``, ``libLLVM-14.0.6.so.1``,
    ``libLLVM.so.19.1`` and ``libLLVM-19.dylib``.  Symbolic links are resolved
    first so that a generic ``libLLVM.so`` reveals its target's version.
    """
    candidates = [os.path.basename(path)]
    real = os.path.realpath(path)
    if real != path:
        candidates.append(os.path.basename(real))
    for name in candidates:
        m = _LLVM_NAME.search(name)
        if m:
            return int(m.group(1) or m.group(2))
    return None


def _ldconfig_llvm() -> list[str]:
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.split("=>")[-1].strip() for line in out.splitlines() if "libLLVM" in line and "=>" in line]


def find_libllvm_candidates() -> list[tuple[int, str]]:
    """All libLLVM files on the loader's paths, as ``(major, path)``, newest first."""
    paths = set(_ldconfig_llvm())
    for d in LLVM_SEARCH_DIRS:
        paths.update(glob.glob(os.path.join(d, "libLLVM*.so*")))
        paths.update(glob.glob(os.path.join(d, "libLLVM*.dylib")))
        paths.update(glob.glob(os.path.join(d, "llvm-*", "lib", "libLLVM*.so*")))
    found = {}
    for p in paths:
        if not os.path.exists(p):
            continue
        major = llvm_major_from_path(p)
        if major is None:
            continue
        key = os.path.realpath(p)
        found.setdefault(key, (major, p))
    return sorted(found.values(), key=lambda t: (-t[0], t[1]))


def find_libllvm() -> tuple[str | None, int | None, str]:
    """Pick the libLLVM for drjit.

    Returns
    -------
    path, major, reason
        ``path`` is ``None`` when no usable library exists; ``reason`` says why
        in one sentence.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.exists(env):
            return None, None, f"DRJIT_LIBLLVM_PATH={env} does not exist"
        major = llvm_major_from_path(env)
        if major is None:
            return None, None, f"DRJIT_LIBLLVM_PATH={env}: cannot tell its LLVM version from the name"
        if major not in LLVM_GOOD_MAJOR:
            return None, major, (
                f"DRJIT_LIBLLVM_PATH={env} is libLLVM-{major}, which aborts drjit 1.5 "
                f"(usable: {LLVM_GOOD_MAJOR.start}-{LLVM_GOOD_MAJOR.stop - 1})")
        return env, major, f"DRJIT_LIBLLVM_PATH={env} (libLLVM-{major})"
    cands = find_libllvm_candidates()
    for major, path in cands:
        if major in LLVM_GOOD_MAJOR:
            return path, major, f"found libLLVM-{major} at {path}"
    if cands:
        have = ", ".join(f"libLLVM-{m}" for m, _ in cands)
        return None, None, f"only {have} found, none in the usable range {LLVM_GOOD_MAJOR.start}-{LLVM_GOOD_MAJOR.stop - 1}"
    return None, None, "no libLLVM found"


def cuda_usable() -> bool:
    """True when the CUDA driver loads and reports at least one device.

    Uses the driver API through ctypes, so drjit is not initialised.
    """
    for name in ("libcuda.so.1", "libcuda.so", "nvcuda.dll"):
        try:
            lib = ctypes.CDLL(name)
            break
        except OSError:
            continue
    else:
        return False
    try:
        if lib.cuInit(0) != 0:
            return False
        n = ctypes.c_int(0)
        return lib.cuDeviceGetCount(ctypes.byref(n)) == 0 and n.value > 0
    except (AttributeError, OSError):
        return False


FAST_VARIANT_HINT = ("install libLLVM 16-20 (Debian/Ubuntu: apt-get install -y libllvm19) "
                     "or set DRJIT_LIBLLVM_PATH to one")


def choose_variant() -> RuntimeChoice:
    """Decide the Mitsuba variant without initialising drjit (see module doc)."""
    forced = os.environ.get("MITSUBA_BTF_VARIANT")
    lib, major, lib_reason = find_libllvm()
    if lib is None and major is not None:
        # A known-bad library named explicitly: hide it from drjit so that
        # nothing can load it by accident later in this process.
        os.environ.pop("DRJIT_LIBLLVM_PATH", None)
    if lib is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    if forced:
        choice = RuntimeChoice(forced, f"MITSUBA_BTF_VARIANT={forced}", lib, major)
        if forced.startswith("llvm") and lib is None:
            choice.warnings.append(f"{forced} requested but {lib_reason}; drjit may abort")
        return choice
    if cuda_usable():
        return RuntimeChoice("cuda_ad_rgb", "a CUDA device is usable", lib, major)
    if lib is not None:
        return RuntimeChoice("llvm_ad_rgb", lib_reason, lib, major)
    msg = (f"mitsuba_btf: using the slow scalar_rgb variant because {lib_reason}; "
           f"for the fast llvm_ad_rgb variant {FAST_VARIANT_HINT}")
    return RuntimeChoice("scalar_rgb", lib_reason, None, major, [msg])


_choice: RuntimeChoice | None = None
_registrars: list = []


def register_plugin_hook(fn) -> None:
    """Add ``fn(variant)``: called now (if a variant is active) and after every variant switch."""
    _registrars.append(fn)
    mi = sys.modules.get("mitsuba")
    if mi is not None and mi.variant():
        fn(mi.variant())


def set_variant(variant: str | None = None) -> str:
    """Activate a Mitsuba variant and register this package's plugins for it.

    Parameters
    ----------
    variant : str, optional
        A Mitsuba variant name.  ``None`` applies :func:`choose_variant`.

    Returns
    -------
    str
        The active variant.
    """
    global _choice
    if _choice is None:
        _choice = choose_variant()
        for w in _choice.warnings:
            print(w, file=sys.stderr)
    import mitsuba as mi
    want = variant or _choice.variant
    if not supported_variant(want):
        raise ValueError(f"Mitsuba variant {want!r} is not supported: {UNSUPPORTED_WHY}")
    if want not in mi.variants():
        raise ValueError(f"Mitsuba variant {want!r} is not available; choose one of {mi.variants()}")
    if want.startswith("llvm") and os.environ.get("DRJIT_LIBLLVM_PATH") is None:
        raise RuntimeError(f"refusing {want}: no usable libLLVM ({FAST_VARIANT_HINT})")
    if mi.variant() != want:
        mi.set_variant(want)
    for fn in _registrars:
        fn(want)
    return want


#: Why spectral and polarized variants get no plugins.
UNSUPPORTED_WHY = ("the btf BSDF stores RGB (or gray) texels; use an _rgb or _mono variant "
                   "(e.g. llvm_ad_rgb, scalar_rgb, llvm_ad_mono)")


def supported_variant(variant: str) -> bool:
    """Whether the package's plugins exist for ``variant``: the RGB and mono ones, not spectral or polarized."""
    return "spectral" not in variant and "polarized" not in variant


def activate_at_import() -> str:
    """The variant ``import mitsuba_btf`` uses: the user's, when one is already set, else our choice.

    Like mitransient, the package never replaces a variant the user chose
    before importing it; it registers its plugins for that variant.  A
    spectral or polarized variant cannot hold RGB BTFs: it is kept as it is,
    with no plugins and one warning line on stderr.
    """
    mi = sys.modules.get("mitsuba")
    current = mi.variant() if mi is not None else None
    if current and not supported_variant(current):
        print(f"mitsuba_btf: variant {current!r} kept, with no btf plugin: {UNSUPPORTED_WHY}", file=sys.stderr)
        return current
    if current:
        for fn in _registrars:
            fn(current)
        return current
    return set_variant()


def code_version(extra=()) -> str:
    """SHA-1 of the package's Python sources (and of the ``extra`` files): what cached results are keyed on.

    An evaluation that reuses a render, a BTF or a table only while this is
    unchanged never reports the output of other code.
    """
    import hashlib
    from pathlib import Path
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted(root.rglob("*.py")) + [Path(e).resolve() for e in extra]:
        h.update((f.relative_to(root).as_posix() if f.is_relative_to(root) else f.name).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def runtime_choice() -> RuntimeChoice:
    """The choice made at import (runs :func:`choose_variant` if needed)."""
    global _choice
    if _choice is None:
        _choice = choose_variant()
    return _choice


def info() -> dict:
    """Versions and the variant decision, for ``mitsuba-btf info``."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    c = runtime_choice()
    return {
        "variant": mi.variant(),
        "reason": c.reason,
        "libllvm": c.libllvm,
        "libllvm_version": c.libllvm_version,
        "warnings": c.warnings,
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "variants_available": list(mi.variants()),
    }
