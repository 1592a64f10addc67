"""Slow clients against the real server (uvicorn on a loopback port, a tiny policy): connections that never
finish their headers or their body are closed within the timeouts, one address holds at most its cap of
connections, and none of it keeps another client from ``/act``.

Every bound below is on *when* the server closes a socket, with a wide margin for a loaded machine; nothing
times how fast the server is.
"""

from __future__ import annotations

import resource
import selectors
import socket
import threading
import time

import httpx
import numpy as np
import pytest

from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig
from rosa.serve.connections import BODY_GRACE_S
from rosa.serve.schema import Limits, encode_image
from rosa.serve.server import uvicorn_options
from tests.serve.conftest import FakePolicy

HEADER_TIMEOUT_S = 5
BODY_TIMEOUT_S = 6
CAP = 60  # connections per address
MAX_QUEUE = 4  # fewer than the stalled bodies below: were they counted, /act would answer 503
MARGIN_S = 15.0  # how late a close may come on a loaded machine
SLOW = "127.0.0.1"  # the slow sockets' address
OTHER = "127.0.0.2"  # a well-behaved client on another loopback address (the cap is per address)

PARTIAL_HEADERS = b"POST /act HTTP/1.1\r\nHost: t\r\nContent-Type: applic"
STALLED_BODY = (
    b"POST /act HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\nContent-Length: 1000\r\n\r\n"
    b'{"image": '
)


@pytest.fixture(scope="module")
def server():
    import uvicorn

    limits = Limits(
        header_timeout_s=HEADER_TIMEOUT_S,
        body_timeout_s=BODY_TIMEOUT_S,
        max_connections_per_address=CAP,
        max_queue=MAX_QUEUE,
    )
    config = ServerConfig(port=0, limits=limits)
    app = create_app(FakePolicy(), config)
    srv = uvicorn.Server(uvicorn.Config(app, **uvicorn_options(app, config), log_level="warning"))
    thread = threading.Thread(target=srv.run, name="uvicorn-under-test", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not srv.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the server did not start"
        time.sleep(0.05)
    port = srv.servers[0].sockets[0].getsockname()[1]
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=5, source_address=(OTHER, 0)):
            pass
    except OSError as e:
        srv.should_exit = True
        thread.join(30)
        pytest.skip(f"cannot connect from {OTHER} ({e}): the test needs a second loopback address")
    yield app, port
    srv.should_exit = True
    thread.join(30)


def _client(port: int) -> httpx.Client:
    transport = httpx.HTTPTransport(local_address=OTHER)
    return httpx.Client(base_url=f"http://127.0.0.1:{port}", transport=transport, timeout=60)


def _act(c: httpx.Client) -> httpx.Response:
    png = encode_image(np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8))
    return c.post("/act", files={"image": ("x.png", png, "image/png")}, data={"instruction": "pick"})


def _until(predicate, what: str, seconds: float = MARGIN_S) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():
        assert time.monotonic() < deadline, f"gave up waiting for {what}"
        time.sleep(0.02)


def _wait_closed(
    socks: dict[socket.socket, float], seconds: float
) -> dict[socket.socket, tuple[float, bytes]]:
    """Read every socket until the server closes it: ``{sock: (seconds since it opened, bytes received)}``;
    sockets still open after ``seconds`` are left out."""
    sel = selectors.DefaultSelector()
    got: dict[socket.socket, bytearray] = {}
    for s in socks:
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        got[s] = bytearray()
    closed: dict[socket.socket, tuple[float, bytes]] = {}
    deadline = time.monotonic() + seconds
    while len(closed) < len(socks) and time.monotonic() < deadline:
        for key, _ in sel.select(timeout=0.2):
            s = key.fileobj
            try:
                data = s.recv(65536)
            except BlockingIOError:
                continue
            except OSError:  # reset: closed with our bytes unread
                data = b""
            if data:
                got[s] += data
                continue
            closed[s] = (time.monotonic() - socks[s], bytes(got[s]))
            sel.unregister(s)
    sel.close()
    return closed


