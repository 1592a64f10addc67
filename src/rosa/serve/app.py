"""The policy server's FastAPI app (:func:`create_app`): ``POST /act`` -> 7-DoF action, ``GET /health`` -> model
info + Bounds.

The wire format is defined once, in :mod:`rosa.serve.schema`. Bad input never reaches the policy and never
kills the server: it is answered with a 4xx and a message naming the field and what was expected. A request
passes the API key and the size limit (:mod:`rosa.serve.middleware`), admission control, body parsing
(:mod:`rosa.serve.parsing`) and the policy's own instruction checks before it is queued for the one inference
thread (:mod:`rosa.serve.batching`). :mod:`rosa.serve.server` runs the app.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import asdict

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from starlette.requests import ClientDisconnect

from rosa import __version__
from rosa.core import Policy
from rosa.serve.batching import BatchingPredictor
from rosa.serve.config import ServerConfig
from rosa.serve.introspection import (
    action_tokenizer,
    describe_policy,
    instruction_checker,
    policy_bounds,
    policy_warnings,
)
from rosa.serve.middleware import RETRY_AFTER_S, Admission, BearerAuth, BodySizeLimit, Busy
from rosa.serve.parsing import parse_act
from rosa.serve.schema import (
    ACT_PATH,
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
    decode_probed,
)

log = logging.getLogger("rosa.serve")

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
    health = _health(policy, config, source, info)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        predictor.start()
        yield
        predictor.close()

    app = FastAPI(
        title="rosa policy server",
        version=__version__,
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
    app.add_exception_handler(InputError, _input_error)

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
        return await _act(request, limits, admission, predictor, check_text)

    _document_act_request(app)
    return app


def _health(policy: Policy, config: ServerConfig, source: str, info: dict | None) -> HealthResponse:
    """What ``/health`` answers, fixed at start-up: the model (in full only with ``config.verbose_health``), its
    Bounds, the limits and the warnings."""
    if config.verbose_health:
        model_info = describe_policy(policy, source, info)
    else:
        model_info = {"class": type(policy).__name__}
        tok = action_tokenizer(policy)
        if tok is not None:
            model_info["bins"] = int(tok.bins)
    bounds = policy_bounds(policy)
    return HealthResponse(
        model=model_info,
        bounds=None
        if bounds is None
        else BoundsModel(**{k: v for k, v in bounds.to_dict().items() if k != "extra"}),
        limits=asdict(config.limits),
        max_batch=config.max_batch,
        warnings=policy_warnings(policy),
    )


async def _input_error(_request: Request, exc: InputError) -> JSONResponse:
    headers = {"Retry-After": str(RETRY_AFTER_S)} if exc.status in (429, 503) else None
    return JSONResponse(status_code=exc.status, content={"detail": str(exc)}, headers=headers)


async def _act(
    request: Request,
    limits: Limits,
    admission: Admission,
    predictor: BatchingPredictor,
    check_text: Callable[[str], None],
) -> ActResponse | Response:
    """``POST /act``: admit, parse and check the request, then wait for the policy's answer."""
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
        img, instruction = await parse_act(request, limits)
        check_text(instruction)
        if (why := admission.enter()) is not None:
            raise Busy(f"server busy: {why}; retry later")
        entered = True
        w, h = img.size
        if not admission.reserve(w * h):
            raise Busy(
                f"server busy: decoded images in progress would pass {admission.max_pixels} pixels; retry later"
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


def _document_act_request(app: FastAPI) -> None:
    """Make ActRequest part of the schema's components, since /act's body is documented by reference."""
    original_openapi = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = original_openapi()
            comps = schema.setdefault("components", {}).setdefault("schemas", {})
            comps.setdefault("ActRequest", ActRequest.model_json_schema())
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
