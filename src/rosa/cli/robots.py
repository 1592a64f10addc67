"""CLI helpers shared by the commands that drive a robot (``rosa run``, ``rosa collect robot-states``): their
robot, safety-box and WidowX options and what they build."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rosa.cli.app import fail, parse_floats
from rosa.robots.widowx import MAX_TOOL_SPEED

ROBOT_HELP = "Robot: 'sim' (the MuJoCo env) or 'widowx' (WidowX 250s + RealSense D435i)."


@dataclass(frozen=True)
class RobotOptions:
    """The safety-box and WidowX options `rosa run` and `rosa collect robot-states` share (one definition, so the
    two commands cannot drift apart)."""

    box_low: str | None = None
    """Safety box lower corner 'x,y,z' (m)."""
    box_high: str | None = None
    """Safety box upper corner 'x,y,z' (m)."""
    max_tilt: float | None = field(default=None, metadata={"range": (0.0, 1.5708)})
    """Largest |roll|, |pitch| from pointing down (rad)."""
    max_speed: float = field(default=0.10, metadata={"range": (0.005, MAX_TOOL_SPEED)})
    """WidowX: tool speed cap (m/s, at most the hardware ceiling)."""
    camera_serial: str | None = None
    """WidowX: RealSense serial number."""
    resize: str | None = None
    """WidowX: resize camera frames to 'W,H'."""


def safety_box_from_options(
    robot: str, low: str | None, high: str | None, max_tilt: float | None, for_states: bool = False
):
    """The box from the options, defaulting per robot. Sim: the controller's workspace for ``run``, and for
    state collection the data stage's :class:`rosa.data.states.WorkspaceConfig` (as ``rosa collect states``)."""
    from rosa.robots import SafetyBox

    lo, hi = parse_floats(low, 3, "--box-low"), parse_floats(high, 3, "--box-high")
    if robot == "widowx":
        from rosa.robots.widowx import default_safety_box

        base = default_safety_box()
        # Refused, not clipped: a box the operator mistyped should be retyped, not silently shrunk.
        if lo is not None or hi is not None:
            from rosa.robots.widowx import check_reach

            try:
                box = SafetyBox(low=lo or base.low, high=hi or base.high)
            except ValueError as e:
                fail(f"--box-low/--box-high: {e}")
            check_reach(box, "--box-low/--box-high")
    elif for_states:
        from rosa.data.workspace import WorkspaceConfig

        base = SafetyBox.from_workspace(WorkspaceConfig())
    else:
        from rosa.robots.sim import default_sim_safety_box

        base = default_sim_safety_box()
    angle_low, angle_high = base.angle_low, base.angle_high
    if max_tilt is not None:
        t = float(max_tilt)
        yaw_lo, yaw_hi = (angle_low[2], angle_high[2]) if angle_low else (-np.pi, np.pi)
        angle_low, angle_high = (-t, -t, yaw_lo), (t, t, yaw_hi)
    return SafetyBox(low=lo or base.low, high=hi or base.high, angle_low=angle_low, angle_high=angle_high)


def robot_from_options(
    robot: str,
    box,
    task: str | None,
    seed: int,
    image_size: int,
    camera_serial: str | None,
    max_speed: float,
    resize: str | None,
):
    from rosa.robots import ROBOTS, make_robot

    if robot not in ROBOTS:
        fail(f"--robot: expected one of {ROBOTS}, got {robot!r}")
    if robot == "sim":
        from rosa.sim.envs import list_tasks

        task = task or next(iter(list_tasks()))
        return make_robot("sim", task=task, seed=seed, image_size=image_size, safety_box=box)
    from rosa.robots.widowx import RealSenseCamera, WidowXConfig

    size = parse_floats(resize, 2, "--resize")
    cfg = WidowXConfig(max_speed=max_speed, safety_box=box)
    camera = RealSenseCamera(
        serial=camera_serial, output_size=None if size is None else (int(size[0]), int(size[1]))
    )
    try:
        return make_robot("widowx", config=cfg, camera=camera)
    except BaseException:
        camera.close()  # release the camera when the arm cannot be reached
        raise
