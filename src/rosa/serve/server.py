"""HTTP policy server (FastAPI + uvicorn): ``POST /act`` -> 7-DoF action, ``GET /health`` -> model info + Bounds.

The wire format is defined once, in :mod:`rosa.serve.schema`. Bad input never reaches the policy and never
kills the server: it is answered with a 4xx and a message naming the field and what was expected.

Inference runs on one dedicated worker thread (:class:`BatchingPredictor`) so the event loop stays free to
parse and reject requests while the model works, and so that a non-thread-safe model is only ever called
from one thread. With ``max_batch > 1`` requests that arrive together are run as one batch.

What the app cannot see -- connections that never finish their headers, bodies no route reads, too many
connections from one address -- is bounded at the connection, by :mod:`rosa.serve.connections`;
:func:`uvicorn_options` wires it in.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hmac
import ipaddress
import json
import logging
import queue
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError
from starlette.formparsers import MultiPartParser
from starlette.requests import ClientDisconnect

from rosa.core import Bounds, Policy, check_pose
from rosa.serve.schema import (
    ACT_PATH,
    DEFAULT_LIMITS,
    HEALTH_PATH,
    IMAGE_FIELD,
    INSTRUCTION_FIELD,
    ActRequest,
    ActResponse,
    BoundsModel,
    ErrorResponse,
    HealthResponse,
    InputError,
    Limits,
    base64_image_bytes,
    check_instruction,
    decode_probed,
    probe_image,
)

log = logging.getLogger("rosa.serve")
T = TypeVar("T")
RETRY_AFTER_S = 1  # what a 503 asks the client to wait: a batch of the xs model takes well under a second


@dataclass(frozen=True)
class ServerConfig:
    host: str = (
        "127.0.0.1"  # loopback by default: a policy server drives a robot, don't expose it by accident
    )
    port: int = 8000
    max_batch: int = 1  # >1 groups concurrent requests into one policy call
    batch_wait_ms: float = 2.0  # how long the worker waits for more requests to fill a batch
    limits: Limits = DEFAULT_LIMITS
    api_key: str | None = None  # when set, every request needs "Authorization: Bearer <key>"
    verbose_health: bool = (
        False  # /health adds paths, provenance (git commit, CPU) and the policy's describe()
    )

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f"port: expected an integer in [0, 65535], got {self.port!r}")
        if isinstance(self.max_batch, bool) or not isinstance(self.max_batch, int) or self.max_batch < 1:
            raise ValueError(f"max_batch: expected an integer >= 1, got {self.max_batch!r}")
        if not 0.0 <= float(self.batch_wait_ms) <= 1000.0:
            raise ValueError(f"batch_wait_ms: expected a number in [0, 1000], got {self.batch_wait_ms!r}")
        if self.api_key is not None and not self.api_key.strip():
            raise ValueError("api_key: expected a non-empty key (or none at all)")


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def exposure_warning(config: ServerConfig) -> str | None:
    """A warning when the server is reachable from other machines without a key (it drives a robot)."""
    if config.api_key is None and not is_loopback(config.host):
        return (
            f"binding {config.host}, reachable from other machines, without --api-key: anyone who can reach "
            "this port can drive the robot behind it"
        )
    return None


def policy_warnings(policy: Policy) -> list[str]:
    """Why a policy may be unfit to drive a robot, for ``/health`` and the ``rosa serve`` banner."""
    b = policy_bounds(policy)
    if b is not None and "placeholder" in (b.source or ""):
        return [
            f"the action bounds are placeholders ({b.source!r}, not fitted to any robot's data): this "
            "checkpoint is pretrained only; fine-tune it before driving a robot"
        ]
    return []


# --------------------------------------------------------------------------- policy introspection
def policy_bounds(policy: Policy) -> Bounds | None:
    """The Bounds a policy decodes with, if it exposes them (on itself, its ``tokenizer`` or its ``processor``)."""
    for holder in (policy, getattr(policy, "tokenizer", None), getattr(policy, "processor", None)):
        b = getattr(holder, "bounds", None)
        if isinstance(b, Bounds):
            return b
    return None


def _action_tokenizer(policy: Policy):
    for tok in (
        getattr(policy, "tokenizer", None),
        getattr(getattr(policy, "processor", None), "action_tokenizer", None),
    ):
        if tok is not None and callable(getattr(tok, "encode", None)) and hasattr(tok, "bins"):
            return tok
    return None


def describe_policy(policy: Policy, source: str = "", extra: dict | None = None) -> dict[str, Any]:
    """A JSON-safe description for ``/health``: class, source path, bins, device and whatever the policy reports."""
    from rosa.atomic import to_jsonable

    info: dict[str, Any] = {"class": type(policy).__name__, "source": source}
    tok = _action_tokenizer(policy)
    if tok is not None:
        info["bins"] = int(tok.bins)
    if getattr(policy, "device", None) is not None:
        info["device"] = str(policy.device)
    info.update(to_jsonable(extra or {}))
    describe = getattr(policy, "describe", None)
    if callable(describe):
        try:
            info.update(to_jsonable(describe()))
        except Exception as e:  # a broken describe() must not take /health down
            info["describe_error"] = str(e)
    return info


def predict_with_tokens(policy: Policy, images: list[np.ndarray], instructions: list[str]):
    """``(actions (B, 7) float32, bins (B, 7) int64 | None)``.

    A VLA that exposes ``predict_bins`` (and ``processor.decode_bins``) gives the bins it actually decoded;
    otherwise, when it has an action tokenizer, the actions are re-encoded (exact for bin-decoded values).
    """
    proc = getattr(policy, "processor", None)
    if callable(getattr(policy, "predict_bins", None)) and callable(getattr(proc, "decode_bins", None)):
        bins = np.asarray(policy.predict_bins(images, instructions), dtype=np.int64).reshape(len(images), 7)
        actions = np.asarray(proc.decode_bins(bins)).reshape(len(images), -1)
        return check_pose(actions, "policy output").reshape(-1, 7), bins
    if len(images) == 1:
        out = policy.predict(images[0], instructions[0])
    else:
        out = policy.predict(images, instructions)
    actions = check_pose(np.asarray(out).reshape(len(images), -1), "policy output").reshape(-1, 7)
    tok = _action_tokenizer(policy)
    bins = None if tok is None else np.asarray(tok.encode(actions), dtype=np.int64).reshape(-1, 7)
    return actions, bins


# --------------------------------------------------------------------------- inference worker
@dataclass
class _Job:
    image: np.ndarray
    instruction: str
    future: concurrent.futures.Future


class BatchingPredictor:
    """Runs ``policy.predict`` on one worker thread; with ``max_batch > 1`` it batches same-size images."""

    def __init__(self, policy: Policy, max_batch: int = 1, batch_wait_ms: float = 2.0) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch: expected an integer >= 1, got {max_batch}")
        self.policy = policy
        self.max_batch = int(max_batch)
        self.batch_wait_s = max(0.0, batch_wait_ms) / 1000.0
        self._queue: queue.Queue[_Job | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Start the worker thread if it is not running (idempotent; an app may go through several lifespans)."""
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="rosa-policy-worker", daemon=True)
                self._thread.start()

    def submit(self, image: np.ndarray, instruction: str) -> concurrent.futures.Future:
        """Returns a future resolving to ``(action float32 (7,), tokens int64 (7,) | None, seconds)``."""
        self.start()
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put(_Job(image, instruction, fut))
        return fut

    def close(self) -> None:
        with self._lock:
            thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive():
            self._queue.put(None)
            thread.join(timeout=30.0)

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            jobs = [job]
            deadline = time.perf_counter() + self.batch_wait_s
            while len(jobs) < self.max_batch:
                try:
                    nxt = self._queue.get(timeout=max(0.0, deadline - time.perf_counter()))
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)  # finish this batch, then stop
                    break
                jobs.append(nxt)
            # Only same-shape images go in one policy call; a policy is not required to batch mixed sizes.
            groups: dict[tuple[int, ...], list[_Job]] = {}
            for j in jobs:
                groups.setdefault(j.image.shape, []).append(j)
            for group in groups.values():
                self._predict(group)

    def _predict(self, jobs: list[_Job]) -> None:
        t0 = time.perf_counter()
        try:
            actions, tokens = predict_with_tokens(
                self.policy, [j.image for j in jobs], [j.instruction for j in jobs]
            )
        except Exception as e:
            if len(jobs) == 1:  # the policy failed on this request alone; the worker lives on
                jobs[0].future.set_exception(e)
                return
            # One bad request must not fail its batch-mates: rerun each alone, so only the culprit fails.
            for j in jobs:
                self._predict([j])
            return
        dt = time.perf_counter() - t0
        for i, j in enumerate(jobs):
            j.future.set_result((actions[i], None if tokens is None else tokens[i], dt))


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


