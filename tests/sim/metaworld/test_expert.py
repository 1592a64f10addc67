"""rosa.sim.metaworld.expert: the dense expert rests at waypoints and records the grasp where the fingers stop."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)")

from rosa.sim import make_env  # noqa: E402

SIZE = 96


def test_the_dense_expert_rests_at_waypoints_and_records_the_grasp() -> None:
    env = make_env("mw_push", image_size=SIZE)
    env.reset(seed=5)
    frames, success = env.expert().rollout(env)
    assert success
    tcp = np.array([f["pose"][:3] for f in frames])
    grip = np.array([f["pose"][6] for f in frames])
    steps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    assert (steps < 5e-4).sum() >= 2  # it comes to rest, so Algorithm 1 has stops to find
    # The recorded close is where the fingers stopped: at the puck, well below where the policy commanded it.
    close = int(np.flatnonzero(np.diff(grip) < 0)[0]) + 1
    assert tcp[close, 2] < 0.03
    env.close()
