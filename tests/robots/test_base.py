"""SafetyBox, closed-loop control and state collection against a scripted in-memory robot."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.core import STATE_INSTRUCTION
from rosa.robots import (
    MoveResult,
    Robot,
    RobotStatesConfig,
    SafetyBox,
    collect_robot_states,
    plan_robot_states,
    run_policy,
)

BOX = SafetyBox(
    low=(0.2, -0.2, 0.05), high=(0.6, 0.2, 0.4), angle_low=(-0.5, -0.5, -3.0), angle_high=(0.5, 0.5, 3.0)
)


class PointRobot:
    """Teleports to targets and reads back the pose with a small offset (like a real tracking error)."""

    def __init__(self, box: SafetyBox = BOX) -> None:
        self.safety_box = box
        self.pose = np.array([0.4, 0.0, 0.2, 0, 0, 0, 1], np.float32)
        self.moves: list[np.ndarray] = []
        self.homes = 0

    def observe(self):
        img = np.full((16, 16, 3), int(self.pose[0] * 100), np.uint8)
        return img, self.pose + np.float32(0.001)

    def move_to(self, action):
        check = self.safety_box.check(action)
        if not check.ok:
            return MoveResult(False, check.reason, moved=False)
        self.moves.append(np.asarray(action, np.float32))
        self.pose = np.asarray(action, np.float32).copy()
        return MoveResult(True, state=self.pose, success=bool(self.pose[6] == 0 and self.pose[2] < 0.1))

    def home(self):
        self.homes += 1
        return self.move_to(np.array([0.4, 0.0, 0.2, 0, 0, 0, 1], np.float32))

    def close(self):
        pass


def test_safety_box_check_and_clip():
    ok = np.array([0.3, 0.0, 0.1, 0.1, -0.1, 2.0, 1.0])
    assert BOX.check(ok).ok and BOX.contains(ok)
    bad_z = ok.copy()
    bad_z[2] = 0.01
    r = BOX.check(bad_z)
    assert not r and "z=0.0100" in r.reason and "0.0500" in r.reason
    bad_roll = ok.copy()
    bad_roll[3] = 0.9
    assert "roll" in BOX.check(bad_roll).reason
    # angles are compared wrapped: 2*pi + 0.1 is 0.1
    wrapped = ok.copy()
    wrapped[3] = 2 * np.pi + 0.1
    assert BOX.check(wrapped).ok
    assert "non-finite" in BOX.check([0.3, 0, np.inf, 0, 0, 0, 1]).reason
    assert "shape" in BOX.check([0.3, 0, 0.1]).reason

    far = np.array([1.0, -1.0, 0.0, 0.9, -3.1, 0.0, 1.0])
    c = BOX.clip(far)
    assert BOX.check(c).ok
    np.testing.assert_allclose(c[:5], [0.6, -0.2, 0.05, 0.5, -0.5], atol=1e-6)
    # -3.1 rad pitch is circularly nearer to +0.5 than... no: nearer to -0.5 (2.6 vs 3.6 rad away)
    near_seam = BOX.clip([0.3, 0, 0.1, 0, 0, 3.1, 1])
    assert near_seam[5] == pytest.approx(3.0)


def test_safety_box_and_workspace_agree():
    from rosa.data.workspace import WorkspaceConfig

    ws = WorkspaceConfig()
    box = SafetyBox.from_workspace(ws)
    assert box.low == ws.low and box.angle_high[0] == ws.roll[1]
    back = box.to_workspace(ws.p_open)
    assert (back.low, back.high, back.roll, back.pitch, back.yaw) == (
        ws.low,
        ws.high,
        ws.roll,
        ws.pitch,
        ws.yaw,
    )


def test_safety_box_validation():
    with pytest.raises(ValueError, match="empty"):
        SafetyBox(low=(0, 0, 0.5), high=(1, 1, 0.4))
    with pytest.raises(ValueError, match="both"):
        SafetyBox(low=(0, 0, 0), high=(1, 1, 1), angle_low=(0, 0, 0))
    with pytest.raises(ValueError, match="roll"):
        SafetyBox(low=(0, 0, 0), high=(1, 1, 1), angle_low=(-4, 0, 0), angle_high=(0, 0, 0))


def test_planned_targets_stay_inside_and_are_seeded():
    t = plan_robot_states(BOX, RobotStatesConfig(num_samples=200, seed=3))
    assert all(BOX.check(x).ok for x in t)
    assert set(np.unique(t[:, 6])) == {0.0, 1.0}
    assert set(np.unique(plan_robot_states(BOX, RobotStatesConfig(num_samples=20, p_open=1.0))[:, 6])) == {
        1.0
    }
    cfg = RobotStatesConfig(num_samples=5, seed=7)
    np.testing.assert_array_equal(plan_robot_states(BOX, cfg), plan_robot_states(BOX, cfg))
    assert not np.array_equal(
        plan_robot_states(BOX, cfg), plan_robot_states(BOX, RobotStatesConfig(5, seed=8))
    )


class ScriptedPolicy:
    def __init__(self, actions):
        self.actions = [np.asarray(a, np.float32) for a in actions]
        self.calls = 0

    def predict(self, image, instruction):
        a = self.actions[min(self.calls, len(self.actions) - 1)]
        self.calls += 1
        return a


def test_run_policy_success_step_limit_and_safety_stop():
    robot = PointRobot()
    assert isinstance(robot, Robot)
    grasp = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1], [0.3, 0, 0.08, 0, 0, 0, 0]])
    r = run_policy(robot, grasp, "pick", max_steps=10)
    assert r.stop == "success" and r.success and len(r.steps) == 2

    wander = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1]])
    r = run_policy(PointRobot(), wander, "pick", max_steps=4)
    assert (
        r.stop == "max_steps" and len(r.steps) == 4 and wander.calls == 4
    )  # too few steps to call it stalled
    r = run_policy(PointRobot(), ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1]]), "pick", max_steps=8)
    assert r.stop == "stalled" and len(r.steps) == 8 and "the same action" in r.message
    back_and_forth = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1], [0.35, 0, 0.2, 0, 0, 0, 1]] * 4)
    r = run_policy(PointRobot(), back_and_forth, "pick", max_steps=8)
    assert r.stop == "looping" and "a cycle of 2 actions" in r.message
    moving = ScriptedPolicy([[0.3 + 0.01 * i, 0, 0.2, 0, 0, 0, 1] for i in range(8)])
    assert run_policy(PointRobot(), moving, "pick", max_steps=8).stop == "max_steps"
    # --stop-on-cycle: ends as soon as the cycle is seen (6 steps), not at the step limit; a moving policy runs on.
    stuck = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1]])
    r = run_policy(PointRobot(), stuck, "pick", max_steps=20, stop_on_cycle=True)
    assert r.stop == "stalled" and len(r.steps) == 6 and stuck.calls == 6 and "caught in a cycle" in r.message
    back_and_forth = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1], [0.35, 0, 0.2, 0, 0, 0, 1]] * 10)
    r = run_policy(PointRobot(), back_and_forth, "pick", max_steps=20, stop_on_cycle=True)
    assert r.stop == "looping" and len(r.steps) == 6
    moving = ScriptedPolicy([[0.3 + 0.01 * i, 0, 0.2, 0, 0, 0, 1] for i in range(8)])
    assert len(run_policy(PointRobot(), moving, "pick", max_steps=8, stop_on_cycle=True).steps) == 8

    robot = PointRobot()
    unsafe = ScriptedPolicy([[0.3, 0, 0.2, 0, 0, 0, 1], [0.3, 0, -0.05, 0, 0, 0, 1]])
    seen = []
    r = run_policy(robot, unsafe, "pick", max_steps=10, on_step=seen.append)
    assert r.stop == "safety_stop" and "z=-0.0500" in r.message and "not moved" in r.message
    assert len(robot.moves) == 1  # the unsafe target was never sent
    assert len(seen) == 2 and not seen[-1].ok
    with pytest.raises(ValueError, match="instruction"):
        run_policy(robot, unsafe, " ")


def test_collect_robot_states_labels_are_read_back_states():
    robot = PointRobot()
    targets = plan_robot_states(BOX, RobotStatesConfig(num_samples=6, seed=0))
    targets[2, 2] = 5.0  # outside the box: skipped, never sent
    samples = list(
        collect_robot_states(robot, targets, scene="table", task="t", config=RobotStatesConfig(home_every=3))
    )
    assert len(samples) == 5 and len(robot.moves) == 5 + robot.homes and robot.homes == 1
    for s in samples:
        assert s.kind == "state" and s.instruction == STATE_INSTRUCTION and s.scene == "table"
        np.testing.assert_allclose(s.target, targets[s.step] + 0.001, atol=1e-6)  # measured, not commanded
    assert [s.step for s in samples] == [0, 1, 3, 4, 5]
