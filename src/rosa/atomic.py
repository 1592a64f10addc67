"""Atomic writes: nothing half-written is ever visible (a temp file or directory beside the target, then one
``os.replace``), and the JSON conversion they write with.

A write that fails because its filesystem is full raises :class:`DiskFullError` naming the target, with its temp
copy removed, so the target keeps its previous content and the freed space goes back to the filesystem.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rosa.faults import fault_point

_FULL_ERRNOS = frozenset(e for e in (errno.ENOSPC, getattr(errno, "EDQUOT", None)) if e is not None)
# How the writers that do not raise an OSError with errno set say it: pyarrow, safetensors (Rust), the C library.
_FULL_TEXT = ("no space left on device", "disk quota exceeded", "os error 28", "errno 28")
# torch.save reports a full disk as a bare stream error; a failed write that leaves less than this free is taken
# for a full disk (checked before the temp copy is removed, while the partial copy still holds the space).
_NEARLY_FULL_BYTES = 1 << 20


class DiskFullError(OSError):
    """A write failed because its filesystem is full (ENOSPC / EDQUOT). ``filename``: what was being written.

    An OSError, so handlers of OSError still catch it; ``rosa`` prints it as one line and exits 1 (not 2, a
    refused command), keeping every output (rosa.cli.cleanup)."""

    def __str__(self) -> str:
        where = f"{self.filename}: " if self.filename else ""
        return f"{where}no space left on device (disk full); free space and rerun, finished work is kept"


def disk_full_error(path: str | os.PathLike | None = None) -> DiskFullError:
    if path is None:
        return DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def find_disk_full(exc: BaseException | None) -> DiskFullError | None:
    """The disk-full failure behind ``exc`` (``exc`` itself or an exception it was raised from or while handling),
    as a :class:`DiskFullError`, or None."""
    todo, seen = [exc], set()
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, DiskFullError):
            return e
        if (isinstance(e, OSError) and e.errno in _FULL_ERRNOS) or any(t in _text(e) for t in _FULL_TEXT):
            return disk_full_error(getattr(e, "filename", None))
        todo += [e.__context__, e.__cause__]
    return None


def _text(e: BaseException) -> str:
    try:
        return str(e).lower()
    except Exception:  # an exception whose message cannot be built says nothing about the disk
        return ""


def _free_bytes(path: Path) -> int | None:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        st = os.statvfs(p)
    except (OSError, AttributeError):  # no statvfs on Windows
        return None
    root = hasattr(os, "geteuid") and os.geteuid() == 0  # root may also write the blocks reserved for it
    return (st.f_bfree if root else st.f_bavail) * st.f_frsize


def _is_disk_full(exc: BaseException, where: Path) -> bool:
    if not isinstance(exc, Exception):  # an interrupt is never a full disk
        return False
    if find_disk_full(exc) is not None:
        return True
    # Only errors that do not say what went wrong: an OSError with another errno (EACCES...) is no full disk.
    vague = isinstance(exc, RuntimeError) or (isinstance(exc, OSError) and exc.errno is None)
    free = _free_bytes(where) if vague else None
    return free is not None and free < _NEARLY_FULL_BYTES


@contextlib.contextmanager
def names_disk_full(path: str | os.PathLike) -> Iterator[None]:
    """Re-raise a disk-full failure in the block as a :class:`DiskFullError` naming ``path`` (what it writes).

    For writes that are not atomic (an append-only log): the errors of Python's own files name no path."""
    try:
        yield
    except Exception as e:
        if isinstance(e, DiskFullError) and e.filename == str(path):
            raise
        if _is_disk_full(e, Path(path)):
            raise disk_full_error(path) from e
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same directory and ``os.replace``."""
    path = Path(path)
    with names_disk_full(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(
            fd, 0o666 & ~_umask()
        )  # mkstemp makes 0600 files; artefacts should read like any other file
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        fault_point(f"write:{path.parent.name}/{path.name}")
        os.replace(tmp, path)
    except BaseException as e:
        full = _is_disk_full(e, Path(tmp))  # before the unlink gives the temp file's space back
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if full:
            raise disk_full_error(path) from e
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")


def _aside(path: Path) -> Path:
    return path.with_name(f".{path.name}.old")


def restore_interrupted(path: str | os.PathLike) -> None:
    """Put back a directory that :func:`atomic_dir` had moved aside when a kill stopped it before the new one
    was in place (the two renames of a replace are two steps); a no-op otherwise."""
    path = Path(path)
    old = _aside(path)
    if old.is_dir() and not os.path.lexists(path):
        os.replace(old, path)


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp directory beside ``path``; on success it is renamed to ``path`` in one step.

    An existing ``path`` is replaced. On an exception the temp directory is removed, so a reader
    sees either the old directory or the complete new one -- after a kill between the two renames of a replace,
    once :func:`restore_interrupted` has run (this function calls it first, and so do the readers of a training
    run's resume state and of a collection). A full disk raises :class:`DiskFullError` naming ``path``.
    """
    path = Path(path)
    with names_disk_full(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        restore_interrupted(path)
        tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        fault_point(f"write:{path.parent.name}/{path.name}")
        if path.exists():
            old = _aside(path)
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            fault_point(f"swap:{path.parent.name}/{path.name}")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException as e:
        full = _is_disk_full(e, tmp)  # before the removal gives the partial copy's space back
        shutil.rmtree(tmp, ignore_errors=True)
        if full:
            raise disk_full_error(path) from e
        raise


@contextlib.contextmanager
def held_lock(path: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (created if missing) until the block ends, waiting for any
    other holder: processes that fill one output, e.g. studies sharing a workspace, then do it one at a time."""
    path = Path(path)
    with names_disk_full(path):
        path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)  # released when the file closes, also when the process is killed
        yield


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, numpy values, paths and tuples -> plain JSON types."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj
