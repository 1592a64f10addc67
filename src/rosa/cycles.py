"""Whether a policy is caught in a cycle: its last actions one and the same (``stalled``) or two or three in turn
(``looping``). Closed-loop evaluation labels episodes that ran out their steps so, and robot control may stop on it.

Why separate labels: a greedy policy that asks for the pose the arm already holds sees nearly the same image and
answers the same, so it repeats one action to the step limit (stalled); one that sends the arm back and forth
between two or three poses does the same in a cycle (looping). In the demo's pick_place failures these are wrong
guesses of the task's phase (docs/research/2026-12-19-demo-100-demos-frozen-tower.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LOOP_STEPS = 6
"""How many of the last actions must repeat for a cycle to count."""
MAX_LOOP_PERIOD = 3
"""The longest cycle that counts (in actions)."""


def cycle_label(period: int | None) -> str:
    """The failure label of an episode that ran out its steps, from :func:`loop_period` of its actions."""
    return "max_steps" if period is None else "stalled" if period == 1 else "looping"


def loop_period(
    actions: Sequence[np.ndarray], n: int = LOOP_STEPS, max_period: int = MAX_LOOP_PERIOD
) -> int | None:
    """The smallest period ``p <= max_period`` of the last ``n`` actions (each of them equals the one ``p`` steps
    before it, within those ``n``; a policy's actions are decoded bins, so exactly equal), or None. 1: the same
    action ``n`` times; 2: two actions in turn."""
    if len(actions) < n:
        return None
    last = actions[-n:]
    for p in range(1, max_period + 1):
        if all(np.array_equal(last[i], last[i - p]) for i in range(p, n)):
            return p
    return None
