"""Closed-loop evaluation, following the protocol the paper borrows from PerAct (Sec. 4.1).

* Every test episode comes from a fixed, pre-generated seed (:func:`rosa.core.eval_seed`), disjoint
  by construction from every training-side seed (those are all below ``EVAL_SEED_START``).
* An episode runs for at most ``max_steps`` (25) keyframe moves. An invalid action (unreachable,
  IK failure, collision) ends it as a failure with the reason recorded. Success is the task's
  predicate. An episode that runs out its steps is recorded as ``stalled`` when its last
  ``LOOP_STEPS`` actions were one and the same, ``looping`` when they cycle through two or three
  actions, else as ``max_steps``: the labels only tell a policy caught in a cycle from one still
  searching; every episode still runs all its steps.
* ``episodes`` per task, repeated ``repeats`` times on different seeds; we report the per-task
  success rate as mean +- std over repeats and the average over tasks.

Episodes run in worker processes. Each finished episode is appended to ``OUT/episodes.jsonl``; a
killed evaluation restarted with the same command skips finished episodes, so no episode appears
twice in the record. Policies are deterministic (greedy decoding) and envs are seeded, so the same
policy and seeds give the same result.

The package, one module per job: :mod:`~rosa.evaluate.config` (what to evaluate, one episode, its result),
:mod:`~rosa.evaluate.agents` (the policy and the two references), :mod:`~rosa.evaluate.episode` (the episodes'
seeds and one episode's run), :mod:`~rosa.evaluate.record` (the resumable record),
:mod:`~rosa.evaluate.workers` (the worker processes), :mod:`~rosa.evaluate.run` (:func:`evaluate`) and
:mod:`~rosa.evaluate.summary` (success rates, ``eval.md``, the terminal table). Their public names are
re-exported here.
"""

from __future__ import annotations

from rosa.evaluate.agents import policy_image_size
from rosa.evaluate.config import ORACLE, RANDOM, EpisodeResult, EpisodeSpec, EvalConfig
from rosa.evaluate.episode import run_episode
from rosa.evaluate.run import evaluate
from rosa.evaluate.summary import print_summary, summarize, to_markdown

__all__ = [
    "ORACLE",
    "RANDOM",
    "EpisodeResult",
    "EpisodeSpec",
    "EvalConfig",
    "evaluate",
    "policy_image_size",
    "print_summary",
    "run_episode",
    "summarize",
    "to_markdown",
]