# --------------------------------------------------------------------------- request size limit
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


# --------------------------------------------------------------------------- the app
_ACT_OPENAPI = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": [IMAGE_FIELD, INSTRUCTION_FIELD],
                    "properties": {
                        IMAGE_FIELD: {
                            "type": "string",
                            "format": "binary",
                            "description": "PNG or JPEG file",
                        },
                        INSTRUCTION_FIELD: {"type": "string"},
                    },
                }
            },
            "application/json": {"schema": {"$ref": "#/components/schemas/ActRequest"}},
        },
    }
}


def instruction_checker(policy: Policy) -> Callable[[str], None]:
    """What the policy itself refuses in an instruction, checked before the request is queued: reserved token
    strings (``<image>``, ``<act_N>``, special tokens) and, for a VLA, a prompt past the model's context."""
    from rosa.model.text import find_reserved, reserved_strings

    proc = getattr(policy, "processor", None)
    reserved = reserved_strings(getattr(proc, "tokenizer", None))
    own_check = getattr(policy, "check_instruction", None)

    def check(text: str) -> None:
        if (found := find_reserved(text, reserved)) is not None:
            raise InputError(
                f"instruction: contains the reserved token {found!r}; expected plain text (the image "
                "placeholder, action tokens and special tokens cannot be sent as text)"
            )
        if callable(own_check):
            try:
                own_check(text)
            except ValueError as e:
                msg = str(e)
                raise InputError(msg if msg.startswith("instruction") else f"instruction: {msg}") from None

    return check


