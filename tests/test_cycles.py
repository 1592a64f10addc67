"""Loop detection: the period of a policy's last actions and the label an episode that ran out its steps gets."""

from __future__ import annotations

import numpy as np

from rosa.cycles import cycle_label, loop_period


def test_the_period_of_the_last_actions_counts_only_the_last_six():
    a, b, c = (np.full(7, v, dtype=np.float32) for v in (0, 1, 2))
    assert loop_period([c] + [a] * 6) == 1 and loop_period([c] + [a] * 5) is None  # the last 6 count
    assert loop_period([c] + [a, b] * 3) == 2 and loop_period([a, b, c] * 2) == 3
    assert loop_period([a] * 6 + [b]) is None  # moving again at the end


def test_one_action_is_stalled_a_cycle_is_looping_and_anything_else_max_steps():
    assert [cycle_label(p) for p in (1, 2, 3, None)] == ["stalled", "looping", "looping", "max_steps"]