def test_slow_sockets_are_closed_and_do_not_starve_act(server):
    app, port = server
    guard, admission = app.state.connections, app.state.admission
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    n = min(200, (soft - 100) // 2)  # each socket is two descriptors here: the client's and the server's
    if n < CAP + 20:
        pytest.skip(f"the open-file limit ({soft}) leaves too few sockets")
    kinds = ["headers", "nothing", "headers", "body"]  # a quarter send nothing, a quarter stall on the body
    socks: dict[socket.socket, float] = {}
    kind: dict[socket.socket, str] = {}
    refused_early = 0
    try:
        for i in range(n):
            s = socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(SLOW, 0))
            socks[s], kind[s] = time.monotonic(), kinds[i % 4]
            try:
                if kind[s] == "headers":
                    s.sendall(PARTIAL_HEADERS)
                elif kind[s] == "body":
                    s.sendall(STALLED_BODY)
            except OSError:  # over the cap, closed already
                refused_early += 1
        _until(
            lambda: guard.counts["refused"] == n - CAP and guard.open.get(SLOW) == CAP,
            "the server to hold the cap and refuse the rest",
        )
        admitted, refused = list(socks)[:CAP], list(socks)[CAP:]  # accepted in the order they connected
        closed = _wait_closed({s: socks[s] for s in refused}, MARGIN_S)
        assert len(closed) == len(refused), "a connection over the cap was left open"
        for _, data in closed.values():  # refused at once (503, or a reset), not left to a timeout (408)
            assert not data or data.startswith(b"HTTP/1.1 503"), data[:80]
        stalled = sum(kind[s] == "body" for s in admitted)
        assert stalled > MAX_QUEUE
        # The stalled bodies arrived with the first CAP connections; wait for their bytes to be in.
        _until(lambda: admission.bytes >= stalled * len(b'{"image": '), "the stalled bodies' first bytes")

        with _client(port) as c:
            assert guard.open.get(SLOW) == CAP  # the slow sockets are all still held while /act runs
            r = _act(c)
            assert r.status_code == 200, r.text
            assert c.get("/health").status_code == 200
        assert admission.requests == 0  # the stalled bodies never held a slot of the queue

        # The cap is per address: another connection from the slow address is refused at once.
        try:
            r = httpx.get(f"http://127.0.0.1:{port}/health", timeout=10)
            assert r.status_code == 503 and "connections from this address" in r.json()["detail"]
        except httpx.TransportError:
            pass  # refused before the request was read: the close may arrive as a reset

        closed = _wait_closed({s: socks[s] for s in admitted}, BODY_TIMEOUT_S + BODY_GRACE_S + MARGIN_S)
        assert len(closed) == CAP, f"{CAP - len(closed)} slow sockets were never closed"
        for s in admitted:
            after, data = closed[s]
            if kind[s] == "body":  # /act answers the stalled body 408, then the connection is closed
                assert data.startswith(b"HTTP/1.1 408"), data[:80]
                assert BODY_TIMEOUT_S - 0.5 <= after <= BODY_TIMEOUT_S + BODY_GRACE_S + MARGIN_S
            else:
                assert data.startswith(b"HTTP/1.1 408") and b"headers" in data, data[:80]
                assert HEADER_TIMEOUT_S - 0.5 <= after <= HEADER_TIMEOUT_S + MARGIN_S
        assert guard.counts["header_timeout"] >= sum(kind[s] != "body" for s in admitted)
        _until(lambda: not guard.open, "every closed connection to be released")
        assert admission.requests == 0 and admission.bytes == 0
    finally:
        for s in socks:
            s.close()


def _read_response(s: socket.socket) -> bytes:
    data = b""
    while b"\r\n\r\n" not in data:
        data += s.recv(65536)
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":")[1]) for line in head.split(b"\r\n") if line.lower().startswith(b"content-length")
    )
    while len(body) < length:
        body += s.recv(65536)
    return head


def _dribble_until_closed(s: socket.socket, payload: bytes, seconds: float) -> tuple[float, bytes]:
    """Send ``payload`` a byte every 0.2 s (never all of it) until the server closes; (seconds, bytes got)."""
    s.setblocking(False)
    t0, got = time.monotonic(), b""
    for i in range(int(seconds / 0.2)):
        try:
            s.send(payload[i % len(payload) : i % len(payload) + 1])
        except OSError:
            return time.monotonic() - t0, got
        until = time.monotonic() + 0.2  # read what came before sending more: a reset could discard it
        while time.monotonic() < until:
            try:
                data = s.recv(65536)
            except BlockingIOError:
                time.sleep(0.02)
                continue
            except OSError:
                return time.monotonic() - t0, got
            if not data:
                return time.monotonic() - t0, got
            got += data
    raise AssertionError(f"the server kept a dribbling connection open for {seconds} s")


def test_a_kept_alive_connection_must_finish_its_next_request_in_time(server):
    """After a response, the next request's headers get the same deadline from their first byte, and sending
    one byte at a time does not extend it."""
    _, port = server
    with socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(OTHER, 0)) as s:
        s.sendall(b"GET /health HTTP/1.1\r\nHost: t\r\n\r\n")
        assert _read_response(s).startswith(b"HTTP/1.1 200")
        after, got = _dribble_until_closed(s, b"GET /health HTTP/1.1\r\nHost: t\r\nX-Slow: ", 60)
    assert HEADER_TIMEOUT_S - 0.5 <= after <= HEADER_TIMEOUT_S + MARGIN_S
    assert got.startswith(b"HTTP/1.1 408")


def test_a_body_no_route_reads_is_cut_off(server):
    """A route that answers without reading the body (here 405) leaves the body to arrive; one dribbled
    forever is cut off at the body timeout (uvicorn alone would wait as long as bytes keep coming)."""
    _, port = server
    with socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(OTHER, 0)) as s:
        s.sendall(b"POST /health HTTP/1.1\r\nHost: t\r\nContent-Length: 100000\r\n\r\nx")
        assert _read_response(s).startswith(b"HTTP/1.1 405")
        after, _ = _dribble_until_closed(s, b"x", 60)
    assert after <= BODY_TIMEOUT_S + BODY_GRACE_S + MARGIN_S
