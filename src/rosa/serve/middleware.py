"""What bounds and guards a request before and while its body is read: admission control (:class:`Admission`),
the body size limit (:class:`BodySizeLimit`) and the API key (:class:`BearerAuth`).

The two middlewares are plain ASGI, so they answer before FastAPI or any route sees the request.
"""

from __future__ import annotations

import hmac
import json
import threading

from rosa.serve.schema import InputError

RETRY_AFTER_S = 1  # what a 503 asks the client to wait: a batch of the xs model takes well under a second


class Admission:
    """Bounds the work the server holds: requests whose body is in and that are not yet answered, the request
    bytes received, and the decoded pixels.

    A request over a bound is answered 503 with ``Retry-After`` instead of queueing without limit. Bytes are
    counted as they arrive and pixels reserved from the image header, before decoding; both are given back once
    the request ends. A request still sending its body holds only the bytes it has sent, never a slot of the
    queue: a stalled client must not starve the policy (the body timeout and the per-address connection cap
    bound how many such clients there are and how long they stay).
    """

    def __init__(self, max_requests: int, max_pixels: int, max_bytes: int) -> None:
        self.max_requests, self.max_pixels, self.max_bytes = (
            int(max_requests),
            int(max_pixels),
            int(max_bytes),
        )
        self.requests = 0
        self.pixels = 0
        self.bytes = 0
        self._lock = threading.Lock()  # the event loop reserves; a TestClient may call from several threads

    def busy(self, declared: int) -> str | None:
        """Why a new request whose body declares ``declared`` bytes would be refused now, or None. Reserves
        nothing: it lets a saturated server refuse a request before reading its body."""
        with self._lock:
            if self.requests >= self.max_requests:
                return f"{self.max_requests} requests in progress"
            if self.bytes + declared > self.max_bytes:
                return f"request bodies in progress would pass {self.max_bytes} bytes"
            return None

    def enter(self) -> str | None:
        """Count a request whose body is in against the queue bound; None, or why not."""
        with self._lock:
            if self.requests >= self.max_requests:
                return f"{self.max_requests} requests in progress"
            self.requests += 1
            return None

    def leave(self) -> None:
        with self._lock:
            self.requests -= 1

    def take_bytes(self, nbytes: int) -> bool:
        with self._lock:
            if self.bytes + nbytes > self.max_bytes:
                return False
            self.bytes += nbytes
            return True

    def give_bytes(self, nbytes: int) -> None:
        with self._lock:
            self.bytes -= nbytes

    def reserve(self, pixels: int) -> bool:
        with self._lock:
            if self.pixels + pixels > self.max_pixels:
                return False
            self.pixels += pixels
            return True

    def release(self, pixels: int) -> None:
        with self._lock:
            self.pixels -= pixels


class Busy(InputError):
    """The server is at its admission bound: 503 with Retry-After (raised before any work is done)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, status=503)


class RequestTooLarge(InputError):
    """Raised from inside ``receive`` once the streamed body passes the limit; answered as 413."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(f"request body exceeds the limit of {max_bytes} bytes", status=413)


class BodySizeLimit:
    """ASGI middleware: refuse bodies over ``max_bytes`` -- from Content-Length up front, and while streaming
    (a chunked upload or a lying Content-Length cannot get past it). With an ``admission``, every chunk is
    counted against its byte budget as it arrives (503 once that is spent) and given back when the request
    ends."""

    def __init__(self, app, max_bytes: int, admission: Admission | None = None) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)
        self.admission = admission

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        cl = headers.get(b"content-length")
        if cl is not None:
            try:
                n = int(cl)
            except ValueError:
                await _send_error(send, 400, f"Content-Length: expected an integer, got {cl!r}")
                return
            if n > self.max_bytes:
                await _send_error(
                    send, 413, f"request body of {n} bytes exceeds the limit of {self.max_bytes}"
                )
                return
        received = 0
        held = 0  # bytes taken from the admission's budget
        started = False

        async def limited_receive():
            nonlocal received, held
            message = await receive()
            if message["type"] == "http.request":
                n = len(message.get("body", b""))
                received += n
                if received > self.max_bytes:
                    raise RequestTooLarge(self.max_bytes)
                if self.admission is not None and n:
                    if not self.admission.take_bytes(n):
                        raise Busy(
                            f"server busy: request bodies in progress would pass {self.admission.max_bytes} "
                            "bytes; retry later"
                        )
                    held += n
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except (RequestTooLarge, Busy) as e:  # raised where no route handler turned it into an answer
            if not started:
                retry = [(b"retry-after", str(RETRY_AFTER_S).encode())] if e.status == 503 else []
                await _send_error(send, e.status, str(e), retry)
        finally:
            if held and self.admission is not None:
                self.admission.give_bytes(held)


async def _send_error(send, status: int, detail: str, headers: list[tuple[bytes, bytes]] = ()) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BearerAuth:
    """ASGI middleware: every request needs ``Authorization: Bearer <key>`` (compared in constant time)."""

    def __init__(self, app, api_key: str) -> None:
        self.app = app
        self.expected = f"Bearer {api_key}".encode()

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        got = dict(scope.get("headers") or []).get(b"authorization", b"")
        if not hmac.compare_digest(got, self.expected):
            what = "missing" if not got else "wrong"
            await _send_error(
                send,
                401,
                f"Authorization: {what} API key; expected the header 'Authorization: Bearer <key>'",
                [(b"www-authenticate", b"Bearer")],
            )
            return
        await self.app(scope, receive, send)
