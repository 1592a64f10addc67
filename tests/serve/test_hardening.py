"""Hostile input and load: every malformed request is a 4xx naming the field, one bad request fails alone,
the server bounds the work it holds, an API key is enforced, and /health says little unless asked."""

from __future__ import annotations

import asyncio
import logging
import threading

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig
from rosa.serve.schema import Limits, encode_image
from tests.serve.conftest import FakePolicy
from tests.serve.corpus import cases, run, valid_request


@pytest.fixture(scope="module")
def xs_policy():
    """The bundled pretrained xs VLA: real tokenizer, real 512-position context."""
    from rosa.policy import load_policy
    from rosa.pretrain import BUNDLED_DIR

    return load_policy(BUNDLED_DIR / "xs" / "final")


@pytest.fixture(scope="module")
def xs_client(xs_policy):
    with TestClient(create_app(xs_policy), raise_server_exceptions=False) as c:
        yield c


CASES = cases()


def test_corpus_is_large_enough():
    assert len(CASES) >= 60


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_malformed_request_is_4xx_naming_the_field(xs_client, case):
    r = xs_client.request(case.method, case.path, **case.kwargs)
    assert r.status_code in case.statuses(), r.text[:300]
    detail = r.json()["detail"]
    assert isinstance(detail, str) and case.needle in detail
    assert "body: body:" not in detail
    # The server is alive and still serves a valid request after each one.
    assert xs_client.get("/health").status_code == 200
    assert xs_client.post("/act", **valid_request()).status_code == 200


def test_corpus_counts(xs_client):
    counts = run(
        lambda c: xs_client.request(c.method, c.path, **c.kwargs),
        lambda: xs_client.post("/act", **valid_request()).status_code == 200,
    )
    assert counts["tried"] == len(CASES) and counts["4xx"] == len(CASES)
    assert counts["5xx"] == 0 and counts["crashes"] == 0 and counts["wrong"] == []


def test_long_instruction_message_gives_the_token_budget(xs_client):
    r = xs_client.post("/act", json={**valid_request()["json"], "instruction": "\U0001f600" * 2000})
    d = r.json()["detail"]
    assert r.status_code == 422 and "tokens" in d and "512" in d


def test_training_prompts_refuse_reserved_tokens(xs_policy):
    """The same check guards training data: a sample whose instruction holds a control token is refused."""
    for text in ("pick <image>", "go <act_3>", "stop <eos>"):
        with pytest.raises(ValueError, match="reserved token"):
            xs_policy.processor.prompt_ids(text)
    assert xs_policy.processor.prompt_ids("pick up the banana")


# --------------------------------------------------------------------------- batches and load
class Gated(FakePolicy):
    """Holds the worker inside its first call until released; raises on a batch holding 'poison' (like a
    policy that fails on one row of a batch and so on the whole batch)."""

    def __init__(self) -> None:
        super().__init__()
        self.entered, self.release = threading.Event(), threading.Event()
        self.first = True

    def predict(self, image, instruction):
        if self.first:
            self.first = False
            self.entered.set()
            assert self.release.wait(60), "test never released the worker"
        texts = [instruction] if isinstance(instruction, str) else list(instruction)
        if "poison" in texts:
            raise TypeError("cannot encode this row")
        return super().predict(image, instruction)


def _json_req(image: np.ndarray, instruction: str = "pick") -> dict:
    import base64

    return {"image": base64.b64encode(encode_image(image)).decode(), "instruction": instruction}


async def _wait_for(predicate, what: str) -> None:
    for _ in range(6000):  # waits on state, not on time: the loop yields until the predicate holds
        if predicate():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"gave up waiting for {what}")


def test_poisoned_request_fails_alone_in_its_batch(image):
    policy = Gated()
    app = create_app(policy, ServerConfig(max_batch=8, batch_wait_ms=0.0))
    predictor = app.state.predictor

    async def go():
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            hold = asyncio.create_task(c.post("/act", json=_json_req(image)))
            await _wait_for(policy.entered.is_set, "the worker to enter the policy")
            texts = ["pick"] * 3 + ["poison"] + ["pick"] * 4
            rest = [asyncio.create_task(c.post("/act", json=_json_req(image, t))) for t in texts]
            await _wait_for(lambda: predictor._queue.qsize() == len(texts), "all requests to queue")
            policy.release.set()
            return await hold, [await t for t in rest], texts

    try:
        held, rs, texts = asyncio.run(go())
    finally:
        predictor.close()
    assert held.status_code == 200
    for t, r in zip(texts, rs, strict=True):
        if t == "poison":
            assert r.status_code == 500 and "TypeError" in r.json()["detail"]
        else:
            assert r.status_code == 200, r.text
    # The batch of 8 was tried once, failed, and each request was rerun alone.
    assert policy.calls[0] == 1 and policy.calls[1:] == [1] * 7