def create_app(
    policy: Policy, config: ServerConfig = ServerConfig(), source: str = "", info: dict | None = None
) -> FastAPI:
    """A FastAPI app serving ``policy``. ``source`` (the run directory) and ``info`` are reported by ``/health``
    only with ``config.verbose_health`` (they name paths, the git commit and the machine)."""
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(
            f"create_app: expected a Policy with predict(image, instruction), got {type(policy).__name__}"
        )
    limits = config.limits
    predictor = BatchingPredictor(policy, config.max_batch, config.batch_wait_ms)
    admission = Admission(limits.max_queue, limits.max_pending_pixels, limits.max_pending_bytes)
    check_text = instruction_checker(policy)
    bounds = policy_bounds(policy)
    if config.verbose_health:
        model_info = describe_policy(policy, source, info)
    else:
        model_info = {"class": type(policy).__name__}
        tok = _action_tokenizer(policy)
        if tok is not None:
            model_info["bins"] = int(tok.bins)
    health = HealthResponse(
        model=model_info,
        bounds=None
        if bounds is None
        else BoundsModel(**{k: v for k, v in bounds.to_dict().items() if k != "extra"}),
        limits=asdict(limits),
        max_batch=config.max_batch,
        warnings=policy_warnings(policy),
    )

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        predictor.start()
        yield
        predictor.close()

    app = FastAPI(
        title="rosa policy server",
        version=_version(),
        description="Image + instruction -> 7-DoF action [x, y, z, roll, pitch, yaw, gripper] (see rosa.core).",
        lifespan=lifespan,
    )
    app.add_middleware(BodySizeLimit, max_bytes=limits.max_request_bytes, admission=admission)
    if config.api_key is not None:
        app.add_middleware(
            BearerAuth, api_key=config.api_key
        )  # added last = runs first: before any body is read
    app.state.predictor = predictor
    app.state.policy = policy
    app.state.admission = admission

    @app.exception_handler(InputError)
    async def _input_error(_request: Request, exc: InputError) -> JSONResponse:
        headers = {"Retry-After": str(RETRY_AFTER_S)} if exc.status in (429, 503) else None
        return JSONResponse(status_code=exc.status, content={"detail": str(exc)}, headers=headers)

    @app.get(HEALTH_PATH, response_model=HealthResponse)
    async def get_health() -> HealthResponse:
        return health

    @app.post(
        ACT_PATH,
        response_model=ActResponse,
        responses={c: {"model": ErrorResponse} for c in (400, 401, 408, 413, 415, 422, 500, 503)},
        openapi_extra=_ACT_OPENAPI,
    )
    async def act(request: Request) -> ActResponse:
        # A saturated server refuses before reading the body, while that costs next to nothing. The request is
        # counted against the queue only once its body is in (the middleware counts the bytes as they come),
        # so a client that stalls on its body holds no slot the policy needs.
        declared = request.headers.get("content-length", "")
        if (why := admission.busy(int(declared) if declared.isdigit() else 0)) is not None:
            raise Busy(f"server busy: {why}; retry later")
        entered = False
        reserved = 0
        try:
            # The body is parsed here rather than by FastAPI's signature so that one endpoint can take both
            # multipart uploads and JSON, each with our own messages.
            img, instruction = await _parse_act(request, limits)
            check_text(instruction)
            if (why := admission.enter()) is not None:
                raise Busy(f"server busy: {why}; retry later")
            entered = True
            w, h = img.size
            if not admission.reserve(w * h):
                raise Busy(
                    f"server busy: decoded images in progress would pass {admission.max_pixels} pixels; "
                    "retry later"
                )
            reserved = w * h
            image = decode_probed(img)
            fut = predictor.submit(image, instruction)
            try:
                action, tokens, dt = await asyncio.wrap_future(fut)
            except Exception as e:
                log.error("policy failed on one request: %s: %s", type(e).__name__, e)
                return JSONResponse(
                    status_code=500, content={"detail": f"policy failed: {type(e).__name__}: {e}"}
                )
        except ClientDisconnect:
            # Nothing to answer; one line instead of the framework's traceback.
            client = request.client
            log.warning("client %s disconnected before its request was read", client and client.host)
            return Response(status_code=499)
        finally:
            if entered:
                admission.leave()
            if reserved:
                admission.release(reserved)
        return ActResponse(
            action=[float(v) for v in action],
            tokens=None if tokens is None else [int(t) for t in tokens],
            latency_ms=dt * 1000.0,
        )

    # Make ActRequest part of the schema's components, since /act's body is documented by reference.
    original_openapi = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = original_openapi()
            comps = schema.setdefault("components", {}).setdefault("schemas", {})
            comps.setdefault("ActRequest", ActRequest.model_json_schema())
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
    return app


