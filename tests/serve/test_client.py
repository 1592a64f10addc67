from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from rosa.client import PolicyClient, PolicyServerError
from rosa.core import Policy
from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig


def test_client_is_a_policy_and_matches_local_predict(policy, image):
    with TestClient(create_app(policy)) as http:
        client = PolicyClient(http=http)
        assert isinstance(client, Policy)
        a = client.predict(image, "put the banana in the plate")
        assert a.dtype == np.float32 and a.shape == (7,)
        np.testing.assert_array_equal(a, policy.predict(image, "put the banana in the plate"))
        batch = client.predict([image, image[::-1].copy()], ["a", "bb"])
        assert batch.shape == (2, 7)
        np.testing.assert_array_equal(batch[1], policy.predict(image[::-1].copy(), "bb"))
        assert client.bounds == policy.bounds
        resp = client.act(image, "a")
        assert resp.tokens == policy.tokenizer.encode(resp.action).tolist()


def test_client_raises_server_errors_clearly(policy, image):
    with TestClient(create_app(policy)) as http:
        client = PolicyClient(http=http)
        with pytest.raises(PolicyServerError, match="422.*instruction"):
            client.predict(image, "   ")
        with pytest.raises(ValueError, match="uint8"):
            client.predict(image.astype(np.float32), "x")
        with pytest.raises(ValueError, match="2 images but 3"):
            client.predict([image, image], ["a", "b", "c"])


def test_client_unreachable_server():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match="unreachable"):
        PolicyClient(f"http://127.0.0.1:{port}", timeout=2.0).health()


def test_round_trip_over_a_real_port(policy, image):
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(policy, ServerConfig(port=port)), host="127.0.0.1", port=port, log_level="warning"
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.05)
        with PolicyClient(f"http://127.0.0.1:{port}") as client:
            assert client.health().model["class"] == "FakePolicy"
            np.testing.assert_array_equal(client.predict(image, "pick"), policy.predict(image, "pick"))
            jpeg = PolicyClient(f"http://127.0.0.1:{port}", image_format="JPEG")
            np.testing.assert_allclose(jpeg.predict(image, "pick"), policy.predict(image, "pick"), atol=0.02)
            jpeg.close()
    finally:
        server.should_exit = True
        thread.join(timeout=10)
