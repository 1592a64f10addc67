"""``rosa experiment confirmatory``: its arms differ in one thing each, every seed draws its own data, and the analysis
decides by the rule the protocol fixed."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rosa.experiments.confirmatory import (
    SCALES,
    ConfirmatoryConfig,
    analyse,
    arms,
    compare_presets,
    experiment_for,
    pretrain_spec,
    ratio_label,
    report,
    run_confirmatory,
    study_status,
)
from rosa.experiments.mechanism import identical_except
from tests.experiments.replay import forbid_recompute


def test_arms_differ_only_where_their_names_say_and_match_the_papers_recipe():
    cfg = SCALES["default"]
    a = arms(cfg, seed=3)
    assert set(a) == {"baseline", "rosa", "rosa-shuffled"}
    assert identical_except(a["baseline"], a["rosa"], {"states", "ratio"}) == []
    assert identical_except(a["rosa"], a["rosa-shuffled"], {"shuffle_state_labels"}) == []
    for arm in a.values():  # one-hot CE, the tower trained, equal steps, one set of bins for every seed
        assert arm.bin_sigma == 0 and arm.token_noise == 0 and not arm.freeze_vision
        assert arm.max_steps == cfg.steps
        assert [d.seed for d in arm.bounds_from] == list(cfg.seeds)
    assert a["rosa"].ratio == 0.25 and a["rosa"].states.workspace_from == a["rosa"].demos


def test_each_seed_draws_its_own_demos_and_states_and_the_start_never_saw_the_arm():
    cfg = SCALES["default"]
    a0, a1 = arms(cfg, 0), arms(cfg, 1)
    assert a0["rosa"].demos != a1["rosa"].demos and a0["rosa"].states != a1["rosa"].states
    assert a0["rosa"].bounds_from == a1["rosa"].bounds_from
    pre = pretrain_spec(cfg)
    assert pre.arm_fraction == 0.0 and pre.where_answer == "text"
    assert pretrain_spec(ConfirmatoryConfig(start="bundled")).where_answer is None
    arm_text = pretrain_spec(ConfirmatoryConfig(start="arm-text"))  # the arm asked about, answered in text
    assert arm_text.where_answer == "text" and arm_text.arm_fraction is None
    with pytest.raises(ValueError, match="ConfirmatoryConfig.start"):
        ConfirmatoryConfig(start="web")
    with pytest.raises(ValueError, match="ConfirmatoryConfig.seeds"):
        ConfirmatoryConfig(seeds=(0,))
    with pytest.raises(ValueError, match=r"ConfirmatoryConfig.preset: expected one of \['xs', 'xs-vit'\]"):
        ConfirmatoryConfig(preset="xs-clip")


def _per_arm(success: dict[str, np.ndarray], state_cm: float = 3.0, steps: int = 100) -> dict:
    """Per-arm records as run_confirmatory writes them, from (seeds x layouts) 0/1 matrices."""
    out = {}
    for name, m in success.items():
        seeds = {}
        for s, row in enumerate(m):
            eps = [["pick_place", i, 1000 + i, bool(v)] for i, v in enumerate(row)]
            err = state_cm / 100 if name == "rosa" else 0.15
            seeds[str(s)] = {"episodes": eps, "steps": steps, "bounds": [[0.0] * 7, [1.0] * 7],
                             "state": {"pos_err_m": err, "yaw_err_deg": 10.0, "gripper_acc": 0.9},
                             "keyframes": {"pos_err_m": 0.08}}  # fmt: skip
        out[name] = {"seeds": seeds}
    return out


def test_the_verdict_follows_the_protocols_rule():
    cfg = ConfirmatoryConfig(seeds=(0, 1, 2, 3, 4))
    rng = np.random.default_rng(0)
    base = (rng.random((5, 120)) < 0.3).astype(float)
    gain = np.maximum(base, (rng.random((5, 120)) < 0.2).astype(float))
    helps = analyse(cfg, _per_arm({"baseline": base, "rosa": gain, "rosa-shuffled": base}))
    assert helps["verdict"].startswith("ROSA helps")
    assert helps["checks"]["identical_bounds"] and helps["checks"]["identical_steps"]
    assert helps["arms"]["rosa"]["sr_std"] == pytest.approx(np.std(100 * gain.mean(1), ddof=1))
    # The same gain without the manipulation check passing decides nothing.
    unlearnt = analyse(cfg, _per_arm({"baseline": base, "rosa": gain, "rosa-shuffled": base}, state_cm=9.0))
    assert unlearnt["verdict"].startswith("inconclusive: the manipulation check failed")
    # Identical arms: the interval is tight around 0 and excludes the paper's +7 points.
    same = analyse(cfg, _per_arm({"baseline": base, "rosa": base, "rosa-shuffled": base}))
    assert same["verdict"].startswith("no effect of the paper's size")
    # Unequal steps make the comparison invalid, and missing seeds give no verdict.
    recs = _per_arm({"baseline": base, "rosa": gain, "rosa-shuffled": base})
    recs["rosa"]["seeds"]["0"]["steps"] = 130
    assert analyse(cfg, recs)["verdict"].startswith("invalid")
    del recs["rosa"]["seeds"]["4"]
    assert analyse(cfg, recs)["verdict"].startswith("incomplete: 4 of 5 seeds")


def test_the_report_names_the_primary_test_and_prints_its_p(tmp_path):
    cfg = ConfirmatoryConfig(seeds=(0, 1, 2, 3, 4))
    rng = np.random.default_rng(1)
    base = (rng.random((5, 60)) < 0.3).astype(float)
    gain = np.maximum(base, (rng.random((5, 60)) < 0.1).astype(float))
    a = analyse(cfg, _per_arm({"baseline": base, "rosa": gain, "rosa-shuffled": base}))
    md = report(cfg, {"analysis": a, "command": "rosa experiment confirmatory"}, tmp_path).to_markdown(
        tmp_path
    )
    # The protocol's primary test is the exact sign-flip over seeds; the t-test over seeds is only reported.
    assert "exact one-sided sign-flip test over seeds" in md and "one-sided t-test over seeds" not in md
    primary = a["tests"]["rosa_vs_baseline"]["primary"]
    row = next(line for line in md.splitlines() if line.startswith("| rosa vs baseline"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == f"{primary['p']:.3f}" and cells[4] == f"{primary['t_p']:.3f}"
    assert f"{primary['p']:.3f}" != f"{primary['t_p']:.3f}"  # so the two columns can be told apart


def test_layouts_that_differ_between_arms_break_the_pairing_loudly():
    cfg = ConfirmatoryConfig(seeds=(0, 1))
    m = np.zeros((2, 4))
    recs = _per_arm({"baseline": m, "rosa": m, "rosa-shuffled": m})
    recs["rosa"]["seeds"]["1"]["episodes"][0][2] = 5
    with pytest.raises(ValueError, match="pairing is broken"):
        analyse(cfg, recs)


@pytest.mark.slow
def test_tiny_study_runs_end_to_end_and_reuses_its_records(tmp_path, monkeypatch):

    out = run_confirmatory("tiny", tmp_path, workers=1, progress=False)
    res = json.loads((out / "results.json").read_text())
    a = res["analysis"]
    assert a["seeds_complete"] == ["0", "1"] and a["checks"]["identical_bounds"]
    assert a["checks"]["identical_steps"] and a["checks"]["steps"] == [SCALES["tiny"].steps]
    assert a["checks"]["one_hot_ce"]
    assert a["checks"]["layouts_per_seed"] == 2
    for name, arm in res["arms"].items():
        for rec in arm["seeds"].values():
            assert len(rec["episodes"]) == 2 and "pos_err_m" in rec["state"], name
    assert res["start"]["spec"]["where_answer"] == "text"
    assert (out / "table.md").read_text().count("rosa-shuffled") >= 1
    # The architecture hypothesis' split is measured on every finished seed and shown per keyframe.
    assert sorted(a["keyframes"]["split_cm"]["rosa"]) == ["0", "1"]
    assert "per keyframe" in (out / "table.md").read_text()
    # A rerun trains nothing: every figure comes from the run records.
    again = run_confirmatory("tiny", tmp_path, workers=1, progress=False, finished_only=True)
    assert json.loads((again / "results.json").read_text())["analysis"] == a
    # ...also on a fresh machine that has only the committed records: nothing is collected, trained or measured.
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(tmp_path / "run-records-tiny.json", fresh)

    forbid_recompute(monkeypatch)
    replay = run_confirmatory("tiny", fresh, workers=1, progress=False, finished_only=True)
    assert json.loads((replay / "results.json").read_text())["analysis"] == a
    assert not (fresh / "work-tiny" / "runs").exists()


def test_the_patch_token_architecture_runs_the_same_study_beside_the_keypoint_one(tmp_path):
    # The architecture is one option: its own start (pretrained for it, phase 1 through the patch head), its own
    # results folder, the same arms and analysis.
    out = run_confirmatory(
        "tiny", tmp_path, workers=1, progress=False, preset="xs-vit", only=(("baseline", 0), ("rosa", 0))
    )
    assert out.name == "confirmatory-xs-vit-tiny"
    res = json.loads((out / "results.json").read_text())
    assert "--preset xs-vit" in res["command"]
    assert res["start"]["spec"]["preset"] == "xs-vit" and res["start"]["spec"]["where_answer"] == "text"
    for arm in ("baseline", "rosa"):
        rec = res["arms"][arm]["seeds"]["0"]
        assert len(rec["episodes"]) == 2
        model = json.loads(
            (tmp_path / "work-tiny" / "runs" / rec["run"] / "final" / "config.json").read_text()
        )
        assert model["vision_config"]["model_type"] == "clip_vision_model"


def test_the_architecture_comparison_names_a_study_not_yet_run(tmp_path):
    with pytest.raises(ValueError, match="two distinct presets"):
        compare_presets(("xs",), "tiny", tmp_path)
    run_confirmatory("tiny", tmp_path, workers=1, progress=False, only=(("baseline", 0),))
    with pytest.raises(ValueError, match="have no finished seeds"):  # nothing of either is complete
        compare_presets(("xs", "xs-vit"), "tiny", tmp_path)
    assert len(list((tmp_path / "work-tiny" / "runs").iterdir())) == 1  # the comparison trained nothing


def test_one_pair_at_a_time_for_parallel_processes(tmp_path):
    out = run_confirmatory("tiny", tmp_path, workers=1, progress=False, only=(("baseline", 1),))
    res = json.loads((out / "results.json").read_text())
    assert list(res["arms"]["baseline"]["seeds"]) == ["1"] and not res["arms"]["rosa"]["seeds"]
    assert "rosa seed 0" in res["missing"] and res["analysis"]["verdict"] == "not run"
    # Its status names where each run stands and no outcome.
    status = {(r["arm"], r["seed"]): r["status"] for r in study_status("tiny", tmp_path)}
    assert status.pop(("baseline", 1)) == "finished" and set(status.values()) == {"not started"}
    run = (
        tmp_path
        / "work-tiny"
        / "runs"
        / next(r["run"] for r in study_status("tiny", tmp_path) if r["arm"] == "rosa")
    )
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text('{"step": 2, "loss": 1.0}\n{"step": 3, "lo')  # the trainer mid-write
    rows = study_status("tiny", tmp_path)
    assert f"training: step 2 of {SCALES['tiny'].steps}" in {r["status"] for r in rows}
    assert not any("loss" in r["status"] or "%" in r["status"] for r in rows)
    with pytest.raises(ValueError, match="not arm:seed pairs"):
        run_confirmatory("tiny", tmp_path, workers=1, progress=False, only=(("rosa", 9),))


def test_another_ratio_keeps_its_own_folder_and_pilot_gate(tmp_path):
    # A pilot at 1:2 must not overwrite (or open) the gate the 1:4 pilot recorded.
    paper = experiment_for(ConfirmatoryConfig(), "default", tmp_path, 1, False)
    half = experiment_for(ConfirmatoryConfig(ratio=0.5), "default", tmp_path, 1, False)
    assert paper.out.name == "confirmatory" and half.out.name == "confirmatory-1to2"
    vit = ConfirmatoryConfig(ratio=1.0, preset="xs-vit", start="arm-text")
    assert experiment_for(vit, "default", tmp_path, 1, False).out.name == "confirmatory-arm-text-xs-vit-1to1"
    assert ratio_label(0.3) == "ratio-0.3"


def test_no_study_run_before_a_pilot_passed_the_check(tmp_path):
    # With no pilot in --results at all, the message says where a pilot committed elsewhere must go.
    with pytest.raises(ValueError, match="no study run before a pilot passes.*copy it to .*pilot.json"):
        run_confirmatory("tiny", tmp_path, workers=1, progress=False, require_pilot=True)
    out = tmp_path / "confirmatory-tiny"
    out.mkdir(parents=True)
    (out / "pilot.json").write_text(json.dumps({"choice": f"L = {SCALES['tiny'].steps + 1}"}))
    with pytest.raises(ValueError, match="'L = 5'"):  # a pilot at another length does not open it
        run_confirmatory("tiny", tmp_path, workers=1, progress=False, require_pilot=True)
    assert not (tmp_path / "work-tiny" / "runs").exists()  # refused before anything trained