def json_depth(raw: bytes, chunk: int = 1 << 20) -> int:
    """An upper bound on the ``[``/``{`` nesting the JSON parser reaches on ``raw`` (UTF-8), without parsing
    (the parser recurses once per level). Exact for valid JSON; for invalid JSON the parser stops at the first
    error, and before it every backslash is inside a string, so the escape logic below holds there. Runs in
    ``chunk``-byte pieces, so a 16 MB body costs a few MB of scratch, not hundreds."""
    if raw.count(b"[") + raw.count(b"{") <= 1:
        return min(1, raw.count(b"[") + raw.count(b"{"))
    depth = best = 0
    inside = 0  # 1 while inside a string at the chunk boundary
    run_in = 0  # backslashes right before the chunk
    for start in range(0, len(raw), chunk):
        b = np.frombuffer(raw, dtype=np.uint8, count=min(chunk, len(raw) - start), offset=start)
        idx = np.arange(len(b), dtype=np.int32)
        last_plain = np.maximum.accumulate(np.where(b == ord("\\"), -1, idx))  # last non-backslash <= i
        run = np.empty(len(b), dtype=np.int32)  # backslashes right before i: an odd run escapes a quote
        run[0] = run_in
        prev = last_plain[:-1]
        run[1:] = idx[:-1] - prev + np.where(prev < 0, run_in, 0)
        quotes = np.cumsum((b == ord('"')) & (run % 2 == 0), dtype=np.int32)
        outside = (quotes + inside) % 2 == 0  # brackets inside strings do not nest
        step = ((b == ord("[")) | (b == ord("{"))).astype(np.int32) - ((b == ord("]")) | (b == ord("}")))
        level = np.cumsum(np.where(outside, step, 0), dtype=np.int32) + depth
        best, depth = max(best, int(level.max())), int(level[-1])
        inside = int((quotes[-1] + inside) % 2)
        run_in = len(b) - 1 - int(last_plain[-1]) if last_plain[-1] >= 0 else run_in + len(b)
    return best


