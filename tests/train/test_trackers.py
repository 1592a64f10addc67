"""--report-to: the run's records reach accelerate's trackers (tensorboard, wandb offline); a missing tracker
package is a clear error before training starts; the older `tensorboard` flag still works."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.data.store import write_dataset
from rosa.train import METRICS_FILE, TrainConfig, train
from tests.optional import needs_tensorboard, needs_wandb
from tests.train.test_loop import _samples


@pytest.fixture(scope="module")
def actions(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tracker_data")
    write_dataset(_samples(16, "action", 0), root / "actions")
    return root / "actions"


def _args(actions: Path, out: Path, *more: str) -> list[str]:
    args = ["train", "--data", str(actions), "--out", str(out), "--max-steps", "3", "--batch-size", "4"]
    return [*args, "--val-fraction", "0.25", "--no-progress", "--save-every-steps", "100", *more]


def _train_losses(run: Path) -> dict[int, float]:
    recs = [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]
    return {r["step"]: r["loss"] for r in recs if "loss" in r and "event" not in r}


def _tensorboard_scalars(run: Path, tag: str) -> dict[int, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted((run / "tensorboard").rglob("events.out.tfevents.*"))
    assert files, f"no tensorboard event file under {run / 'tensorboard'}"
    out = {}
    for f in files:
        ea = EventAccumulator(str(f))
        ea.Reload()
        if tag in ea.Tags()["scalars"]:
            out.update({e.step: e.value for e in ea.Scalars(tag)})
    return out


@needs_tensorboard
def test_report_to_tensorboard_writes_the_runs_loss(actions, tmp_path):
    r = CliRunner().invoke(
        app, _args(actions, tmp_path / "run", "--report-to", "tensorboard", "--lr", "1e-3")
    )
    assert r.exit_code == 0, r.output
    want = _train_losses(tmp_path / "run")
    got = _tensorboard_scalars(tmp_path / "run", "train/loss")
    assert want and got.keys() == want.keys()
    assert all(got[k] == pytest.approx(want[k], rel=1e-6) for k in want)
    assert _tensorboard_scalars(tmp_path / "run", "val/action/loss")  # validation too


@needs_tensorboard
def test_the_older_tensorboard_flag_reports_to_tensorboard(actions, tmp_path):
    cfg = TrainConfig(
        data=(str(actions),), out=str(tmp_path / "run"), max_steps=2, batch_size=4, val_fraction=0.25,
        progress=False, tensorboard=True, log_every_steps=1,
    )  # fmt: skip
    assert cfg.trackers == ("tensorboard",)
    train(cfg)
    assert _tensorboard_scalars(tmp_path / "run", "train/loss").keys() == {1, 2}


def test_report_to_is_not_part_of_what_makes_a_run_the_same(actions, tmp_path):
    from rosa.train.run_dir import comparable

    a = TrainConfig(data=(str(actions),), out=str(tmp_path), report_to="tensorboard").to_dict()
    b = TrainConfig(data=(str(actions),), out=str(tmp_path)).to_dict()
    assert comparable(a) == comparable(b)


@needs_wandb
def test_report_to_wandb_offline_needs_no_network(actions, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    r = CliRunner().invoke(app, _args(actions, tmp_path / "run", "--report-to", "wandb"))
    assert r.exit_code == 0, r.output
    runs = list((tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb"))


def test_a_missing_tracker_package_is_a_clear_error(actions, tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "trackio" else real(name, *a)
    )
    r = CliRunner().invoke(app, _args(actions, tmp_path / "run", "--report-to", "trackio"))
    assert (
        r.exit_code == 2 and "'trackio' package is not installed" in r.output and "Traceback" not in r.output
    )
    assert not (tmp_path / "run").exists()  # refused before the run directory is made


def test_an_unknown_tracker_is_refused(actions, tmp_path):
    r = CliRunner().invoke(app, _args(actions, tmp_path / "run", "--report-to", "tensorboard,mlflow"))
    assert r.exit_code == 2 and "report_to" in r.output and "Traceback" not in r.output
    with pytest.raises(ValueError, match="report_to"):
        TrainConfig(data=("d",), out="o", report_to="none,wandb")
