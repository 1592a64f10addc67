"""Connection limits the ASGI app cannot enforce: uvicorn hands a request to the app only once its headers are
complete, and it waits for those headers forever. :class:`ConnectionGuard` makes uvicorn's h11 protocol

* close a connection whose request line and headers are not in within ``Limits.header_timeout_s`` (measured
  from the connection's opening, or from the first byte of a request on a kept-alive connection, so dribbling a
  byte at a time does not extend it), answering ``408``;
* close a connection whose body is still arriving ``Limits.body_timeout_s`` (plus a grace) after its headers:
  ``/act`` answers such a body ``408`` itself, this catches a body that no route reads;
* refuse, with ``503`` and at once, a connection over ``Limits.max_connections_per_address``.

uvicorn's own ``limit_concurrency`` is left unset on purpose: it counts idle connections and answers ``503`` to
every request past it, so a few hundred half-open sockets would starve the policy.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections import Counter
from http import HTTPStatus
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from rosa.serve.schema import Limits

log = logging.getLogger("rosa.serve")
# /act answers a stalled body 408 at body_timeout_s, timed from when it starts reading; the connection-level
# close comes this much later so that the client gets the 408 rather than a bare close.
BODY_GRACE_S = 2.0
REPORT_EVERY_S = 10.0  # closed and refused connections are logged as one summary line per this many seconds


class ConnectionGuard:
    """The limits and the open connections per client address, shared by every connection of one server.

    ``counts`` totals what it did (``"header_timeout"``, ``"body_timeout"``, ``"refused"``) since it started.
    """

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.open: Counter[str] = Counter()  # client host -> connections open now (refused ones excluded)
        self.counts: Counter[str] = Counter()
        self._unreported: Counter[str] = Counter()
        self._report: asyncio.TimerHandle | None = None

    def protocol_class(self) -> type[asyncio.Protocol]:
        """The class to give uvicorn as ``http=``: the h11 protocol, bound to this guard."""
        return type("GuardedH11Protocol", (GuardedH11Protocol,), {"guard": self})

    def note(self, what: str, loop: asyncio.AbstractEventLoop) -> None:
        # One summary line per period: a flood of slow sockets must not become a flood of log lines.
        self.counts[what] += 1
        self._unreported[what] += 1
        if self._report is None:
            self._report = loop.call_later(REPORT_EVERY_S, self._flush)

    def _flush(self) -> None:
        self._report = None
        what = {
            "header_timeout": f"headers not received within {self.limits.header_timeout_s} s",
            "body_timeout": f"body not received within {self.limits.body_timeout_s} s",
            "refused": f"over {self.limits.max_connections_per_address} connections from one address",
        }
        parts = [f"{n} ({what[k]})" for k, n in sorted(self._unreported.items())]
        self._unreported.clear()
        if parts:
            log.warning("closed connections in the last %.0f s: %s", REPORT_EVERY_S, "; ".join(parts))


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with the limits of :class:`ConnectionGuard` (made by its ``protocol_class``)."""

    guard: ConnectionGuard

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._host: str | None = None  # set once this connection counts against its address's cap
        self._phase: str | None = None  # "headers" or "body" while a deadline runs
        self._deadline: asyncio.TimerHandle | None = None

    # -------------------------------------------------------------------- asyncio.Protocol
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        limits = self.guard.limits
        host = self.client[0] if self.client else None  # None on a Unix socket: nothing to cap
        if host is not None:
            if self.guard.open[host] >= limits.max_connections_per_address:
                self.guard.note("refused", self.loop)
                self._close_with(
                    HTTPStatus.SERVICE_UNAVAILABLE,
                    f"connection refused: {limits.max_connections_per_address} connections from this address "
                    "are open already; reuse one (keep-alive) or retry later",
                )
                return
            self.guard.open[host] += 1
            self._host = host
        self._arm("headers", limits.header_timeout_s)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        if self._host is not None:
            self.guard.open[self._host] -= 1
            if self.guard.open[self._host] <= 0:
                del self.guard.open[self._host]
            self._host = None
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._track()

    # -------------------------------------------------------------------- uvicorn hooks
    def on_response_complete(self) -> None:
        super().on_response_complete()  # may start the next (pipelined) request
        self._track()

    # -------------------------------------------------------------------- deadlines
    def _track(self) -> None:
        """Start, keep or stop the deadline for where the client's side of the exchange stands."""
        if self.transport.is_closing():
            self._disarm()
            return
        state = self.conn.their_state
        if state is h11.IDLE:
            if self.conn.trailing_data[0]:  # part of a request line or headers is in
                if self._phase != "headers":  # the first byte starts the clock; later bytes do not reset it
                    self._arm("headers", self.guard.limits.header_timeout_s)
            elif self._phase == "body":
                self._disarm()
            # An idle kept-alive connection (nothing in) is left to uvicorn's keep-alive timeout.
        elif state is h11.SEND_BODY:
            if self._phase != "body":
                self._arm("body", self.guard.limits.body_timeout_s + BODY_GRACE_S)
        else:  # the request is in (DONE, MUST_CLOSE) or the connection is over
            self._disarm()

    def _arm(self, phase: str, seconds: float) -> None:
        self._disarm()
        self._phase = phase
        self._deadline = self.loop.call_later(seconds, self._expired, phase)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
        self._deadline, self._phase = None, None

    def _expired(self, phase: str) -> None:
        self._deadline, self._phase = None, None
        if self.transport.is_closing():
            return
        state = self.conn.their_state
        if phase == "headers" and state is h11.IDLE:
            self.guard.note("header_timeout", self.loop)
            self._close_with(
                HTTPStatus.REQUEST_TIMEOUT,
                f"request headers not received within {self.guard.limits.header_timeout_s} s",
            )
        elif phase == "body" and state is h11.SEND_BODY:
            self.guard.note("body_timeout", self.loop)
            self.transport.close()  # mid-request: the app (if still running) sees a disconnect

    def _close_with(self, status: HTTPStatus, detail: str) -> None:
        """Answer outside h11 (no request was parsed, so h11 has nothing to answer) and close."""
        body = json.dumps({"detail": detail}).encode()
        head = (
            f"HTTP/1.1 {status.value} {status.phrase}\r\ncontent-type: application/json\r\n"
            f"content-length: {len(body)}\r\nconnection: close\r\n"
        )
        if status == HTTPStatus.SERVICE_UNAVAILABLE:
            head += "retry-after: 1\r\n"
        self.transport.write(head.encode() + b"\r\n" + body)
        self.transport.close()