class _LongNumber:
    """Stands in for a JSON number with too many digits: never converted, and refused by the schema as the
    wrong type for its field (so the message names the field)."""

    def __init__(self, digits: int) -> None:
        self.digits = digits


def _loads(raw: bytes, limits: Limits) -> Any:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(
            f"body: not valid UTF-8 at byte {e.start}; expected UTF-8 JSON", status=400
        ) from None
    depth = json_depth(raw)
    if depth > limits.max_json_depth:
        raise InputError(
            f"body: JSON nested {depth} levels deep; expected at most {limits.max_json_depth} "
            "(the body is one flat object)",
            status=400,
        )

    def number(s: str) -> Any:
        return _LongNumber(len(s)) if len(s) > limits.max_number_digits else int(s)

    def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in pairs:
            if k in out:
                raise InputError(f"{k[:40]!r}: given twice; expected each field once", status=400)
            out[k] = v
        return out

    try:
        return json.loads(
            text,
            parse_int=number,
            parse_float=lambda s: _LongNumber(len(s)) if len(s) > limits.max_number_digits else float(s),
            object_pairs_hook=unique_keys,
        )
    except json.JSONDecodeError as e:
        raise InputError(f"body: malformed JSON ({e})", status=400) from None
    except RecursionError:  # the depth check above should make this unreachable; a 4xx all the same
        raise InputError("body: JSON nested too deeply", status=400) from None


def _validation_message(e: ValidationError) -> str:
    parts = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"])
        parts.append(f"{loc}: {err['msg']}" if loc else err["msg"])
    return "; ".join(parts)


async def _within(awaitable: Awaitable[T], limits: Limits) -> T:
    """Await the body, or 408 once ``limits.body_timeout_s`` has passed (a stalled upload holds a slot)."""
    try:
        return await asyncio.wait_for(awaitable, timeout=limits.body_timeout_s)
    except TimeoutError:
        raise InputError(
            f"body: not received within {limits.body_timeout_s} s; expected the whole body promptly",
            status=408,
        ) from None


class _StrictMultiPartParser(MultiPartParser):
    """Starlette's parser, except that each part is checked as soon as its headers are in: only ``image`` (a
    file) and ``instruction`` (text), each at most once (Starlette keeps repeats and the form would silently use
    one of them); and a text field that is not UTF-8 is refused (Starlette would decode it as Latin-1 without a
    word, and the policy would see mojibake)."""

    def on_headers_finished(self) -> None:
        super().on_headers_finished()
        part = self._current_part
        name = part.field_name
        if name not in (IMAGE_FIELD, INSTRUCTION_FIELD):
            kind = "file" if part.file is not None else "text field"
            raise InputError(
                f"multipart field {name[:40]!r}: unexpected {kind}; expected only '{IMAGE_FIELD}' (file) and "
                f"'{INSTRUCTION_FIELD}' (text)"
            )
        if any(seen == name for seen, _ in self.items):  # earlier parts are in items once they end
            raise InputError(f"multipart field {name!r}: given twice; expected each field once", status=400)
        if name == IMAGE_FIELD and part.file is None:
            raise InputError(f"multipart field '{IMAGE_FIELD}': expected a PNG or JPEG file upload, got text")
        if name == INSTRUCTION_FIELD and part.file is not None:
            raise InputError(f"multipart field '{INSTRUCTION_FIELD}': expected a text field, got a file")

    def on_part_end(self) -> None:
        part = self._current_part
        if part.file is None:
            try:
                bytes(part.data).decode("utf-8")
            except UnicodeDecodeError as e:
                raise InputError(
                    f"multipart field {part.field_name[:40]!r}: not valid UTF-8 at byte {e.start}; "
                    "expected UTF-8 text"
                ) from None
        super().on_part_end()


