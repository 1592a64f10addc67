"""`rosa serve` wiring: a real (random-weight) checkpoint of each architecture behind the app, and CLI errors."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from rosa.cli import app
from rosa.core import Bounds
from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig
from rosa.serve.schema import encode_image


# The keypoint model and the patch-token LLaVA (the paper's architecture) serve alike.
@pytest.fixture(scope="module", params=["xs", "xs-vit"])
def vla_checkpoint(request, tmp_path_factory):
    import torch

    from rosa.model import build_model, get_preset, save_model

    torch.manual_seed(0)
    bounds = Bounds(low=(0.3, -0.3, 0.0, -0.5, -0.5, -1.6, 0.0), high=(0.7, 0.3, 0.4, 0.5, 0.5, 1.6, 1.0))
    model, processor = build_model(get_preset(request.param), bounds, ["pick up the banana"])
    return save_model(model, processor, tmp_path_factory.mktemp("ckpt") / "final")


def test_real_vla_checkpoint_served(vla_checkpoint):
    from rosa.cli.deploy import _checkpoint_info
    from rosa.policy import load_policy

    policy = load_policy(vla_checkpoint)
    image = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    with TestClient(
        create_app(
            policy,
            ServerConfig(verbose_health=True),
            source=str(vla_checkpoint),
            info=_checkpoint_info(str(vla_checkpoint)),
        )
    ) as c:
        h = c.get("/health").json()
        assert h["model"]["class"] == "VLAPolicy" and h["model"]["checkpoint"] == str(vla_checkpoint)
        assert h["bounds"]["low"] == pytest.approx(list(policy.processor.bounds.low))
        body = c.post(
            "/act",
            files={"image": ("x", encode_image(image), "image/png")},
            data={"instruction": "pick up the banana"},
        ).json()
    bins = policy.predict_bins([image], ["pick up the banana"])[0]
    assert body["tokens"] == bins.tolist()
    np.testing.assert_allclose(body["action"], policy.predict(image, "pick up the banana"), atol=1e-6)


def test_serve_cli_errors(tmp_path):
    r = CliRunner().invoke(app, ["serve", "--policy", str(tmp_path / "missing")])
    assert r.exit_code == 2 and "does not exist" in r.output


def test_serve_cli_passes_the_connection_limits(monkeypatch, tmp_path):
    import rosa.cli.deploy as deploy
    import rosa.serve.server as server
    from tests.serve.conftest import FakePolicy

    got = {}
    monkeypatch.setattr(deploy, "load_policy_spec", lambda spec, device: FakePolicy())
    monkeypatch.setattr(deploy, "_checkpoint_info", lambda path: {})
    monkeypatch.setattr(server, "serve", lambda policy, cfg, **kw: got.setdefault("cfg", cfg))
    flags = ["--header-timeout-s", "4", "--body-timeout-s", "7", "--max-connections-per-address", "3"]
    r = CliRunner().invoke(app, ["serve", "--policy", str(tmp_path), *flags])
    assert r.exit_code == 0, r.output
    limits = got["cfg"].limits
    assert (limits.header_timeout_s, limits.body_timeout_s, limits.max_connections_per_address) == (4, 7, 3)
    r = CliRunner().invoke(app, ["serve", "--policy", str(tmp_path), "--header-timeout-s", "0"])
    assert r.exit_code == 2 and "--header-timeout-s" in r.output
