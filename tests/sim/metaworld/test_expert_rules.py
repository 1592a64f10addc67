"""rosa.sim.metaworld.expert's recording rules on a point hand: where the dense expert pauses and where it records
the grasp (no Meta-World needed, so the rules are pinned down exactly)."""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from rosa.core import GRIPPER_DIM
from rosa.data.keyframes import extract_keyframes
from rosa.sim.metaworld.expert import REST_STEP, DenseExpert, _turns

Policy = Callable[["PointHand", int], tuple[np.ndarray, bool]]  # (hand, step) -> (delta, close)


class PointHand:
    """Meta-World's hand reduced to what the expert reads: a mocap point that moves 1 cm per unit of (clipped) delta
    action and lags by one step, and fingers that close at 3 mm per step."""

    def __init__(self, done_after: int) -> None:
        self.pos = np.zeros(3)
        self.velocity = np.zeros(3)
        self.finger, self.open_, self.steps, self.done_after = 0.0, True, 0, done_after
        model = SimpleNamespace(jnt_qposadr=np.array([0]), joint=lambda name: SimpleNamespace(id=0))
        self.sim = SimpleNamespace(model=model, data=SimpleNamespace(qpos=np.zeros(1)))
        self.mw_obs = self

    def control_step(self, delta: np.ndarray, open_: bool) -> dict:
        self.pos = self.pos + self.velocity
        self.velocity = 0.01 * np.clip(delta, -1.0, 1.0)
        self.open_ = open_
        goal = 0.0 if open_ else 0.04
        self.finger += float(np.clip(goal - self.finger, -0.003, 0.003))
        self.sim.data.qpos = np.array([self.finger])
        self.steps += 1
        return {"success": self.steps >= self.done_after}

    def tcp_position(self) -> np.ndarray:
        return self.pos.copy()

    def state(self) -> np.ndarray:
        return np.array([*self.pos, 0.0, 0.0, 0.0, float(self.open_)], dtype=np.float32)

    def current_frame(self) -> dict:
        return {"pose": self.state(), "gripper": float(self.open_), "qpos": self.sim.data.qpos.copy()}


class ScriptedPolicy:
    """A policy as Meta-World's are: ``get_action(obs)`` -> [dx, dy, dz, effort]; here from a function of the hand
    and of the number of actions asked for so far."""

    def __init__(self, fn: Policy) -> None:
        self.fn, self.calls = fn, 0

    def get_action(self, hand: PointHand) -> np.ndarray:
        delta, close = self.fn(hand, self.calls)
        self.calls += 1
        return np.array([*delta, 1.0 if close else -1.0])


def run(fn: Policy, done_after: int = 10**6, max_steps: int = 200) -> tuple[list[dict], np.ndarray]:
    hand = PointHand(done_after)
    frames, _ = DenseExpert(ScriptedPolicy(fn), max_control_steps=max_steps, after_success=0).rollout(hand)
    return frames, np.array([f["pose"][:3] for f in frames])


def test_turns_needs_two_real_moves_apart() -> None:
    assert _turns(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    assert not _turns(np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.3, 0.0]))  # 17 degrees
    assert not _turns(np.array([0.05, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))  # too small to be a move


def test_a_gradual_arc_is_cut_into_waypoints() -> None:
    # The heading turns 3 degrees a step, never 30 between two steps: only the turn since the last pause sees it.
    def arc(hand: PointHand, k: int) -> tuple[np.ndarray, bool]:
        a = np.deg2rad(3.0 * min(k, 60))
        return 0.5 * np.array([np.cos(a), np.sin(a), 0.0]), False

    frames, tcp = run(arc, max_steps=61)
    rests = int((np.linalg.norm(np.diff(tcp, axis=0), axis=1) < REST_STEP).sum())
    assert rests >= 5  # 180 degrees of arc, a pause at least every 30
    grippers = np.array([f["pose"][GRIPPER_DIM] for f in frames])
    assert len(extract_keyframes(tcp, grippers)) >= 6


def test_moving_off_from_a_hold_waits_for_the_fingers() -> None:
    # Close at the bottom of a descent, hold two steps (the fingers need ~14), then move off sideways.
    def grasp(hand: PointHand, k: int) -> tuple[np.ndarray, bool]:
        if k < 10:
            return np.array([0.0, 0.0, -0.5]), k == 9
        return (np.zeros(3) if k < 12 else np.array([0.5, 0.0, 0.0])), True

    frames, tcp = run(grasp, max_steps=40)
    grippers = np.array([f["pose"][GRIPPER_DIM] for f in frames])
    close = int(np.flatnonzero(grippers < 0.5)[0])
    assert abs(tcp[close, 0]) < 1e-9  # the recorded grasp is where the hand held, not on the way to the side
    assert abs(frames[close]["qpos"][0] - 0.04) < 1e-9  # and the fingers are shut there


def test_a_close_on_the_first_step_is_recorded_where_the_fingers_stop() -> None:
    # Sweep-into's hand can start at the cube: the policy closes from its first step while it descends.
    def descend_closing(hand: PointHand, k: int) -> tuple[np.ndarray, bool]:
        return (np.array([0.0, 0.0, -0.5]) if k < 6 else np.array([0.5, 0.0, 0.0])), True

    frames, tcp = run(descend_closing, max_steps=40)
    grippers = np.array([f["pose"][GRIPPER_DIM] for f in frames])
    assert grippers[0] == 1.0  # not closed from the start, which a replay would execute above the object
    close = int(np.flatnonzero(grippers < 0.5)[0])
    assert tcp[close, 2] < -0.025  # at the bottom of the descent
