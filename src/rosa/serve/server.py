"""HTTP policy server (FastAPI + uvicorn): ``POST /act`` -> 7-DoF action, ``GET /health`` -> model info + Bounds.

The wire format is defined once, in :mod:`rosa.serve.schema`. Bad input never reaches the policy and never
kills the server: it is answered with a 4xx and a message naming the field and what was expected.

Inference runs on one dedicated worker thread (:class:`BatchingPredictor`) so the event loop stays free to
parse and reject requests while the model works, and so that a non-thread-safe model is only ever called
from one thread. With ``max_batch > 1`` requests that arrive together are run as one batch.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import queue
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError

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
    check_instruction,
    decode_base64_image,
    decode_image,
)


@dataclass(frozen=True)
class ServerConfig:
    host: str = (
        "127.0.0.1"  # loopback by default: a policy server drives a robot, don't expose it by accident
    )
    port: int = 8000
    max_batch: int = 1  # >1 groups concurrent requests into one policy call
    batch_wait_ms: float = 2.0  # how long the worker waits for more requests to fill a batch
    limits: Limits = DEFAULT_LIMITS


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
    from rosa.io import to_jsonable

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
        except Exception as e:  # the policy failed: every waiting request gets the error, the worker lives on
            for j in jobs:
                j.future.set_exception(e)
            return
        dt = time.perf_counter() - t0
        for i, j in enumerate(jobs):
            j.future.set_result((actions[i], None if tokens is None else tokens[i], dt))


# --------------------------------------------------------------------------- request size limit
class RequestTooLarge(InputError):
    """Raised from inside ``receive`` once the streamed body passes the limit; answered as 413."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(f"request body exceeds the limit of {max_bytes} bytes", status=413)


class BodySizeLimit:
    """ASGI middleware: refuse bodies over ``max_bytes`` -- from Content-Length up front, and while streaming
    (a chunked upload or a lying Content-Length cannot get past it)."""

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = int(max_bytes)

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
        started = False

        async def limited_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise RequestTooLarge(self.max_bytes)
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except RequestTooLarge:
            if not started:
                await _send_error(send, 413, f"request body exceeds the limit of {self.max_bytes} bytes")


async def _send_error(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})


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


def create_app(
    policy: Policy, config: ServerConfig = ServerConfig(), source: str = "", info: dict | None = None
) -> FastAPI:
    """A FastAPI app serving ``policy``. ``source`` (the run directory) and ``info`` are reported by ``/health``."""
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(
            f"create_app: expected a Policy with predict(image, instruction), got {type(policy).__name__}"
        )
    limits = config.limits
    predictor = BatchingPredictor(policy, config.max_batch, config.batch_wait_ms)
    bounds = policy_bounds(policy)
    health = HealthResponse(
        model=describe_policy(policy, source, info),
        bounds=None
        if bounds is None
        else BoundsModel(**{k: v for k, v in bounds.to_dict().items() if k != "extra"}),
        limits=asdict(limits),
        max_batch=config.max_batch,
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
    app.add_middleware(BodySizeLimit, max_bytes=limits.max_request_bytes)
    app.state.predictor = predictor
    app.state.policy = policy

    @app.exception_handler(InputError)
    async def _input_error(_request: Request, exc: InputError) -> JSONResponse:
        return JSONResponse(status_code=exc.status, content={"detail": str(exc)})

    @app.get(HEALTH_PATH, response_model=HealthResponse)
    async def get_health() -> HealthResponse:
        return health

    @app.post(
        ACT_PATH,
        response_model=ActResponse,
        responses={c: {"model": ErrorResponse} for c in (400, 413, 415, 422, 500)},
        openapi_extra=_ACT_OPENAPI,
    )
    async def act(request: Request) -> ActResponse:
        # The body is parsed here rather than by FastAPI's signature so that one endpoint can take both
        # multipart uploads and JSON, each with our own messages.
        image, instruction = await _parse_act(request, limits)
        fut = predictor.submit(image, instruction)
        try:
            action, tokens, dt = await asyncio.wrap_future(fut)
        except Exception as e:
            return JSONResponse(
                status_code=500, content={"detail": f"policy failed: {type(e).__name__}: {e}"}
            )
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


async def _parse_act(request: Request, limits: Limits) -> tuple[np.ndarray, str]:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "application/json":
        raw = await request.body()
        try:
            payload = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"body: malformed JSON ({e})", status=400) from None
        try:
            req = ActRequest.model_validate(payload)
        except ValidationError as e:
            msgs = "; ".join(
                f"{'.'.join(str(p) for p in err['loc']) or 'body'}: {err['msg']}" for err in e.errors()
            )
            raise InputError(
                f"body: {msgs} (expected {{'image': <base64 PNG/JPEG>, 'instruction': <str>}})"
            ) from None
        instruction = check_instruction(req.instruction, limits)
        return decode_base64_image(req.image, limits), instruction
    if ctype == "multipart/form-data":
        try:
            form = await request.form(max_files=1, max_fields=4)
        except RequestTooLarge:
            raise
        except Exception as e:  # python-multipart / starlette parse errors
            raise InputError(f"body: malformed multipart form ({e})", status=400) from None
        upload = form.get(IMAGE_FIELD)
        if upload is None or isinstance(upload, str):
            raise InputError(f"multipart field '{IMAGE_FIELD}': expected a PNG or JPEG file upload")
        instruction = check_instruction(form.get(INSTRUCTION_FIELD, ""), limits)
        data = await upload.read()
        await form.close()
        return decode_image(data, limits), instruction
    raise InputError(
        f"Content-Type: expected multipart/form-data or application/json, got {ctype or 'none'!r}", status=415
    )


def _version() -> str:
    from rosa import __version__

    return __version__


def serve(
    policy: Policy, config: ServerConfig = ServerConfig(), source: str = "", info: dict | None = None
) -> None:
    """Run the server in the foreground (blocks until interrupted)."""
    import uvicorn

    uvicorn.run(
        create_app(policy, config, source, info), host=config.host, port=config.port, log_level="info"
    )
