"""Atomic writes and provenance: nothing half-written is ever visible, every artefact says where it came from, and
no worker process keeps writing after the process that started it was killed."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def die_with_parent(parent: int | None = None) -> None:
    """Make this (child) process die when its parent does: Linux's ``PR_SET_PDEATHSIG`` with SIGKILL.

    Why: a killed ``rosa demo`` must not leave its stage processes (rosa.experiments.concurrent) behind, training or
    evaluating into the workspace beside the rerun that resumes those stages. A ``multiprocessing`` Process does not
    die with its parent by itself (a Pool's workers do). ``parent``: the pid expected as parent (default: the
    current one); if it is already gone, this process exits at once. Elsewhere than Linux only that check is done.
    """
    import signal
    import sys

    parent = os.getppid() if parent is None else parent
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same directory and ``os.replace``."""
    path = Path(path)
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
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, sort_keys=False) + "\n")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp directory beside ``path``; on success it is renamed to ``path`` in one step.

    An existing ``path`` is replaced. On an exception the temp directory is removed, so a reader
    sees either the old directory or the complete new one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, numpy values, paths and tuples -> plain JSON types."""
    import numpy as np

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


@functools.cache
def git_commit() -> str:
    """The git commit of the source tree, with ``-dirty`` when it has changes; ``unknown`` outside git.

    Read once per process: the code a process runs is what it imported, so a long job must not record a
    commit made while it ran. ``rosa`` reads it as the CLI starts (rosa.cli.app).
    """
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


@functools.cache
def _mesa_version() -> str | None:
    """Debian's Mesa package version (it renders every camera image here), or None where dpkg has no Mesa."""
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f=${Version}", "libgl1-mesa-dri"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else None


def provenance() -> dict[str, str]:
    """Package version, git commit and the machine, recorded beside every artefact.

    The machine is recorded because float kernels differ between CPU models and library builds, and Mesa's
    software rasteriser draws every camera image, so the same config and seed may train a different policy
    elsewhere: one 20-demo baseline scored 4.0 % on one machine and 5.3 % on a fresh one.
    """
    from importlib import metadata

    from rosa import __version__

    out = {
        "rosa_version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
        "cpu": _cpu_model(),
    }
    for lib in ("torch", "numpy", "mujoco", "transformers"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[f"{lib}_version"] = metadata.version(lib)
    if mesa := _mesa_version():
        out["mesa_version"] = mesa
    return out
