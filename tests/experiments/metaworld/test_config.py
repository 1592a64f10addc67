"""The Meta-World study's design: its arms differ in one thing each, its task sets are disjoint and fixed, and bad
settings are refused by name."""

from __future__ import annotations

import pytest

from rosa.experiments.mechanism import identical_except
from rosa.experiments.metaworld.config import (
    HELD_OUT_TASKS,
    SCALES,
    TRAIN_TASKS,
    MetaWorldStudyConfig,
    arms,
    eval_specs,
    pretrain_spec,
    reproduce_command,
)
from rosa.sim import metaworld
from tests.optional import needs_metaworld


def test_arms_differ_only_where_their_names_say_and_share_bins_steps_and_objective():
    cfg = SCALES["default"]
    a = arms(cfg, seed=2)
    assert set(a) == {"baseline", "rosa", "rosa-shuffled"}
    assert identical_except(a["baseline"], a["rosa"], {"states", "ratio"}) == []
    assert identical_except(a["rosa"], a["rosa-shuffled"], {"shuffle_state_labels"}) == []
    for arm in a.values():
        assert arm.bin_sigma == 0 and arm.token_noise == 0 and not arm.freeze_vision
        assert arm.max_steps == cfg.steps and arm.demos.tasks == TRAIN_TASKS
        assert [d.seed for d in arm.bounds_from] == list(cfg.seeds)
    # A pilot on fewer seeds trains the study's own runs: the bins do not depend on which seeds run.
    assert arms(MetaWorldStudyConfig(seeds=(0, 1, 2)), 1) == arms(cfg, 1)
    assert (
        a["rosa"].ratio == 0.25 and a["rosa"].states.tasks == TRAIN_TASKS
    )  # states from training scenes only
    assert arms(cfg, 0)["rosa"].states != arms(cfg, 1)["rosa"].states  # each seed its own pool


def test_both_task_sets_are_evaluated_the_held_out_ones_on_their_split():
    cfg = SCALES["default"]
    evs = eval_specs(cfg, workers=1)
    assert evs["train"].tasks == TRAIN_TASKS and evs["train"].split == "train"
    assert evs["held_out"].tasks == HELD_OUT_TASKS and evs["held_out"].split == "unseen"
    assert evs["train"].episodes == evs["held_out"].episodes == cfg.eval_episodes


@needs_metaworld
def test_the_task_lists_are_the_replay_tables_kept_tasks():
    kept = metaworld.tasks()
    assert set(TRAIN_TASKS) == {t for t, s in kept.items() if not s.held_out}
    assert set(HELD_OUT_TASKS) == {t for t, s in kept.items() if s.held_out}


def test_the_start_is_a_vlm_whose_action_tokens_mean_nothing_unless_asked_otherwise():
    assert pretrain_spec(MetaWorldStudyConfig()).where_answer == "text"
    assert pretrain_spec(MetaWorldStudyConfig(start="bundled")).where_answer is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"held_out_tasks": ("mw_reach",)}, "held_out_tasks"),
        ({"tasks": ("pick_place",)}, "tasks"),
        ({"seeds": (0,)}, "seeds"),
        ({"seeds": (1, 1)}, "seeds"),
        ({"ratio": 0.0}, "ratio"),
        ({"start": "objects"}, "start"),
        ({"arms": ("rosa",)}, "arms"),
    ],
)
def test_bad_settings_are_refused_by_name(kwargs, field):
    with pytest.raises(ValueError, match=f"MetaWorldStudyConfig.{field}: expected"):
        MetaWorldStudyConfig(**kwargs)


def test_the_reproduce_command_names_what_differs_from_the_scale():
    assert reproduce_command("default", SCALES["default"]) == "rosa experiment metaworld --scale default"
    pilot = MetaWorldStudyConfig(seeds=(0, 1, 2), steps=2000)
    assert (
        reproduce_command("default", pilot)
        == "rosa experiment metaworld --scale default --seeds 0,1,2 --steps 2000"
    )
