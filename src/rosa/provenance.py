"""Provenance: every artefact says which code, packages and machine made it."""

from __future__ import annotations

import contextlib
import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from rosa import __version__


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
