"""`rosa collect robot-states` (dry run and a real run on the sim robot) and `rosa run` on the sim."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.core import STATE_INSTRUCTION
from rosa.data.store import load_dataset, read_meta, sample_from_row
from rosa.robots import SafetyBox

runner = CliRunner()
BOX = ["--box-low", "0.40,-0.10,0.20", "--box-high", "0.55,0.10,0.32", "--max-tilt", "0.3"]


def test_robot_states_dry_run_prints_targets_inside_the_box():
    r = runner.invoke(
        app, ["collect", "robot-states", "--robot", "widowx", "--num-samples", "4", "--dry-run", *BOX]
    )
    assert r.exit_code == 0, r.output
    assert "nothing moves" in r.output
    rows = [line.split() for line in r.output.splitlines() if line[:3].strip().isdigit()]
    assert len(rows) == 4
    box = SafetyBox(
        low=(0.40, -0.10, 0.20),
        high=(0.55, 0.10, 0.32),
        angle_low=(-0.3, -0.3, -np.pi / 2),
        angle_high=(0.3, 0.3, np.pi / 2),
    )
    for row in rows:
        t = np.array([float(v) for v in row[1:8]])
        assert box.check(t).ok
    # no Interbotix installed here: a dry run must not need it
    again = runner.invoke(
        app, ["collect", "robot-states", "--robot", "widowx", "--num-samples", "4", "--dry-run", *BOX]
    )
    assert again.output == r.output  # seeded


def test_robot_states_bad_options():
    r = runner.invoke(app, ["collect", "robot-states", "--robot", "sim", "--num-samples", "2"])
    assert r.exit_code == 2 and "--out" in r.output
    r = runner.invoke(app, ["collect", "robot-states", "--robot", "sim", "--dry-run", "--box-low", "1,2"])
    assert r.exit_code == 2 and "3 comma-separated" in r.output
    r = runner.invoke(app, ["collect", "robot-states", "--robot", "ur5", "--out", "x"])
    assert r.exit_code == 2 and "ur5" in r.output


def test_robot_states_on_the_sim_writes_a_state_dataset(tmp_path):
    out = tmp_path / "states"
    r = runner.invoke(
        app,
        [
            "collect",
            "robot-states",
            "--robot",
            "sim",
            "--num-samples",
            "3",
            "--out",
            str(out),
            "--image-size",
            "96",
            "--seed",
            "2",
            *BOX,
        ],
    )
    assert r.exit_code == 0, r.output
    meta = read_meta(out)
    assert meta["counts"]["by_kind"] == {"state": 3} and meta["collection"]["robot"] == "sim"
    ds = load_dataset(out)
    for i in range(len(ds)):
        s = sample_from_row(ds[i])
        assert s.instruction == STATE_INSTRUCTION and s.image.shape == (96, 96, 3)
        assert 0.40 - 5e-3 <= s.target[0] <= 0.55 + 5e-3 and 0.20 - 5e-3 <= s.target[2] <= 0.32 + 5e-3


@contextlib.contextmanager
def _served(policy):
    """``policy`` behind a real uvicorn port; yields its URL."""
    import uvicorn

    from rosa.serve.app import create_app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(
        uvicorn.Config(create_app(policy), host="127.0.0.1", port=port, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@pytest.fixture
def served_policy():
    """A fake policy behind a real uvicorn port; its second action dives below the table."""

    class Diver:
        def __init__(self) -> None:
            self.n = 0

        def predict(self, image, instruction):
            self.n += 1
            z = 0.25 if self.n == 1 else -0.3
            return np.array([0.45, 0.0, z, 0, 0, 0, 1], np.float32)

    with _served(Diver()) as url:
        yield url


def test_run_stop_on_cycle_ends_a_stalled_policy_early(tmp_path):
    class Hover:
        def predict(self, image, instruction):
            return np.array([0.45, 0.0, 0.25, 0, 0, 0, 1], np.float32)

    log = tmp_path / "run.json"
    with _served(Hover()) as url:
        r = runner.invoke(
            app,
            [
                "run",
                "--robot",
                "sim",
                "--policy",
                url,
                "--max-steps",
                "20",
                "--image-size",
                "96",
                "--stop-on-cycle",
                "--log",
                str(log),
            ],
        )
    assert r.exit_code == 0, r.output
    rec = json.loads(log.read_text())["result"]
    assert rec["stop"] == "stalled" and len(rec["steps"]) == 6 and "stalled" in r.output


def test_run_on_sim_through_the_server_stops_at_the_safety_box(served_policy, tmp_path):
    log = tmp_path / "run.json"
    r = runner.invoke(
        app,
        [
            "run",
            "--robot",
            "sim",
            "--policy",
            served_policy,
            "--max-steps",
            "5",
            "--image-size",
            "96",
            "--log",
            str(log),
        ],
    )
    assert r.exit_code == 1, r.output
    assert "step  0" in r.output and "safety_stop" in r.output and "z=-0.3000" in r.output
    rec = json.loads(log.read_text())
    assert rec["result"]["stop"] == "safety_stop" and len(rec["result"]["steps"]) == 2


def test_run_with_missing_policy_fails_clearly(tmp_path):
    r = runner.invoke(
        app, ["run", "--robot", "sim", "--policy", str(tmp_path / "nope"), "--instruction", "x"]
    )
    assert r.exit_code == 2 and "does not exist" in r.output