async def _parse_act(request: Request, limits: Limits) -> tuple[Any, str]:
    """The lazily opened image (header checked, not decoded) and the checked instruction, or InputError."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "application/json":
        payload = _loads(await _within(request.body(), limits), limits)
        if not isinstance(payload, dict):
            raise InputError(
                f"body: expected a JSON object {{'image': <base64 PNG/JPEG>, 'instruction': <str>}}, "
                f"got {type(payload).__name__}"
            )
        try:
            req = ActRequest.model_validate(payload)
        except ValidationError as e:
            raise InputError(
                f"body: {_validation_message(e)} (expected {{'image': <base64 PNG/JPEG>, 'instruction': <str>}})"
            ) from None
        instruction = check_instruction(req.instruction, limits)
        return probe_image(base64_image_bytes(req.image, limits), limits), instruction
    if ctype == "multipart/form-data":
        try:
            # The parser refuses a second part of either kind, naming it, before Starlette's counts (a
            # backstop) could refuse it without a name.
            async with contextlib.aclosing(request.stream()) as stream:
                parser = _StrictMultiPartParser(request.headers, stream, max_files=2, max_fields=2)
                form = await _within(parser.parse(), limits)
        except (RequestTooLarge, ClientDisconnect, InputError):
            raise
        except Exception as e:  # python-multipart / starlette parse errors
            raise InputError(f"body: malformed multipart form ({e})", status=400) from None
        try:
            # Names, kinds and repeats were checked part by part; what is left is a missing part.
            upload = form.get(IMAGE_FIELD)
            if upload is None or isinstance(upload, str):
                raise InputError(
                    f"multipart field '{IMAGE_FIELD}': missing; expected a PNG or JPEG file upload"
                )
            text = form.get(INSTRUCTION_FIELD, "")
            if not isinstance(text, str):
                raise InputError(f"multipart field '{INSTRUCTION_FIELD}': expected a text field, got a file")
            instruction = check_instruction(text, limits)
            data = await upload.read()
        finally:
            await form.close()
        return probe_image(data, limits), instruction
    raise InputError(
        f"Content-Type: expected multipart/form-data or application/json, got {ctype[:80] or 'none'!r}",
        status=415,
    )


def _version() -> str:
    from rosa import __version__

    return __version__


def serve(
    policy: Policy,
    config: ServerConfig = ServerConfig(),
    source: str = "",
    info: dict | None = None,
    warn: bool = True,
) -> None:
    """Run the server in the foreground (blocks until interrupted). ``warn``: log :func:`exposure_warning`
    (``rosa serve`` prints it itself)."""
    import uvicorn

    if warn and (warning := exposure_warning(config)) is not None:
        log.warning(warning)
    app = create_app(policy, config, source, info)
    uvicorn.run(app, **uvicorn_options(app, config), log_level="info")


def uvicorn_options(app: FastAPI, config: ServerConfig) -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.run`` / ``uvicorn.Config`` that serve ``app`` with the connection limits
    of ``config.limits`` (header timeout, body backstop, per-address cap; see :mod:`rosa.serve.connections`).
    The guard is kept as ``app.state.connections``."""
    from rosa.serve.connections import ConnectionGuard

    guard = ConnectionGuard(config.limits)
    app.state.connections = guard
    # Always uvicorn's h11 protocol (even where httptools is installed): the guard is built on it. No
    # WebSockets: the app has none, and an upgraded connection would leave the guard's protocol uncounted.
    # uvicorn's limit_concurrency stays unset: it counts idle connections and would answer 503 to every request.
    return {"host": config.host, "port": config.port, "http": guard.protocol_class(), "ws": "none"}
