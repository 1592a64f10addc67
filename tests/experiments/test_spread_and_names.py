"""Every table's "± std" is the sample std over seeds (undefined, and said so, for one seed); the two mean priors
and the mechanism study's recorded scale say what they are."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rosa.experiments.harness.report import fmt_ms, sample_std

BASELINE_50 = [31.4, 23.5, 29.4]  # the baseline's per-seed success at 50 demos (results/mechanism)


def test_the_spread_is_the_sample_std_and_undefined_for_one_value():
    a, b, c = BASELINE_50
    m = (a + b + c) / 3
    expected = np.sqrt(((a - m) ** 2 + (b - m) ** 2 + (c - m) ** 2) / 2)  # ddof=1
    assert sample_std(BASELINE_50) == pytest.approx(expected)
    assert f"{sample_std(BASELINE_50):.1f}" == "4.1"  # not the population std's 3.3
    assert sample_std([2.0, 4.0]) == pytest.approx(np.sqrt(2.0))
    assert sample_std([5.0]) is None and sample_std([]) is None
    assert fmt_ms(28.1, 4.146) == "28.1 ± 4.1" and fmt_ms(28.1, None) == "28.1 (n=1)"
    assert fmt_ms(8.25, None, 2) == "8.25 (n=1)"


def _eval(sr: float, per_task: dict[str, float]) -> dict:
    return {
        "average": {"success_rate_mean": sr},
        "tasks": {
            t: {"success_rate_mean": v, "episodes": 10, "failure_reasons": {}} for t, v in per_task.items()
        },
        "failure_reasons": {},
        "provenance": {},
    }


@pytest.mark.parametrize("seeds", [(0, 1, 2), (0,)])
def test_over_seeds_reports_the_sample_std(tmp_path, monkeypatch, seeds):
    from rosa.experiments.harness.study import Experiment, get_scale, sr_cell

    exp = Experiment("ratio", replace(get_scale("tiny"), seeds=seeds), tmp_path, progress=False)
    results = {s: _eval(BASELINE_50[s], {"pick_place": 10.0 * (s + 1)}) for s in range(3)}
    monkeypatch.setattr(exp, "evaluate", lambda arm, ev=None: results[arm])
    monkeypatch.setattr(exp.ws, "run_dir", lambda arm, pre=None: tmp_path / f"run-{arm}")
    r = exp.over_seeds(lambda s: s)
    vals = BASELINE_50[: len(seeds)]
    assert r["per_seed"] == vals and r["sr_mean"] == pytest.approx(np.mean(vals))
    if len(seeds) == 3:
        assert r["sr_std"] == pytest.approx(np.std(vals, ddof=1))
        assert r["per_task"]["pick_place"]["std"] == pytest.approx(10.0)  # 10, 20, 30
        assert sr_cell(r) == "28.1 ± 4.1"
    else:
        assert r["sr_std"] is None and r["per_task"]["pick_place"]["std"] is None
        assert sr_cell(r) == "31.4 (n=1)"


def test_mechanism_summary_and_unseen_summary_use_the_sample_std():
    from rosa.experiments.mechanism import MechanismConfig, _ms, summarise
    from rosa.experiments.unseen import _summary

    per_arm = {
        name: {
            "seeds": {
                str(i): {
                    "offline": {"pos_err_m": e},
                    "state": {"pos_err_m": 0.1, "yaw_err_deg": 40.0, "gripper_acc": 0.5},
                    "closed_loop": {"sr": sr, "successes": 1, "episodes": 51},
                }
                for i, (e, sr) in enumerate(zip([0.0825, 0.0806, 0.0830], BASELINE_50, strict=True))
            }
        }
        for name in ("baseline", "rosa")
    }
    s = summarise(MechanismConfig(), per_arm)
    assert s["baseline"]["sr"]["std"] == pytest.approx(np.std(BASELINE_50, ddof=1))
    assert s["baseline"]["offline_cm"]["std"] == pytest.approx(np.std([8.25, 8.06, 8.30], ddof=1))
    assert s["baseline"]["state_cm"]["std"] == 0.0  # three equal values: a real zero, shown as one
    one = summarise(MechanismConfig(), {n: {"seeds": {"0": a["seeds"]["0"]}} for n, a in per_arm.items()})
    assert one["baseline"]["sr"]["std"] is None and _ms(one["baseline"]["sr"]) == "31.4 (n=1)"

    seeds = {
        str(i): {
            "seen": {"pick_place": {"episodes": 10, "successes": k}},
            "unseen": {"pick_place": {"v": {"episodes": 10, "successes": k}}},
        }
        for i, k in enumerate([1, 2, 6])
    }
    summ = _summary(seeds, {"pick_place": ["v"]})
    assert summ["seen"]["std"] == pytest.approx(np.std([10.0, 20.0, 60.0], ddof=1))
    assert _summary({"0": seeds["0"]}, {"pick_place": ["v"]})["unseen"]["std"] is None


def test_the_demo_spread_over_repeats_is_the_sample_std():
    from rosa.experiments.demo import repeat_std

    res = {
        "tasks": {"a": {"per_repeat": [20.0, 40.0, 30.0]}, "b": {"per_repeat": [60.0, 60.0, 90.0]}},
        "average": {"success_rate_std": 0.0},
    }
    assert repeat_std(res, "a") == pytest.approx(10.0)
    assert repeat_std(res) == pytest.approx(np.std([40.0, 50.0, 60.0], ddof=1))  # per-repeat averages
    assert repeat_std({"tasks": {"a": {"per_repeat": [20.0]}}}, "a") is None


def test_the_mechanism_study_records_the_objective_its_arms_ran_with():
    from rosa.experiments.mechanism import MECHANISM_SCALES, arms, study_scale

    cfg = MECHANISM_SCALES["default"]
    sc = study_scale("default", cfg, samples_per_scene=12)
    arm = arms(cfg, 0, 12)["baseline"]
    assert (sc.bin_sigma, sc.token_noise) == (arm.bin_sigma, arm.token_noise) == (16.0, 8.0)
    assert sc.imagebc is False and sc.samples_per_scene == 12 and sc.seeds == cfg.seeds


def test_the_priors_and_their_table_rows_have_distinct_names(tmp_path):
    from rosa.experiments.harness.study import Experiment, get_scale
    from rosa.experiments.mechanism import global_mean_prior_of
    from rosa.experiments.probe import LEGACY_PRIOR, PRIOR, probe_report

    assert PRIOR == "global-mean prior"
    assert global_mean_prior_of({"prior": {"pos_err_m": 0.149}}) == {"pos_err_m": 0.149}  # older results.json
    assert global_mean_prior_of({"global_mean_prior": {"pos_err_m": 0.149}}) == {"pos_err_m": 0.149}
    row = {
        k: (0.1, None) for k in ("acc", "mse", "pos_err_m", "roll_err_deg", "pitch_err_deg", "yaw_err_deg")
    }
    exp = Experiment("probe", get_scale("tiny"), tmp_path, progress=False)
    exp.out.mkdir(parents=True)
    results = {"probe": {LEGACY_PRIOR: row | {"gripper_acc": (0.5, None)}}}
    md = probe_report(exp, results).to_markdown(exp.out)
    assert "| global-mean prior | - | 10 (n=1) |" in md and LEGACY_PRIOR not in md
