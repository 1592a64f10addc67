"""What the commands print into a log file (stdout not a terminal): plain progress lines, never a bar's carriage
returns; and numbers that do not look measured when they were not (one evaluation repeat has no spread)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from rosa.cli import app
from rosa.data.store import write_dataset
from tests.data.helpers import make_samples

runner = CliRunner()


def _no_bar(text: str) -> None:
    assert "\r" not in text and "it/s" not in text and "%|" not in text, text


def test_sim_expert_prints_plain_progress_lines() -> None:
    r = runner.invoke(
        app, ["sim", "expert", "--task", "open_drawer", "--episodes", "2", "--image-size", "96"]
    )
    assert r.exit_code == 0, r.output
    _no_bar(r.output)
    lines = r.output.splitlines()
    assert lines[0].startswith("expert open_drawer: 0/2 episodes")
    assert any(line.startswith("expert open_drawer: 2/2 episodes") for line in lines)
    assert "expert success 2/2" in lines[-1]


def test_export_llava_draws_no_bar(tmp_path) -> None:
    ds = write_dataset(make_samples(8, "action"), tmp_path / "demos")
    r = runner.invoke(app, ["data", "export-llava", str(ds), "--out", str(tmp_path / "llava")])
    assert r.exit_code == 0, r.output
    _no_bar(r.output)
    assert len(json.loads((tmp_path / "llava" / "llava.json").read_text())) == 8


def _eval(tmp_path, repeats: int):
    out = tmp_path / f"oracle-{repeats}"
    args = ["eval", "--policy", "oracle", "--tasks", "open_drawer", "--episodes", "1", "--image-size", "96"]
    r = runner.invoke(app, [*args, "--repeats", str(repeats), "--out", str(out)])
    assert r.exit_code == 0, r.output
    _no_bar(r.output)
    return r.output, (out / "eval.md").read_text()


def test_one_eval_repeat_prints_no_spread(tmp_path) -> None:
    printed, md = _eval(tmp_path, 1)
    assert "±" not in printed and "n=1" in printed
    assert "+-" not in md and "no spread (n=1)" in md
    printed, md = _eval(tmp_path, 2)
    assert "± 0.0" in printed and "mean ± std" in printed and "+- 0.0" in md
