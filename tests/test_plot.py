"""rosa.plot: a run too short for some curves is drawn, with a warning naming those curves."""

from __future__ import annotations

import json
import warnings

import pytest
from PIL import Image
from typer.testing import CliRunner

from rosa.cli import app
from rosa.plot import FewPointsWarning, plot_run, sparse_curves


def _run(tmp_path, train_steps: int, val_steps: int):
    recs = [{"step": s, "epoch": 0, "loss": 2.0 / s, "lr": 1e-3} for s in range(1, train_steps + 1)]
    recs += [
        {
            "event": "val",
            "step": s,
            "epoch": s,
            "action/loss": 1.0,
            "action/pos_err_m": 0.05,
            "action/gripper_acc": 0.5,
        }
        for s in range(1, val_steps + 1)
    ]
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return run


def test_a_very_short_run_names_the_curves_it_cannot_draw(tmp_path) -> None:
    run = _run(tmp_path, train_steps=1, val_steps=0)
    assert sparse_curves([json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]) == [
        "train loss: 1 point(s)",
        "learning rate: 1 point(s)",
        "validation (loss, position error, accuracy): no points yet",
    ]
    with pytest.warns(FewPointsWarning, match="train loss: 1 point"):
        png = plot_run(run)
    assert Image.open(png).size[0] > 0


def test_one_validation_point_is_named(tmp_path) -> None:
    run = _run(tmp_path, train_steps=5, val_steps=1)
    with pytest.warns(FewPointsWarning) as caught:
        plot_run(run)
    text = str(caught[0].message)
    assert "val action/loss: 1 point(s)" in text and "train loss" not in text


def test_a_run_with_enough_points_warns_nothing(tmp_path) -> None:
    run = _run(tmp_path, train_steps=5, val_steps=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FewPointsWarning)
        plot_run(run)


def test_the_cli_prints_the_warning(tmp_path) -> None:
    run = _run(tmp_path, train_steps=1, val_steps=0)
    r = CliRunner().invoke(app, ["plot", str(run)])
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "train loss: 1 point(s)" in r.output and "validation" in r.output
    assert (run / "curves.png").is_file()
