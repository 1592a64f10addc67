"""Progress for the person waiting: tqdm bars on a terminal; in a log file (stdout not a terminal, as with
``make demo > log``) a plain line at least every :data:`LOG_EVERY_S` seconds instead.

Why: a bar redraws itself with carriage returns, which a log file keeps as one unreadable line, and a long stage
that prints nothing looks hung.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from tqdm import std
from tqdm.auto import tqdm

LOG_EVERY_S = 30.0
_last_line = [0.0]  # time.monotonic() of the last line written here (a Heartbeat stays quiet after one)


def on_terminal() -> bool:
    """Whether stdout is a terminal (bars) rather than a file or pipe (log lines)."""
    try:
        return sys.stdout.isatty()
    except (AttributeError, ValueError):  # replaced or closed
        return False


def log_line(text: str) -> None:
    """One progress line on stdout, flushed at once (a redirected stdout is block-buffered)."""
    print(text, flush=True)
    _last_line[0] = time.monotonic()


def duration(seconds: float) -> str:
    s = int(seconds)
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


class LogBar:
    """The part of tqdm's interface the stages use, writing a line at the start, then at most every ``every``
    seconds as it advances, and at the end."""

    def __init__(
        self,
        iterable: Iterable[Any] | None = None,
        total: int | None = None,
        initial: int = 0,
        desc: str = "",
        unit: str = "it",
        every: float = LOG_EVERY_S,
    ) -> None:
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.iterable, self.total, self.n, self.desc, self.unit, self.every = (
            iterable,
            total,
            initial,
            desc,
            unit,
            every,
        )
        self.postfix: dict[str, Any] = {}
        self.t0 = time.monotonic()
        self._written = initial
        self._line()

    def _line(self) -> None:
        of = f"/{self.total}" if self.total is not None else ""
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        # tqdm names units in the singular, and its default "it" would read "its".
        unit = "items" if self.unit == "it" else self.unit if self.unit.endswith("s") else self.unit + "s"
        log_line(f"{self.desc}: {self.n}{of} {unit}{extra}, {duration(time.monotonic() - self.t0)}")
        self.last, self._written = time.monotonic(), self.n

    def update(self, n: int = 1) -> None:
        self.n += n
        if time.monotonic() - self.last >= self.every:
            self._line()

    def set_postfix(
        self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kw: Any
    ) -> None:
        self.postfix = {**(ordered_dict or {}), **kw}

    def close(self) -> None:
        if self.n != self._written:
            self._line()

    def __iter__(self) -> Iterator[Any]:
        assert self.iterable is not None, "LogBar: nothing to iterate"
        for x in self.iterable:
            yield x
            self.update(1)
        self.close()

    def __enter__(self) -> LogBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress_bar(iterable: Iterable[Any] | None = None, *, disable: bool = False, **kw: Any) -> Any:
    """``tqdm(iterable, **kw)`` on a terminal, a :class:`LogBar` in a log file, a silent tqdm when ``disable``."""
    # No monitor thread: it takes tqdm's lock every few seconds, and a collection worker forked while it holds the
    # lock would hang at its first bar (the library ones included).
    std.tqdm.monitor_interval = 0
    if disable or on_terminal():
        return tqdm(iterable, disable=disable, **kw)
    keep = ("total", "initial", "desc", "unit")
    return LogBar(iterable, **{k: v for k, v in kw.items() if k in keep})


class Heartbeat:
    """While the ``with`` block runs, in a log file: ``label: status(), elapsed`` whenever no progress line was
    written for ``every`` seconds (a stage that draws no bar of its own, or one whose items take long)."""

    def __init__(
        self, label: str, status: Callable[[], str] | None = None, every: float = LOG_EVERY_S
    ) -> None:
        self.label, self.status, self.every = label, status, every
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(min(self.every, 1.0)):
            if time.monotonic() - max(_last_line[0], t0) < self.every:
                continue
            try:
                said = self.status() if self.status is not None else ""
            except Exception as e:  # a status read off files being written: never let it end the stage
                said = f"(status unavailable: {type(e).__name__})"
            log_line(f"{self.label}: {said or 'running'}, {duration(time.monotonic() - t0)}")

    def __enter__(self) -> Heartbeat:
        if not on_terminal():
            self._thread = threading.Thread(target=self._run, name="rosa-heartbeat", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
