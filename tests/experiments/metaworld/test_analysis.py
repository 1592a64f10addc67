"""The Meta-World study's analysis decides by the protocol's rule, in the protocol's order."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.experiments.metaworld.analysis import (
    analyse,
    interaction_test,
    power_table,
    simulate_interaction_power,
)
from rosa.experiments.metaworld.config import MetaWorldStudyConfig

PRIOR_M = 0.10  # a constant answer's state error: the check asks ROSA for <= min(5 cm, half of it)


def _episodes(row: np.ndarray, task: str) -> list:
    return [[task, i, 5000 + i, bool(v)] for i, v in enumerate(row)]


def _per_arm(train: dict[str, np.ndarray], held: dict[str, np.ndarray], state_cm: float = 3.0) -> dict:
    out = {}
    for name in train:
        seeds = {}
        for s in range(len(train[name])):
            seeds[str(s)] = {
                "train": _episodes(train[name][s], "mw_reach"),
                "held_out": _episodes(held[name][s], "mw_drawer_open"),
                "state": {"pos_err_m": (state_cm if name == "rosa" else 9.0) / 100},
                "steps": 300, "bounds": [[0.0] * 7, [1.0] * 7],
                "objective": {"bin_sigma": 0.0, "token_noise": 0.0},
            }  # fmt: skip
        out[name] = {"seeds": seeds}
    return out


def _draw(rng: np.random.Generator, p: float, seeds: int, layouts: int) -> np.ndarray:
    return (rng.random((seeds, layouts)) < p).astype(float)


def test_a_larger_held_out_gain_beating_both_controls_is_generalisation():
    cfg = MetaWorldStudyConfig(seeds=(0, 1, 2, 3, 4))
    rng = np.random.default_rng(0)
    base_tr, base_h = _draw(rng, 0.3, 5, 80), _draw(rng, 0.1, 5, 30)
    rosa_h = np.maximum(base_h, _draw(rng, 0.4, 5, 30))  # a held-out gain, none on the training tasks
    a = analyse(
        cfg,
        _per_arm({"baseline": base_tr, "rosa": base_tr, "rosa-shuffled": base_tr},
                 {"baseline": base_h, "rosa": rosa_h, "rosa-shuffled": base_h}),
        PRIOR_M,
    )  # fmt: skip
    assert a["verdict"].startswith("ROSA generalises"), a["verdict"]
    assert a["tests"]["interaction"]["p"] < 0.05 and a["checks"]["manipulation"]
    assert a["arms"]["rosa"]["held_out"]["sr_std"] == pytest.approx(np.std(100 * rosa_h.mean(1), ddof=1))


def test_the_rule_stops_at_the_first_failed_condition():
    rng = np.random.default_rng(1)
    tr, h = _draw(rng, 0.3, 5, 80), _draw(rng, 0.1, 5, 30)
    same = {"baseline": tr, "rosa": tr, "rosa-shuffled": tr}, {"baseline": h, "rosa": h, "rosa-shuffled": h}
    five = MetaWorldStudyConfig(seeds=(0, 1, 2, 3, 4))
    assert analyse(five, _per_arm(*same, state_cm=7.0), PRIOR_M)["verdict"].startswith(
        "inconclusive: the manip"
    )
    assert analyse(five, _per_arm(*same), PRIOR_M)["verdict"].startswith("no larger gain on held-out tasks")
    zero = np.zeros((5, 30))
    floor = analyse(five, _per_arm(same[0], {"baseline": zero, "rosa": zero, "rosa-shuffled": zero}), PRIOR_M)
    assert floor["verdict"].startswith("floor:")
    three = MetaWorldStudyConfig(seeds=(0, 1, 2))
    sub = ({k: v[:3] for k, v in same[0].items()}, {k: v[:3] for k, v in same[1].items()})
    assert analyse(three, _per_arm(*sub), PRIOR_M)["verdict"].startswith("pilot (3 seeds")
    # A seed missing from one arm: no verdict, and that seed is not analysed.
    partial = _per_arm(*same)
    del partial["rosa"]["seeds"]["4"]
    assert analyse(five, partial, PRIOR_M)["verdict"].startswith("incomplete: 4 of 5 seeds")


def test_the_interaction_is_the_held_out_gain_minus_the_training_gain():
    t = interaction_test(np.array([0.2, 0.1, 0.3]), np.array([0.1, 0.1, 0.0]))
    assert t["mean"] == pytest.approx((0.1 + 0.0 + 0.3) / 3)
    assert t["p"] == pytest.approx(2 / 8)  # exact sign flips: {+,+,+} and {+,0 either way,+} of 8
    assert t["low"] <= t["mean"] <= t["high"]


def test_power_is_zero_below_five_seeds_and_high_against_the_papers_gain():
    cfg = MetaWorldStudyConfig()
    paper = (0.28, 0.43, 0.07, 0.42)
    assert simulate_interaction_power(cfg, paper, seeds=3, sims=30) == 0.0  # 1/8 is the smallest p
    assert simulate_interaction_power(cfg, paper, seeds=5, sims=60) > 0.7
    null = simulate_interaction_power(cfg, (0.28, 0.05, 0.07, 0.07), seeds=5, sims=60)
    assert null < 0.2
    rows = power_table(cfg, seed_counts=(5,), sims=5)
    assert [r["seeds"] for r in rows] == [5] * 4 and all(0 <= r["power"] <= 1 for r in rows)