def test_admission_bound_answers_503_with_retry_after(image):
    policy = Gated()
    app = create_app(policy, ServerConfig(limits=Limits(max_queue=2)))

    async def go():
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            a = asyncio.create_task(c.post("/act", json=_json_req(image)))
            await _wait_for(policy.entered.is_set, "the first request to hold the worker")
            b = asyncio.create_task(c.post("/act", json=_json_req(image)))
            await _wait_for(lambda: app.state.predictor._queue.qsize() == 1, "the second request to queue")
            refused = await c.post("/act", json=_json_req(image))
            health = await c.get("/health")  # not admission-bound: a full queue never hides the server
            policy.release.set()
            ok = [await a, await b]
            after = await c.post("/act", json=_json_req(image))
            return refused, health, ok, after

    try:
        refused, health, ok, after = asyncio.run(go())
    finally:
        app.state.predictor.close()
    assert refused.status_code == 503 and refused.headers["retry-after"] == "1"
    assert "busy" in refused.json()["detail"]
    assert health.status_code == 200
    assert [r.status_code for r in ok] == [200, 200] and after.status_code == 200
    assert app.state.admission.requests == 0 and app.state.admission.pixels == 0


def test_pixel_budget_bounds_decoded_images_in_flight(image):
    h, w = image.shape[:2]
    policy = Gated()
    limits = Limits(max_image_pixels=h * w, max_pending_pixels=h * w + 10)
    app = create_app(policy, ServerConfig(limits=limits))

    async def go():
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            a = asyncio.create_task(c.post("/act", json=_json_req(image)))
            await _wait_for(policy.entered.is_set, "the first request to hold its pixels")
            refused = await c.post("/act", json=_json_req(image))
            policy.release.set()
            return refused, await a, await c.post("/act", json=_json_req(image))

    try:
        refused, first, after = asyncio.run(go())
    finally:
        app.state.predictor.close()
    assert refused.status_code == 503 and "pixels" in refused.json()["detail"]
    assert refused.headers["retry-after"] == "1"
    assert first.status_code == 200 and after.status_code == 200


