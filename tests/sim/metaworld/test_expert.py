"""rosa.sim.metaworld.expert: the dense expert rests at waypoints and records the grasp where the fingers stop."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)")

from rosa.sim import make_env  # noqa: E402

SIZE = 96


def expert_rollout(task: str, seed: int = 5) -> tuple[np.ndarray, int]:
    """A successful recorded rollout's TCP path and the frame of its first recorded close."""
    env = make_env(task, image_size=SIZE)
    env.reset(seed=seed)
    frames, success = env.expert().rollout(env)
    env.close()
    assert success
    tcp = np.array([f["pose"][:3] for f in frames])
    grip = np.array([f["pose"][6] for f in frames])
    return tcp, int(np.flatnonzero(np.diff(grip) < 0)[0]) + 1


def test_the_dense_expert_rests_at_waypoints_and_records_the_grasp() -> None:
    tcp, close = expert_rollout("mw_push")
    steps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    assert (steps < 5e-4).sum() >= 2  # it comes to rest, so Algorithm 1 has stops to find
    # The recorded close is where the fingers stopped: at the puck, well below where the policy commanded it.
    assert tcp[close, 2] < 0.03


def test_pick_place_records_its_grasp_where_the_hand_holds() -> None:
    # The policy moves off towards the goal before its fingers have closed; the expert waits for them, so the grasp
    # keyframe is at the puck rather than 1-2 cm along the way.
    tcp, close = expert_rollout("mw_pick_place")
    assert np.linalg.norm(tcp[close] - tcp[close - 1]) < 1e-3
