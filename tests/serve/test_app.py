from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from rosa.core import DIM_NAMES
from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig
from rosa.serve.schema import Limits, encode_image
from tests.serve.conftest import BrokenPolicy


@pytest.fixture
def client(policy):
    app = create_app(
        policy,
        ServerConfig(
            limits=Limits(max_request_bytes=2_000_000, max_image_bytes=2_000_000, max_image_side=512),
            verbose_health=True,
        ),
        "fake-run",
    )
    with TestClient(app) as c:
        yield c


def _multipart(img_bytes: bytes, instruction: str = "pick the banana", mime: str = "image/png"):
    return {"files": {"image": ("x", img_bytes, mime)}, "data": {"instruction": instruction}}


def test_health_reports_model_and_bounds(client, policy):
    r = client.get("/health")
    assert r.status_code == 200
    h = r.json()
    assert h["status"] == "ok"
    assert (
        h["model"]["class"] == "FakePolicy"
        and h["model"]["source"] == "fake-run"
        and h["model"]["name"] == "fake"
    )
    assert h["model"]["bins"] == 256
    assert h["bounds"]["low"] == pytest.approx(list(policy.bounds.low))
    assert h["bounds"]["dims"] == list(DIM_NAMES)


def test_act_multipart_png_matches_local_predict(client, policy, image):
    r = client.post("/act", **_multipart(encode_image(image)))
    assert r.status_code == 200, r.text
    body = r.json()
    np.testing.assert_allclose(body["action"], policy.predict(image, "pick the banana"), atol=1e-6)
    assert body["names"] == list(DIM_NAMES)
    assert body["tokens"] == policy.tokenizer.encode(np.asarray(body["action"])).tolist()
    assert len(body["tokens"]) == 7 and body["latency_ms"] >= 0


def test_act_json_base64_and_data_url(client, policy, image):
    b64 = base64.b64encode(encode_image(image, "JPEG")).decode()
    for payload in (b64, "data:image/jpeg;base64," + b64):
        r = client.post("/act", json={"image": payload, "instruction": "open drawer"})
        assert r.status_code == 200, r.text
        # JPEG is lossy: the mean moves a little, so compare loosely against the lossless local call.
        np.testing.assert_allclose(r.json()["action"], policy.predict(image, "open drawer"), atol=0.02)


@pytest.mark.parametrize(
    ("kwargs", "status", "needle"),
    [
        ({"content": b"not json", "headers": {"content-type": "application/json"}}, 400, "malformed JSON"),
        ({"json": {"instruction": "x"}}, 422, "image"),
        ({"json": {"image": "abc", "instruction": "x", "extra": 1}}, 422, "extra"),
        ({"json": {"image": "!!!notbase64", "instruction": "x"}}, 422, "base64"),
        ({"json": [1, 2, 3]}, 422, "body"),
        ({"content": b"hello", "headers": {"content-type": "text/plain"}}, 415, "Content-Type"),
        ({"files": {"image": ("x", b"GIF89a....", "image/gif")}, "data": {"instruction": "x"}}, 415, "image"),
        ({"data": {"instruction": "x"}, "files": {"other": ("x", b"1", "text/plain")}}, 422, "'image'"),
    ],
)
def test_malformed_requests_are_4xx_with_message(client, kwargs, status, needle):
    r = client.post("/act", **kwargs)
    assert r.status_code == status, r.text
    assert needle in r.json()["detail"]


def test_wrong_image_type_size_and_instruction(client, image):
    gif = io.BytesIO()
    Image.fromarray(image).save(gif, format="GIF")
    r = client.post("/act", **_multipart(gif.getvalue(), mime="image/gif"))
    assert r.status_code == 415 and "GIF" in r.json()["detail"]

    big = np.zeros((600, 20, 3), np.uint8)  # the test server allows at most 512 px per side
    r = client.post("/act", **_multipart(encode_image(big)))
    assert r.status_code == 422 and "600" in r.json()["detail"]

    tiny = np.zeros((4, 4, 3), np.uint8)
    assert client.post("/act", **_multipart(encode_image(tiny))).status_code == 422

    truncated = encode_image(image)[:200]
    r = client.post("/act", **_multipart(truncated))
    assert r.status_code == 422 and "decode" in r.json()["detail"]

    r = client.post("/act", **_multipart(encode_image(image), instruction="   "))
    assert r.status_code == 422 and "instruction" in r.json()["detail"]

    r = client.post("/act", **_multipart(encode_image(image), instruction="x" * 5000))
    assert r.status_code == 413 and "instruction" in r.json()["detail"]


def test_request_size_limit_header_and_stream(client):
    r = client.post("/act", content=b"0" * 3_000_000, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]

    def chunks():  # no Content-Length: only the streamed-body check can stop it
        for _ in range(40):
            yield b"0" * 100_000

    r = client.post("/act", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"]


def test_server_survives_bad_input_and_policy_failure(client, image):
    for _ in range(3):
        assert (
            client.post("/act", content=b"{", headers={"content-type": "application/json"}).status_code == 400
        )
    assert client.post("/act", **_multipart(encode_image(image))).status_code == 200

    app = create_app(BrokenPolicy())
    with TestClient(app) as c:
        r = c.post("/act", **_multipart(encode_image(image)))
        assert r.status_code == 500 and "model exploded" in r.json()["detail"]
        assert c.get("/health").status_code == 200


def test_openapi_documents_act(client):
    spec = client.get("/openapi.json").json()
    content = spec["paths"]["/act"]["post"]["requestBody"]["content"]
    assert set(content) == {"multipart/form-data", "application/json"}
    assert "ActRequest" in spec["components"]["schemas"] and "ActResponse" in spec["components"]["schemas"]


def test_vla_style_policy_reports_the_bins_it_decoded(image):
    from types import SimpleNamespace

    from tests.serve.conftest import FakePolicy

    inner = FakePolicy()

    class BinsPolicy:  # shaped like rosa.policy.VLAPolicy: predict_bins + processor.decode_bins/bounds
        processor = SimpleNamespace(
            bounds=inner.bounds, action_tokenizer=inner.tokenizer, decode_bins=inner.tokenizer.decode
        )

        def predict_bins(self, images, instructions):
            return np.stack(
                [inner.tokenizer.encode(inner._one(i, s)) for i, s in zip(images, instructions, strict=True)]
            )

        def predict(self, image, instruction):
            raise AssertionError("the server should use predict_bins")

    with TestClient(create_app(BinsPolicy())) as c:
        body = c.post("/act", **_multipart(encode_image(image), "pick")).json()
        assert body["tokens"] == inner.tokenizer.encode(inner._one(image, "pick")).tolist()
        np.testing.assert_allclose(body["action"], inner._one(image, "pick"), atol=1e-6)
        h = c.get("/health").json()
        assert h["model"]["bins"] == 256 and h["bounds"]["high"] == pytest.approx(list(inner.bounds.high))


def test_app_survives_several_lifespans(policy, image):
    app = create_app(policy)
    for _ in range(2):
        with TestClient(app) as c:
            assert c.post("/act", **_multipart(encode_image(image))).status_code == 200
    # and without a lifespan at all (the worker starts on first use)
    assert TestClient(app).post("/act", **_multipart(encode_image(image))).status_code == 200