# --------------------------------------------------------------------------- exposure
def test_api_key_is_required_when_set(policy, image):
    from rosa.serve.client import PolicyClient, PolicyServerError

    app = create_app(policy, ServerConfig(api_key="s3cret"))
    with TestClient(app) as c:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "s3cret"}):
            r = c.get("/health", headers=headers)
            assert r.status_code == 401 and "Authorization" in r.json()["detail"]
            assert r.headers["www-authenticate"] == "Bearer"
        r = c.post(
            "/act", files={"image": ("x", encode_image(image), "image/png")}, data={"instruction": "x"}
        )
        assert r.status_code == 401
        assert c.get("/health", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        with pytest.raises(PolicyServerError) as e:
            PolicyClient(http=c).health()
        assert e.value.status == 401
        action = PolicyClient(http=c, api_key="s3cret").predict(image, "pick")
        np.testing.assert_allclose(action, policy.predict(image, "pick"), atol=1e-6)


def test_health_is_minimal_unless_verbose(policy):
    with TestClient(create_app(policy, source="/abs/path/run", info={"checkpoint": "/abs/x"})) as c:
        h = c.get("/health").json()
    assert h["model"] == {"class": "FakePolicy", "bins": 256}
    assert "/abs" not in str(h)
    with TestClient(create_app(policy, ServerConfig(verbose_health=True), source="/abs/path/run")) as c:
        assert c.get("/health").json()["model"]["source"] == "/abs/path/run"


def test_placeholder_bounds_are_warned_about(xs_policy):
    with TestClient(create_app(xs_policy)) as c:
        warnings = c.get("/health").json()["warnings"]
    assert len(warnings) == 1 and "placeholder" in warnings[0]


def _act_scope(content_length: int, content_type: bytes = b"application/json") -> dict:
    """The ASGI scope of a ``POST /act`` that declares ``content_length`` bytes of ``content_type``."""
    return {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "path": "/act",
        "raw_path": b"/act",
        "query_string": b"",
        "headers": [
            (b"content-type", content_type),
            (b"content-length", str(content_length).encode()),
        ],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
        "scheme": "http",
    }


def test_client_disconnect_is_one_warning_line(policy, caplog):
    app = create_app(policy)
    sent: list[dict] = []

    async def go():
        scope = _act_scope(100)

        async def receive():
            return {"type": "http.disconnect"}

        async def send(message):
            sent.append(message)

        await app(scope, receive, send)

    with caplog.at_level(logging.DEBUG):
        asyncio.run(go())
    app.state.predictor.close()
    records = [r for r in caplog.records if r.name.startswith(("rosa", "uvicorn", "starlette", "fastapi"))]
    assert [r.levelname for r in records] == ["WARNING"]
    assert "disconnected" in records[0].getMessage() and records[0].exc_info is None
    assert app.state.admission.requests == 0


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"max_request_bytes": -1}, "max_request_bytes"),
        ({"max_queue": 0}, "max_queue"),
        ({"max_image_pixels": 10, "max_pending_pixels": 5}, "max_pending_pixels"),
        ({"min_image_side": 100, "max_image_side": 50}, "min_image_side"),
    ],
)
def test_limits_reject_bad_values(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        Limits(**kwargs)


def test_body_budget_bounds_request_bytes_in_flight(image):
    body = _json_req(image)
    import json as _json

    size = len(_json.dumps(body).encode())
    policy = Gated()
    limits = Limits(max_request_bytes=size + 100, max_image_bytes=size, max_pending_bytes=size + 150)
    app = create_app(policy, ServerConfig(limits=limits))

    async def go():
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            a = asyncio.create_task(c.post("/act", json=body))
            await _wait_for(policy.entered.is_set, "the first request to hold the worker")
            refused = await c.post("/act", json=body)
            policy.release.set()
            return refused, await a

    try:
        refused, first = asyncio.run(go())
    finally:
        app.state.predictor.close()
    assert refused.status_code == 503 and "bytes" in refused.json()["detail"]
    assert first.status_code == 200 and app.state.admission.bytes == 0


@pytest.mark.parametrize("ctype", [b"application/json", b"multipart/form-data; boundary=zz"])
def test_a_stalled_body_is_answered_408(policy, ctype):
    app = create_app(policy, ServerConfig(limits=Limits(body_timeout_s=1)))
    sent: list[dict] = []

    async def go():
        scope = _act_scope(1000, ctype)
        first = True

        async def receive():  # ten bytes, then nothing: the client stalls
            nonlocal first
            if first:
                first = False
                return {"type": "http.request", "body": b"0123456789", "more_body": True}
            await asyncio.Event().wait()

        async def send(message):
            sent.append(message)

        await app(scope, receive, send)

    asyncio.run(go())
    app.state.predictor.close()
    assert sent[0]["status"] == 408
    assert b"body" in sent[1]["body"]
    assert app.state.admission.requests == 0


def test_a_stalled_body_holds_no_queue_slot(image):
    """A request whose body never arrives is not counted against max_queue: with a queue of one, a valid
    request is answered while the stalled one waits for its body."""
    app = create_app(FakePolicy(), ServerConfig(limits=Limits(max_queue=1, body_timeout_s=60)))
    stalled_sent: list[dict] = []

    async def go():
        scope = _act_scope(1000)
        gone = asyncio.Event()
        first = True

        async def receive():  # a few bytes, then nothing until the client goes away
            nonlocal first
            if first:
                first = False
                return {"type": "http.request", "body": b'{"image": ', "more_body": True}
            await gone.wait()
            return {"type": "http.disconnect"}

        async def send(message):
            stalled_sent.append(message)

        stalled = asyncio.create_task(app(scope, receive, send))
        await _wait_for(lambda: app.state.admission.bytes > 0, "the stalled body's first bytes")
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t", timeout=60) as c:
            ok = await c.post("/act", json=_json_req(image))
        held = app.state.admission.requests, app.state.admission.bytes
        gone.set()
        await stalled
        return ok, held

    try:
        ok, held = asyncio.run(go())
    finally:
        app.state.predictor.close()
    assert ok.status_code == 200, ok.text
    assert held == (0, len(b'{"image": '))  # the stalled request holds the bytes it sent, no slot
    assert app.state.admission.requests == 0 and app.state.admission.bytes == 0


# --------------------------------------------------------------------------- multipart: each part once
def _parts(*parts: tuple[str, str | None, bytes]) -> dict:
    from tests.serve.corpus import _multipart_raw

    return _multipart_raw(list(parts))


@pytest.mark.parametrize(
    ("order", "status", "needle"),
    [
        (["image", "instruction", "image:b"], 400, "'image': given twice"),
        (["image:b", "image", "instruction"], 400, "'image': given twice"),
        (["instruction", "image", "instruction:other"], 400, "'instruction': given twice"),
        (["image", "instruction", "instruction-file"], 400, "'instruction': given twice"),
        (["image", "depth-file", "instruction"], 422, "'depth': unexpected file"),
        (["depth-file", "image", "instruction"], 422, "'depth': unexpected file"),
        (["image", "instruction", "mode-text"], 422, "'mode': unexpected text field"),
        (["image", "instruction-file"], 422, "'instruction': expected a text field"),
        (["image-text", "instruction"], 422, "'image': expected a PNG or JPEG file"),
        (["instruction"], 422, "'image': missing"),
    ],
)
def test_multipart_takes_each_part_once(image, order, status, needle):
    other = np.zeros_like(image)
    parts = {
        "image": ("image", "a.png", encode_image(image)),
        "image:b": ("image", "b.png", encode_image(other)),
        "image-text": ("image", None, b"abc"),
        "instruction": ("instruction", None, b"pick"),
        "instruction:other": ("instruction", None, b"place"),
        "instruction-file": ("instruction", "i.txt", b"pick"),
        "depth-file": ("depth", "d.png", encode_image(other)),
        "mode-text": ("mode", None, b"fast"),
    }
    policy = FakePolicy()
    with TestClient(create_app(policy)) as c:
        r = c.post("/act", **_parts(*(parts[k] for k in order)))
        assert r.status_code == status, r.text
        assert needle in r.json()["detail"]
        assert policy.calls == []  # refused whole: no part was used
        ok = c.post("/act", **_parts(parts["image"], parts["instruction"]))
    assert ok.status_code == 200
