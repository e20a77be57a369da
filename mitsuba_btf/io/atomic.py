"""Writing files and folders so that an interrupted write leaves nothing half-written."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_folder(folder):
    """Yield a temporary sibling folder that replaces ``folder`` when the block succeeds.

    On an exception (or a kill) the temporary folder is removed or left hidden
    (``.NAME.*``); ``folder`` itself is either absent, the old one, or complete.
    """
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="." + folder.name + ".", dir=folder.parent))
    try:
        yield tmp
        if folder.exists():
            shutil.rmtree(folder)
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private
        os.replace(tmp, folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def publish(tmp, path) -> None:
    """Rename a finished temporary file into place with ordinary permissions.

    ``mkstemp`` creates files readable by their owner only; a result should
    get the permissions a plain ``open`` would give (0666 less the umask).
    """
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


def write_json_atomic(path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file and a rename."""
    import json
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1)
    publish(tmp, path)


def check_output(path, overwrite: bool, folder: bool = False, inputs=()) -> Path:
    """Refuse, before any work, an output path that cannot or may not be written.

    Raises :class:`~mitsuba_btf.errors.InputError` naming ``path`` when the
    nearest existing ancestor is not a folder or not writable, when ``path``
    is a folder but a file is expected, when it lies inside one of the
    ``inputs`` folders (which would be read while being written), or
    (``overwrite=False``) when it exists at all.
    """
    from ..errors import InputError
    p = Path(path)
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(p, f"cannot write here: {anc} is not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(p, f"cannot write here: no permission to write in {anc}")
    if p.is_dir() and not folder:
        raise InputError(p, "is a folder, expected a file name")
    if p.exists() and not overwrite:
        raise InputError(p, "already exists; remove it or choose another output")
    for src in inputs:
        if src is not None and Path(src).is_dir():
            a, b = p.resolve(), Path(src).resolve()
            if a == b or b in a.parents:
                raise InputError(p, f"is inside the input {src}; choose an output outside it")
    return p


#: Name of the lock file a writer holds inside its output folder.
LOCK_NAME = ".lock"


@contextlib.contextmanager
def exclusive_writer(folder):
    """Hold ``folder/.lock`` meanwhile: a second writer into ``folder`` is refused, naming the first.

    The lock is the kernel's (``flock``): a writer killed even by ``kill -9``
    releases it, so a stale lock file never blocks a resume.  The file holds
    the owner's process id, for the refusal's message, and is removed when the
    writer finishes.

    Raises
    ------
    InputError
        Another process writes into ``folder``.
    """
    import fcntl

    from ..errors import InputError
    lock = Path(folder) / LOCK_NAME
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            owner = os.pread(fd, 80, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise InputError(folder, f"is being written by {owner} (lock file {lock}); wait for it to finish "
                                     f"or choose another output") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the previous owner removed the file we opened as it finished: lock the new one
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"process {os.getpid()}\n".encode(), 0)
    try:
        yield lock
    finally:
        lock.unlink(missing_ok=True)  # while still held, so that no other writer's file is removed
        os.close(fd)
