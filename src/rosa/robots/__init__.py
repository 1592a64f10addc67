"""rosa.robots: the :class:`Robot` protocol and its implementations (MuJoCo sim, WidowX 250s).

``make_robot("sim", task=...)`` or ``make_robot("widowx")``; hardware modules are imported only when used.
"""

from __future__ import annotations

from rosa.robots.base import (
    Camera,
    FakeCamera,
    MoveResult,
    Robot,
    RobotStatesConfig,
    RunResult,
    SafetyBox,
    SafetyCheck,
    collect_robot_states,
    plan_robot_states,
    run_policy,
)

ROBOTS: tuple[str, ...] = ("sim", "widowx")

__all__ = [
    "ROBOTS",
    "Camera",
    "FakeCamera",
    "MoveResult",
    "Robot",
    "RunResult",
    "SafetyBox",
    "SafetyCheck",
    "RobotStatesConfig",
    "collect_robot_states",
    "make_robot",
    "plan_robot_states",
    "run_policy",
]


def make_robot(name: str, **kwargs) -> Robot:
    """``"sim"`` -> :class:`rosa.robots.sim.SimRobot` (kwargs: task, seed, image_size, ...);
    ``"widowx"`` -> :class:`rosa.robots.widowx.WidowX` (kwargs: config, camera)."""
    if name == "sim":
        from rosa.robots.sim import SimRobot

        return SimRobot(**kwargs)
    if name == "widowx":
        from rosa.robots.widowx import WidowX

        return WidowX(**kwargs)
    raise ValueError(f"robot: expected one of {ROBOTS}, got {name!r}")
