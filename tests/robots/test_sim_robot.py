"""The Robot protocol on the MuJoCo env."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.core import STATE_INSTRUCTION
from rosa.robots import (
    Robot,
    RobotStatesConfig,
    collect_robot_states,
    make_robot,
    plan_robot_states,
    run_policy,
)
from rosa.robots.base import SafetyBox


def first_task() -> str:
    from rosa.sim.envs import list_tasks

    return next(iter(list_tasks()))


@pytest.fixture(scope="module")
def robot():
    r = make_robot("sim", task=first_task(), seed=0, image_size=96)
    yield r
    r.close()


def test_sim_robot_protocol(robot):
    assert isinstance(robot, Robot)
    image, state = robot.observe()
    assert image.dtype == np.uint8 and image.shape == (96, 96, 3)
    assert state.dtype == np.float32 and state.shape == (7,)
    target = state.copy()
    target[0] += 0.05
    target[2] += 0.05
    res = robot.move_to(target)
    assert res.ok, res.reason
    np.testing.assert_allclose(res.state[:3], target[:3], atol=5e-3)
    _, after = robot.observe()
    np.testing.assert_allclose(after[:3], target[:3], atol=5e-3)
    assert robot.home().ok


def test_sim_robot_refuses_out_of_box_before_stepping(robot):
    _, state = robot.observe()
    bad = state.copy()
    bad[0] -= 0.1
    bad[2] = -0.2
    res = robot.move_to(bad)
    assert not res.ok and not res.moved and "z=" in res.reason
    _, after = robot.observe()
    np.testing.assert_array_equal(after, state)  # nothing moved: the env was never stepped


def test_run_policy_safety_stop_on_sim(robot):
    class Dive:
        def predict(self, image, instruction):
            return np.array([0.45, 0.0, -0.5, 0, 0, 0, 1], np.float32)

    r = run_policy(robot, Dive(), robot.instruction, max_steps=5)
    assert r.stop == "safety_stop" and len(r.steps) == 1


def test_collect_robot_states_on_sim(robot):
    box = SafetyBox(
        low=(0.35, -0.15, 0.2),
        high=(0.55, 0.15, 0.35),
        angle_low=(-0.3, -0.3, -0.5),
        angle_high=(0.3, 0.3, 0.5),
    )
    targets = plan_robot_states(box, RobotStatesConfig(num_samples=3, seed=1))
    samples = list(collect_robot_states(robot, targets, scene="sim/seed0"))
    assert len(samples) == 3
    for s in samples:
        assert s.kind == "state" and s.instruction == STATE_INSTRUCTION and s.image.shape == (96, 96, 3)
        np.testing.assert_allclose(s.target[:3], targets[s.step][:3], atol=5e-3)
        assert s.target[6] == targets[s.step][6]
