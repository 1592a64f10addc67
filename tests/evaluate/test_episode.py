"""One episode of the protocol (rosa.evaluate.episode): the fixed test seeds, and how an episode that runs out
its steps is labelled."""

from __future__ import annotations

import pytest

from rosa.core import EVAL_SEED_START, check_train_seed, eval_seed
from rosa.data.collection import derive_seed
from rosa.evaluate.config import EpisodeSpec, EvalConfig
from rosa.evaluate.episode import episode_specs, run_episode
from rosa.sim.tasks.base import top_down

TASK = "pick_place"


def test_a_policy_caught_in_a_cycle_is_recorded_as_stalled_or_looping(tmp_path):
    class Cycle:  # visits the first `period` of five poses in turn; period 5 is past MAX_LOOP_PERIOD
        def __init__(self, period: int) -> None:
            self.period = period

        def reset(self, env, seed):
            self.k = 0

        def act(self, env, obs):
            self.k += 1
            return top_down([0.5, 0.03 * (self.k % self.period), 0.3], 0.0, 1.0)

    cfg = EvalConfig(policy="random", tasks=(TASK,), out=str(tmp_path / "loop"), max_steps=12, videos=0)
    spec = EpisodeSpec(TASK, 0, 0, eval_seed(TASK, 0, 0), None, False)
    reasons = {p: run_episode(spec, cfg, Cycle(p), 96, tmp_path) for p in (1, 2, 5)}
    assert {p: (r.reason, r.steps, r.success) for p, r in reasons.items()} == {
        1: ("stalled", 12, False),
        2: ("looping", 12, False),
        5: ("max_steps", 12, False),
    }


def test_eval_seeds_are_disjoint_from_training_seeds():
    seeds = {eval_seed(t, r, i) for t in ("pick_place", "open_drawer") for r in range(3) for i in range(25)}
    assert len(seeds) == 150 and min(seeds) >= EVAL_SEED_START
    with pytest.raises(ValueError, match="reserved for evaluation"):
        check_train_seed(min(seeds))
    assert check_train_seed(EVAL_SEED_START - 1) == EVAL_SEED_START - 1
    # Every layout seed the collectors derive stays on the training side.
    derived = [
        derive_seed(base, task, slot, attempt)
        for base in (0, 7, 2**40)
        for task in ("pick_place", "a")
        for slot in range(50)
        for attempt in range(3)
    ]
    assert max(derived) < EVAL_SEED_START and not seeds & set(derived)


def test_episode_specs_cycle_the_variants_on_fixed_seeds_and_film_the_first_episodes():
    cfg = EvalConfig(policy="oracle", tasks=(TASK,), out="x", episodes=3, repeats=2, videos=2, split="unseen")
    specs = episode_specs(cfg, {TASK: ["a", "b"]})
    assert [(s.repeat, s.index, s.variant, s.record_video) for s in specs] == [
        (0, 0, "a", True),
        (0, 1, "b", True),
        (0, 2, "a", False),
        (1, 0, "a", False),
        (1, 1, "b", False),
        (1, 2, "a", False),
    ]
    assert [s.seed for s in specs] == [eval_seed(TASK, s.repeat, s.index) for s in specs]
    assert len({s.key for s in specs}) == len(specs)
