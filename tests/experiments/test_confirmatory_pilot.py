"""The confirmatory study's pilot: held-out states only, its runs are the study's own, and its rule as amended."""

from __future__ import annotations

import json

from rosa.experiments.confirmatory import SCALES, ConfirmatoryConfig, arms, pretrain_spec


def test_the_pilot_scores_held_out_states_only_and_applies_the_rule(tmp_path):
    from rosa.experiments.confirmatory import pilot_stem
    from rosa.experiments.confirmatory_pilot import pilot_choice, run_pilot

    out = run_pilot((2, 3), "tiny", tmp_path, workers=1, progress=False)
    assert out.name == "pilot" == pilot_stem(SCALES["default"])
    assert pilot_stem(ConfirmatoryConfig(state_scenes=500)) == "pilot-500-scenes"  # each pool keeps its table
    res = json.loads(out.with_suffix(".json").read_text())
    assert [r["steps"] for r in res["lengths"]] == [2, 3]
    assert all(r["state"]["pos_err_m"] > 0 for r in res["lengths"]) and res["prior"]["n"] == 20
    assert not (tmp_path / "confirmatory-tiny" / "results.json").exists()  # no closed loop, no study table
    # Its runs are the study's ROSA seed-0 runs at those lengths: the same run key.
    from dataclasses import replace

    from rosa.experiments.harness.runner import Workspace

    ws = Workspace(tmp_path / "work-tiny")
    study_arm = arms(replace(SCALES["tiny"], steps=3), 0)["rosa"]
    assert ws.run_dir(study_arm, pretrain_spec(SCALES["tiny"])).name == res["lengths"][1]["run"]
    rows = [{"steps": 3000, "state": {"pos_err_m": 0.061}}, {"steps": 6000, "state": {"pos_err_m": 0.048}}]
    assert pilot_choice(rows) == "L = 6000"
    rows[0]["state"]["pos_err_m"] = 0.049
    assert pilot_choice(rows) == "L = 3000"
    assert pilot_choice([{"steps": 3000, "state": {"pos_err_m": 0.07}}]).startswith("no length passed")
    assert pilot_choice([{"steps": 3000, "state": None}]).startswith("none yet")
    failed = [{"steps": n, "state": {"pos_err_m": 0.1}} for n in (3000, 6000, 12000)]
    assert "does not start without a passing check" in pilot_choice(failed)
    assert "does not start" in pilot_choice(failed[:2], larger_pool=True)


def test_the_power_is_recomputed_at_a_given_baseline_rate(monkeypatch):
    # The protocol recomputes power at the observed baseline when it falls outside 10-60 %.
    from typer.testing import CliRunner

    from rosa.cli import app
    from rosa.cli import experiments as cli_experiments

    seen: list[float] = []
    monkeypatch.setattr(cli_experiments, "power_table", lambda cfg, p0: (seen.append(p0), [])[1])
    r = CliRunner().invoke(app, ["experiment", "confirmatory", "--power", "--power-baseline", "8"])
    assert r.exit_code == 0, r.output
    assert seen == [0.08]
    r = CliRunner().invoke(app, ["experiment", "confirmatory", "--power", "--power-baseline", "0"])
    assert r.exit_code == 2 and "--power-baseline" in r.output
