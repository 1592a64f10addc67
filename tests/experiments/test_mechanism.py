"""``rosa experiment mechanism``: its arms differ in one thing each, and its statistics say what they should."""

from __future__ import annotations

import pytest

from rosa.experiments.harness.stats import paired_t_greater, student_t_sf
from rosa.experiments.mechanism import (
    ARMS,
    MECHANISM_SCALES,
    MechanismConfig,
    arms,
    identical_except,
    summarise,
)


def test_each_arm_differs_from_the_baseline_only_where_its_name_says():
    a = arms(MECHANISM_SCALES["default"], seed=1, samples_per_scene=12, matched_steps=300)
    assert set(a) == set(ARMS)
    base = a["baseline"]
    assert identical_except(base, a["rosa"], {"states", "ratio"}) == []
    assert identical_except(a["rosa"], a["rosa-1to1"], {"ratio"}) == []
    assert identical_except(a["rosa"], a["rosa-shuffled"], {"shuffle_state_labels"}) == []
    assert identical_except(a["rosa"], a["rosa-matched"], {"max_steps"}) == []
    assert a["rosa"].ratio == 0.25 and a["rosa-1to1"].ratio == 1.0 and a["rosa-shuffled"].shuffle_state_labels
    assert a["rosa-matched"].max_steps == 300
    # The tower is trained and the states come from the demos' own feasible workspace.
    assert not any(arm.freeze_vision for arm in a.values())
    assert a["rosa"].states is not None and a["rosa"].states.workspace_from == base.demos


def _per_arm(srs: dict[str, list[float]], errs: dict[str, list[float]]) -> dict:
    out = {}
    for name in ARMS:
        seeds = {}
        for i, e in enumerate(errs[name]):
            rec = {
                "offline": {"pos_err_m": e},
                "state": {"pos_err_m": 0.05, "yaw_err_deg": 10.0, "gripper_acc": 0.9},
            }
            if name in srs:
                sr = srs[name][i]
                rec["closed_loop"] = {"sr": sr, "successes": int(sr * 75 / 100), "episodes": 75}
            seeds[str(i)] = rec
        out[name] = {"seeds": seeds}
    return out


def test_summary_tests_rosa_against_the_baseline_and_the_shuffled_control():
    cfg = MechanismConfig()
    errs = {n: [0.05, 0.052, 0.051] for n in ARMS}
    errs["rosa"] = [0.03, 0.031, 0.029]
    srs = {"baseline": [20.0, 24.0, 21.33], "rosa": [40.0, 44.0, 41.33], "rosa-shuffled": [20.0, 24.0, 21.33]}
    s = summarise(cfg, _per_arm(srs, errs))
    t = s["tests"]
    assert t["rosa_vs_baseline"]["sr_fisher"] < 0.05 and t["rosa_vs_baseline"]["sr_paired_t"] < 0.05
    assert t["rosa_vs_rosa-shuffled"]["offline_paired_t"] < 0.05
    assert s["rosa"]["pooled"] == [30 + 33 + 30, 225]
    assert s["rosa-1to1"]["sr"] is None  # not run closed-loop
    assert s["rosa"]["sr"]["per_seed"] == {"0": 40.0, "1": 44.0, "2": 41.33}
    # No difference: no evidence.
    same = summarise(
        cfg, _per_arm({"baseline": [20.0] * 3, "rosa": [20.0] * 3}, {n: [0.05] * 3 for n in ARMS})
    )
    assert same["tests"]["rosa_vs_baseline"]["sr_paired_t"] == 0.5
    assert same["tests"]["rosa_vs_baseline"]["sr_fisher"] > 0.5


def test_student_t_tail_matches_known_values():
    # t = 2.920 is the one-sided 5 % point with 2 degrees of freedom; t = 0 is the median.
    assert student_t_sf(2.920, 2) == pytest.approx(0.05, abs=1e-4)
    assert student_t_sf(0.0, 5) == pytest.approx(0.5)
    assert student_t_sf(-1.812, 10) == pytest.approx(0.95, abs=1e-4)
    assert paired_t_greater([3.0, 4.0, 5.0], [1.0, 1.5, 2.5]) < 0.05
    with pytest.raises(ValueError, match="equal-length"):
        paired_t_greater([1.0], [2.0])


def test_a_bad_config_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown arm"):
        MechanismConfig(closed_loop=("baseline", "nope"))


def test_paired_tests_pair_by_seed_when_a_seed_is_missing():
    cfg = MechanismConfig()
    errs = {n: [0.05, 0.06, 0.07] for n in ARMS}
    errs["rosa"] = [0.04, 0.05, 0.06]
    per_arm = _per_arm({}, errs)
    del per_arm["rosa-shuffled"]["seeds"]["0"]  # not finished: the other two seeds still pair up
    s = summarise(cfg, per_arm)
    assert s["rosa-shuffled"]["offline_cm"]["per_seed"] == pytest.approx({"1": 6.0, "2": 7.0})
    # A constant 1 cm gain on both pairs (float noise aside): as strong as evidence gets.
    assert s["tests"]["rosa_vs_rosa-shuffled"]["offline_paired_t"] < 1e-6
    del per_arm["rosa-shuffled"]["seeds"]["1"]
    assert summarise(cfg, per_arm)["tests"]["rosa_vs_rosa-shuffled"]["offline_paired_t"] is None


def test_the_report_covers_a_subset_of_arms_and_names_what_is_missing(tmp_path):
    from rosa.experiments.mechanism import report

    cfg = MechanismConfig(arms=("baseline", "rosa"), closed_loop=("baseline", "rosa"))
    per_arm = _per_arm({"baseline": [20.0, 22.0], "rosa": [24.0, 26.0]}, {n: [0.05, 0.06] for n in ARMS})
    per_arm = {k: v for k, v in per_arm.items() if k in cfg.arms}
    for rec in (r for a in per_arm.values() for r in a["seeds"].values()):
        rec["offline"]["per_keyframe_m"] = {"pick_place": {"0": 0.05}}
    prior = {"pos_err_m": 0.1, "per_keyframe_m": {"pick_place": {"0": 0.1}}}
    res = {
        "arms": per_arm, "summary": summarise(cfg, per_arm), "prior": prior, "samples_per_scene": 13,
        "identical_bounds": True, "command": "rosa experiment mechanism --arms baseline,rosa",
        "missing": ["rosa seed 2"],
    }  # fmt: skip
    md = report(cfg, res, tmp_path).to_markdown(tmp_path)
    assert "| rosa vs baseline |" in md and "rosa-shuffled" not in md.split("Not trained")[0]
    assert "Not trained in this run: rosa-1to1, rosa-shuffled, rosa-matched" in md
    assert "Missing from this report (not finished when it was written): rosa seed 2." in md
    assert "| pick_place | 0 | 10.0 | 5.0 | 5.0 |" in md
