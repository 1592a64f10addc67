"""The WidowX adapter on a fake ``interbotix_xs_modules`` (injected through sys.modules): calls, units, safety."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from rosa.core import euler_to_mat, rotation_angle_between
from rosa.robots.base import FakeCamera, Robot, SafetyBox
from rosa.robots.widowx import (
    HOME_ROT,
    WidowX,
    WidowXConfig,
    from_interbotix_rotation,
    to_interbotix_rotation,
)


class FakeArm:
    """Mimics InterbotixArmXSInterface: poses are ee_gripper_link in the base frame, Euler = Rz @ Ry @ Rx."""

    def __init__(self, log: list, reachable: bool = True) -> None:
        self.log = log
        self.reachable = reachable
        # Interbotix home (all joints zero): pointing forward, x = 0.458 m, z = 0.361 m for a wx250s.
        self.T = np.eye(4)
        self.T[:3, 3] = [0.458, 0.0, 0.361]

    def set_ee_pose_components(
        self,
        x=0,
        y=0,
        z=0,
        roll=0,
        pitch=0,
        yaw=None,
        custom_guess=None,
        execute=True,
        moving_time=None,
        accel_time=None,
        blocking=True,
    ):
        self.log.append(
            (
                "set_ee_pose_components",
                dict(
                    x=x,
                    y=y,
                    z=z,
                    roll=roll,
                    pitch=pitch,
                    yaw=yaw,
                    moving_time=moving_time,
                    accel_time=accel_time,
                    blocking=blocking,
                ),
            )
        )
        if not self.reachable:
            return [0.0] * 6, False
        self.T = np.eye(4)
        self.T[:3, :3] = euler_to_mat([roll, pitch, yaw])
        self.T[:3, 3] = [x, y, z]
        return [0.0] * 6, True

    def get_ee_pose(self):
        return self.T.copy()

    def go_to_home_pose(self, *a, **k):
        self.log.append(("go_to_home_pose", {}))

    def go_to_sleep_pose(self, *a, **k):
        self.log.append(("go_to_sleep_pose", {}))


class FakeGripper:
    def __init__(self, log: list) -> None:
        self.log = log

    def open(self, delay=1.0):
        self.log.append(("gripper.open", {}))

    def close(self, delay=1.0):
        self.log.append(("gripper.close", {}))


@pytest.fixture
def fake_interbotix(monkeypatch):
    log: list = []
    created: list = []

    class InterbotixManipulatorXS:
        def __init__(self, robot_model, group_name="arm", gripper_name="gripper", **kwargs):
            created.append(dict(robot_model=robot_model, group_name=group_name, gripper_name=gripper_name))
            self.arm = FakeArm(log)
            self.gripper = FakeGripper(log)

    pkg = types.ModuleType("interbotix_xs_modules")
    arm_mod = types.ModuleType("interbotix_xs_modules.arm")
    arm_mod.InterbotixManipulatorXS = InterbotixManipulatorXS
    pkg.arm = arm_mod
    monkeypatch.setitem(sys.modules, "interbotix_xs_modules", pkg)
    monkeypatch.setitem(sys.modules, "interbotix_xs_modules.arm", arm_mod)
    return log, created


def _robot(config: WidowXConfig = WidowXConfig()) -> tuple[WidowX, list[float]]:
    sleeps: list[float] = []
    return WidowX(config, camera=FakeCamera(np.full((72, 128, 3), 7, np.uint8)), sleep=sleeps.append), sleeps


def test_convention_home_points_down():
    # Our zero orientation = approach axis (ee x) along -z_base, fingers (ee y) along +y_base.
    r = to_interbotix_rotation(np.zeros(3))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    for rpy in rng.uniform(-1.2, 1.2, size=(20, 3)):
        np.testing.assert_allclose(from_interbotix_rotation(to_interbotix_rotation(rpy)), rpy, atol=1e-9)
    # Yaw is a rotation about the vertical: the approach axis stays pointing down.
    np.testing.assert_allclose(to_interbotix_rotation([0, 0, 0.7]) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(HOME_ROT @ HOME_ROT.T, np.eye(3), atol=1e-12)


def test_adapter_calls_units_and_speed_cap(fake_interbotix):
    log, created = fake_interbotix
    cfg = WidowXConfig(max_speed=0.1, max_angular_speed=1.0, min_moving_time=0.5, settle_time=0.25)
    robot, sleeps = _robot(cfg)
    assert isinstance(robot, Robot)
    assert created == [dict(robot_model="wx250s", group_name="arm", gripper_name="gripper")]
    assert log[-1][0] == "gripper.open"  # starts from a known gripper state

    res = robot.home()
    assert res.ok, res.reason
    name, kw = log[-1]
    assert name == "set_ee_pose_components" and kw["blocking"] is True
    # metres in, metres out: no mm scaling anywhere
    assert (kw["x"], kw["y"], kw["z"]) == pytest.approx((0.30, 0.0, 0.25))
    # pointing down = +90 deg pitch in the Interbotix frame; the matrix sent is exactly our home rotation
    sent = euler_to_mat([kw["roll"], kw["pitch"], kw["yaw"]])
    assert rotation_angle_between(sent, HOME_ROT) < 1e-9
    # speed cap: from the Interbotix home at (0.458, 0, 0.361), pointing forward (90 deg from down)
    dist = np.linalg.norm(np.array([0.30, 0.0, 0.25]) - [0.458, 0.0, 0.361])
    expected = max(dist / 0.1, (np.pi / 2) / 1.0, 0.5)
    assert kw["moving_time"] == pytest.approx(expected, rel=1e-6)
    assert kw["accel_time"] == pytest.approx(0.3 * expected, rel=1e-6)
    assert sleeps[-1] == 0.25  # settled before the caller may take a picture

    image, state = robot.observe()
    assert image.shape == (72, 128, 3) and state.dtype == np.float32
    np.testing.assert_allclose(state, [0.30, 0.0, 0.25, 0, 0, 0, 1], atol=1e-6)

    target = np.array([0.35, 0.10, 0.10, 0.1, -0.2, 0.5, 0.0], np.float32)
    res = robot.move_to(target)
    assert res.ok
    assert [n for n, _ in log[-2:]] == ["set_ee_pose_components", "gripper.close"]
    kw = log[-2][1]
    turn = rotation_angle_between(to_interbotix_rotation(np.zeros(3)), to_interbotix_rotation(target[3:6]))
    dist = np.linalg.norm(target[:3] - [0.30, 0.0, 0.25])
    assert kw["moving_time"] == pytest.approx(max(dist / 0.1, turn / 1.0, 0.5), rel=1e-5)
    np.testing.assert_allclose(res.state, target, atol=1e-5)  # state reads back in our convention

    robot.move_to(np.array([0.35, 0.10, 0.12, 0.1, -0.2, 0.5, 0.0], np.float32))
    assert log[-1][0] == "set_ee_pose_components"  # gripper unchanged -> no gripper command

    robot.close()
    assert log[-1][0] == "go_to_sleep_pose"


@pytest.mark.parametrize(
    ("target", "needle"),
    [
        ([0.30, 0.0, 0.01, 0, 0, 0, 1], "z=0.0100"),  # into the table
        ([0.90, 0.0, 0.20, 0, 0, 0, 1], "x=0.9000"),
        ([0.30, -0.5, 0.20, 0, 0, 0, 1], "y=-0.5000"),
        ([0.30, 0.0, 0.20, 1.2, 0, 0, 1], "roll"),  # too far from pointing down
        ([0.30, 0.0, 0.20, 0, 0, 0, np.nan], "non-finite"),
        ([0.30, 0.0, 0.20], "shape"),
    ],
)
def test_out_of_box_targets_never_reach_the_arm(fake_interbotix, target, needle):
    log, _ = fake_interbotix
    robot, _ = _robot()
    n = len(log)
    res = robot.move_to(np.asarray(target, np.float32))
    assert not res.ok and not res.moved and needle in res.reason
    assert len(log) == n  # not a single command was sent


def test_unreachable_target_is_reported(fake_interbotix):
    log, _ = fake_interbotix
    robot, _ = _robot()
    robot.bot.arm.reachable = False
    res = robot.move_to(np.array([0.3, 0.0, 0.2, 0, 0, 0, 0], np.float32))
    assert not res.ok and "IK" in res.reason
    assert log[-1][0] == "set_ee_pose_components"  # tried, but the gripper was not closed
    assert robot.state()[6] == 1.0


def test_custom_safety_box(fake_interbotix):
    box = SafetyBox(low=(0.2, -0.1, 0.1), high=(0.4, 0.1, 0.3))
    robot, _ = _robot(WidowXConfig(safety_box=box))
    assert robot.move_to(
        np.array([0.3, 0.0, 0.2, 1.0, 0, 0, 1], np.float32)
    ).ok  # no angle limits in this box
    assert not robot.move_to(np.array([0.3, 0.2, 0.2, 0, 0, 0, 1], np.float32)).ok
    with pytest.raises(ValueError, match="home_pose"):
        WidowXConfig(safety_box=SafetyBox(low=(0.0, 0.0, 0.0), high=(0.1, 0.1, 0.1)))


def test_missing_interbotix_names_package(monkeypatch):
    for name in ("interbotix_xs_modules", "interbotix_xs_modules.arm", "interbotix_xs_modules.xs_robot.arm"):
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules makes the import fail
    with pytest.raises(ImportError, match="interbotix_xs_modules.*install"):
        WidowX(camera=FakeCamera())


def test_missing_realsense_names_package(monkeypatch):
    from rosa.robots.widowx import RealSenseCamera

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(ImportError, match="pyrealsense2"):
        RealSenseCamera()


def test_ros2_api_layout(monkeypatch):
    """ROS 2: interbotix_xs_modules.xs_robot.arm, robot_startup/robot_shutdown, gripper release()/grasp()."""
    log: list = []

    class Ros2Gripper:
        def release(self, delay=1.0):
            log.append("release")

        def grasp(self, delay=1.0):
            log.append("grasp")

    class InterbotixManipulatorXS:
        def __init__(self, robot_model, group_name="arm", gripper_name="gripper", **kwargs):
            self.arm = FakeArm([])
            self.gripper = Ros2Gripper()

    arm_mod = types.ModuleType("interbotix_xs_modules.xs_robot.arm")
    arm_mod.InterbotixManipulatorXS = InterbotixManipulatorXS
    robot_mod = types.ModuleType("interbotix_common_modules.common_robot.robot")
    robot_mod.robot_startup = lambda *a: log.append("startup")
    robot_mod.robot_shutdown = lambda *a: log.append("shutdown")
    for name, mod in {
        "interbotix_xs_modules": types.ModuleType("interbotix_xs_modules"),
        "interbotix_xs_modules.arm": None,  # no ROS 1 API
        "interbotix_xs_modules.xs_robot": types.ModuleType("interbotix_xs_modules.xs_robot"),
        "interbotix_xs_modules.xs_robot.arm": arm_mod,
        "interbotix_common_modules": types.ModuleType("interbotix_common_modules"),
        "interbotix_common_modules.common_robot": types.ModuleType("interbotix_common_modules.common_robot"),
        "interbotix_common_modules.common_robot.robot": robot_mod,
    }.items():
        monkeypatch.setitem(sys.modules, name, mod)
    robot, _ = _robot()
    assert robot.move_to(np.array([0.3, 0.0, 0.2, 0, 0, 0, 0], np.float32)).ok
    robot.close()
    assert log == ["startup", "release", "grasp", "shutdown"]
