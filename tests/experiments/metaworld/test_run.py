"""``rosa experiment metaworld`` end to end at the tiny scale: every arm and seed trains, plays both task sets on
the same layouts, answers the state question, and the report and records say so; a rerun trains nothing."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from tests.experiments.replay import forbid_recompute
from tests.optional import needs_metaworld


@pytest.mark.slow
@needs_metaworld
def test_tiny_study_trains_every_arm_and_plays_both_task_sets_on_paired_layouts(tmp_path, monkeypatch):
    # One training task and two arms keep it short; the rest of the design is the tiny scale's.
    args = ["experiment", "metaworld", "--scale", "tiny", "--tasks", "mw_reach", "--arms", "baseline,rosa",
            "--results", str(tmp_path), "--workers", "1", "--no-progress"]  # fmt: skip
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "metaworld-tiny" / "results.json").read_text())
    for arm in ("baseline", "rosa"):
        for seed in ("0", "1"):
            rec = res["arms"][arm]["seeds"][seed]
            assert {e[0] for e in rec["train"]} == {"mw_reach"}
            assert {e[0] for e in rec["held_out"]} == {"mw_drawer_open"}
            assert rec["steps"] == 3 and 0 < rec["state"]["pos_err_m"] < 1
    # Every arm and seed played the same layouts of each task set (the pairing).
    for part in ("train", "held_out"):
        layouts = {
            tuple((e[0], e[2]) for e in s[part]) for a in res["arms"].values() for s in a["seeds"].values()
        }
        assert len(layouts) == 1
    a = res["analysis"]
    assert (
        a["seeds_complete"] == ["0", "1"]
        and a["checks"]["identical_bounds"]
        and a["checks"]["identical_steps"]
    )
    table = (tmp_path / "metaworld-tiny" / "table.md").read_text()
    assert "held-out tasks, success %" in table and "rosa experiment metaworld --scale tiny" in table
    # A rerun reads every outcome from the run records: nothing trains or plays again.
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and "(training)" not in again.output
    # A fresh machine holding only the records rebuilds the same analysis, collecting, training and measuring nothing.
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(tmp_path / "run-records-tiny.json", fresh)

    forbid_recompute(monkeypatch)
    replay = CliRunner().invoke(
        app, [*args[:-5], "--results", str(fresh), "--finished-only", "--no-progress"]
    )
    assert replay.exit_code == 0, replay.output
    assert json.loads((fresh / "metaworld-tiny" / "results.json").read_text())["analysis"] == a
    # --status: every run finished on both task sets, and no outcome shown.
    status = CliRunner().invoke(app, [*args, "--status"])
    assert status.exit_code == 0 and "4 of 4 runs finished" in status.output, status.output
    assert "success" not in status.output and "%" not in status.output


def test_bad_options_are_named():
    r = CliRunner().invoke(app, ["experiment", "metaworld", "--seeds", "0,x", "--power"])
    assert r.exit_code != 0 and "--seeds" in r.output and "integers" in r.output
    r = CliRunner().invoke(
        app, ["experiment", "metaworld", "--runs", "rosa:9", "--scale", "tiny", "--finished-only"]
    )
    assert r.exit_code != 0 and "--runs" in r.output


def test_power_prints_one_row_per_scenario_and_seed_count_with_its_assumptions(monkeypatch):
    from rosa.cli import experiments as cli_experiments
    from rosa.experiments.metaworld.analysis import power_table

    monkeypatch.setattr(cli_experiments, "metaworld_power_table", lambda cfg: power_table(cfg, (5,), sims=4))
    r = CliRunner().invoke(app, ["experiment", "metaworld", "--power", "--eval-episodes", "4"])
    assert r.exit_code == 0, r.output
    rows = [line for line in r.output.splitlines() if line.startswith("| 28 /")]
    assert len(rows) == 4 and all(row.split("|")[3].strip() == "5" for row in rows)
    assert (
        "Per seed 40 training-task and 12 held-out layouts" in r.output
    )  # the given layouts (10 tasks x 4), not the defaults
