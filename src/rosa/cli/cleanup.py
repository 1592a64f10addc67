"""What a failed command leaves behind: the one rule every ``rosa`` command that writes output follows.

A command that is *refused* (exit status 2: a bad flag or input, printed as ``error: ...``) removes the output
paths it created from nothing (and the parent directories it made for them, once empty), so the corrected command
starts from a clean slate and the folder looks as before.

It never touches a path that existed before it started: a rerun of a half-finished train, eval or collection keeps
all of its resume state, however that rerun ends, and an existing directory keeps even what the refused command
added inside it (another process may be writing there too; commands check their inputs before writing instead).
And it removes nothing when the command was interrupted (Ctrl-C, a kill), crashed with a traceback, ended with
another status (``rosa run``'s safety stop exits 1 and keeps its log), or was refused only after
:data:`KEEP_AFTER_S` seconds: by then it may have made resumable progress (a disk that filled up hours into a run),
which is worth more than a tidy folder.
"""

from __future__ import annotations

import functools
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import typer

KEEP_AFTER_S = 120.0
REFUSED = 2  # the exit status of `fail` and of click's usage errors

F = TypeVar("F", bound=Callable[..., Any])


def _missing_chain(path: str | os.PathLike) -> list[Path]:
    """``path`` and those of its parents that do not exist yet (what writing ``path`` creates), innermost first;
    empty when ``path`` exists."""
    p = Path(os.path.abspath(path))  # absolute now: the command may change directory
    chain = []
    for q in (p, *p.parents):
        if os.path.lexists(q):
            break
        chain.append(q)
    return chain


def _refused(e: BaseException) -> bool:
    # typer.Exit(2) from `fail`, or a typer.BadParameter raised in a command's body -- but never a full disk,
    # even one a command turned into such an exit: what it wrote is finished or resumable work.
    from rosa.atomic import find_disk_full

    return isinstance(e, Exception) and getattr(e, "exit_code", None) == REFUSED and find_disk_full(e) is None


def _shown(path: Path) -> str:
    rel = os.path.relpath(path)
    return str(path) if rel.startswith("..") else rel


def _remove(chain: list[Path]) -> None:
    """Remove the output ``chain[0]``, then each created parent that is left empty: a parent may have been
    created at the same time by another command writing beside this one (``data/`` for two collections)."""
    out, *parents = chain
    if os.path.lexists(out):
        if out.is_dir() and not out.is_symlink():
            shutil.rmtree(out, ignore_errors=True)
        else:
            out.unlink(missing_ok=True)
    removed = [] if os.path.lexists(out) else [out]
    for parent in parents:
        try:
            parent.rmdir()
        except OSError:  # not empty, or already gone
            break
        removed.append(parent)
    if removed:
        typer.secho(
            f"removed {_shown(removed[-1])}, which this refused command had created",
            dim=True,
            err=True,
        )


@contextmanager
def removed_if_refused(*outputs: str | os.PathLike | None) -> Iterator[None]:
    """Run the ``with`` block; if it is refused within :data:`KEEP_AFTER_S` seconds, remove whichever of
    ``outputs`` did not exist when it started, and the parents made for them that are left empty. ``None`` outputs
    are skipped."""
    t0 = time.monotonic()
    created = [chain for p in outputs if p is not None and (chain := _missing_chain(p))]
    try:
        yield
    except BaseException as e:
        if _refused(e) and time.monotonic() - t0 < KEEP_AFTER_S:
            for chain in created:
                _remove(chain)
        raise


def cleans_up(*params: str) -> Callable[[F], F]:
    """Decorate a command whose parameters ``params`` are output paths with :func:`removed_if_refused`.

    Applied below the ``@app.command`` decorator, so Typer reads the wrapped function's signature."""

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def command(*args: Any, **kwargs: Any) -> Any:
            with removed_if_refused(*(kwargs.get(p) for p in params)):
                return fn(*args, **kwargs)

        command.outputs = params  # type: ignore[attr-defined]  # tests check that every writer declares its outputs
        return command  # type: ignore[return-value]

    return decorate
