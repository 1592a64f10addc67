"""The real setup of the paper (App. A.2): a Trossen WidowX 250s arm and an Intel RealSense D435i front camera.

The arm is driven through the Interbotix Python API (``interbotix_xs_modules``, ROS 1 or ROS 2), the camera
through ``pyrealsense2``. Both are imported lazily, so this module imports (and its tests run) without them.

Convention mapping
    Interbotix poses are the ``ee_gripper_link`` in the base frame: x = approach direction, y = finger
    opening, z = up when the arm points forward; orientation as extrinsic XYZ Euler (``Rz @ Ry @ Rx``,
    the same convention as :mod:`rosa.core`). Our orientation is relative to the pointing-down home, so

        R_interbotix = euler_to_mat(rpy) @ HOME_ROT,    HOME_ROT = Ry(+pi/2)

    (approach axis to -z_base, fingers along +y_base). Positions are metres in both: no scaling.

Safety
    Every target is checked against the :class:`SafetyBox` *before* any command is sent; the move time is
    ``max(distance / max_speed, angle / max_angular_speed, min_moving_time)`` so the tool never exceeds
    the speed cap; the IK result is checked and a target without a solution moves nothing.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from rosa.core import euler_to_mat, mat_to_euler, rotation_angle_between
from rosa.robots.base import Camera, MoveResult, SafetyBox

HOME_ROT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # Ry(+pi/2)

INTERBOTIX_HINT = (
    "the WidowX adapter needs the Interbotix Python API 'interbotix_xs_modules', which ships with the "
    "Interbotix X-Series arm ROS packages (not on PyPI). Install them with Trossen's installer "
    "(https://docs.trossenrobotics.com/interbotix_xsarms_docs/ros_interface/software_setup.html), "
    "source the ROS workspace, and start the arm driver, e.g. "
    "`roslaunch interbotix_xsarm_control xsarm_control.launch robot_model:=wx250s` (ROS 1) or "
    "`ros2 launch interbotix_xsarm_control xsarm_control.launch.py robot_model:=wx250s` (ROS 2)"
)
REALSENSE_HINT = (
    "the RealSense camera needs 'pyrealsense2' (Intel RealSense SDK Python bindings): `pip install pyrealsense2`, "
    "or build librealsense with -DBUILD_PYTHON_BINDINGS=ON on platforms without a wheel"
)


def to_interbotix_rotation(rpy: np.ndarray) -> np.ndarray:
    """Our roll, pitch, yaw (relative to pointing-down home) -> ``ee_gripper_link`` rotation in the base frame."""
    return euler_to_mat(rpy) @ HOME_ROT


def from_interbotix_rotation(rot: np.ndarray) -> np.ndarray:
    """``ee_gripper_link`` rotation in the base frame -> our roll, pitch, yaw."""
    return mat_to_euler(np.asarray(rot, dtype=np.float64).reshape(3, 3) @ HOME_ROT.T)


# The WX250s's reach (Trossen's spec: 650 mm from the base), and the table the base stands on.
REACH_M = 0.65
TABLE_Z = 0.0
# Hardware ceilings for the tool's speed caps: far under what the servos can do, so that a person can always
# stop the arm by hand whatever a config or flag asks for.
MAX_TOOL_SPEED = 0.25  # m/s
MAX_TOOL_ANGULAR_SPEED = 2.0  # rad/s


def check_reach(box: SafetyBox, what: str = "safety box") -> SafetyBox:
    """``box`` if every point of it is inside the arm's reach envelope (|p| <= REACH_M from the base, z >=
    TABLE_Z), else ValueError naming the corner; the box is convex, so its corners decide."""
    lo, hi = box.low_array, box.high_array
    if lo[2] < TABLE_Z:
        raise ValueError(
            f"{what}: z low {lo[2]:.3f} m is below the table (z = {TABLE_Z} m at the arm's base); "
            f"expected z >= {TABLE_Z}"
        )
    corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
    dist = np.linalg.norm(corners, axis=1)
    if dist.max() > REACH_M + 1e-9:
        c = corners[int(dist.argmax())]
        raise ValueError(
            f"{what}: corner ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m is {dist.max():.3f} m from the arm's "
            f"base, beyond the WX250s reach of {REACH_M} m; expected a box inside the reach envelope"
        )
    return box


def default_safety_box() -> SafetyBox:
    """A conservative tabletop box for a WX250s on a table (reach 650 mm): in front of the base, above the
    table top, and within 35 deg of pointing down (roll/pitch) -- adjust to the real scene."""
    tilt = np.deg2rad(35.0)
    return SafetyBox(
        low=(0.15, -0.30, 0.03),
        high=(0.45, 0.30, 0.35),
        angle_low=(-tilt, -tilt, -np.pi / 2),
        angle_high=(tilt, tilt, np.pi / 2),
    )


@dataclass(frozen=True)
class WidowXConfig:
    robot_model: str = "wx250s"
    group_name: str = "arm"
    gripper_name: str = "gripper"
    max_speed: float = 0.10  # m/s at the tool: slow enough to stop by hand
    max_angular_speed: float = 0.8  # rad/s of tool rotation
    min_moving_time: float = 0.8  # s; short Interbotix trajectories are jerky
    accel_fraction: float = 0.3  # share of the move spent accelerating (Interbotix requires <= 0.5)
    settle_time: float = 0.3  # s to wait after a move before the camera frame is taken (vibration)
    home_pose: tuple[float, ...] = (0.30, 0.0, 0.25, 0.0, 0.0, 0.0, 1.0)
    sleep_on_close: bool = True  # park in the Interbotix sleep pose before letting go
    safety_box: SafetyBox = field(default_factory=default_safety_box)

    def __post_init__(self) -> None:
        if not 0 < self.max_speed <= MAX_TOOL_SPEED:
            raise ValueError(
                f"WidowXConfig.max_speed: expected a speed in (0, {MAX_TOOL_SPEED}] m/s (the hardware "
                f"ceiling), got {self.max_speed}"
            )
        if not 0 < self.max_angular_speed <= MAX_TOOL_ANGULAR_SPEED:
            raise ValueError(
                f"WidowXConfig.max_angular_speed: expected (0, {MAX_TOOL_ANGULAR_SPEED}] rad/s, "
                f"got {self.max_angular_speed}"
            )
        check_reach(self.safety_box, "WidowXConfig.safety_box")
        if not 0 < self.accel_fraction <= 0.5:
            raise ValueError(f"WidowXConfig.accel_fraction: expected in (0, 0.5], got {self.accel_fraction}")
        if not self.safety_box.contains(np.asarray(self.home_pose, dtype=np.float32)):
            raise ValueError(f"WidowXConfig.home_pose {self.home_pose} lies outside its safety box")


def _load_interbotix():
    """``(InterbotixManipulatorXS, startup, shutdown)`` from the ROS 1 or ROS 2 API, or a clear ImportError."""
    try:
        mod = importlib.import_module("interbotix_xs_modules.arm")  # ROS 1
        return mod.InterbotixManipulatorXS, None, None
    except ModuleNotFoundError as e:
        if e.name is not None and not e.name.startswith("interbotix"):
            raise ImportError(f"{INTERBOTIX_HINT} (importing it failed on {e.name!r})") from e
    try:
        mod = importlib.import_module("interbotix_xs_modules.xs_robot.arm")  # ROS 2
        robot = importlib.import_module("interbotix_common_modules.common_robot.robot")
        return mod.InterbotixManipulatorXS, robot.robot_startup, robot.robot_shutdown
    except ModuleNotFoundError as e:
        raise ImportError(INTERBOTIX_HINT) from e


class WidowX:
    """A :class:`rosa.robots.Robot` on a WidowX 250s. ``bot`` and ``sleep`` can be injected for tests."""

    def __init__(
        self,
        config: WidowXConfig = WidowXConfig(),
        camera: Camera | None = None,
        bot=None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config
        self.safety_box = config.safety_box
        self._sleep = sleep
        self._shutdown = None
        if bot is None:
            cls, startup, self._shutdown = _load_interbotix()
            bot = cls(
                robot_model=config.robot_model, group_name=config.group_name, gripper_name=config.gripper_name
            )
            if startup is not None:  # ROS 2 needs its executor spinning before the first command
                startup()
        self.bot = bot
        self.camera = camera if camera is not None else RealSenseCamera()
        self._gripper = 1.0  # the driver reports finger joints, not the open/closed command; we track it
        self._set_gripper(1.0)

    def _set_gripper(self, g: float) -> None:
        # ROS 1's gripper interface has open()/close(), ROS 2's release()/grasp().
        gripper = self.bot.gripper
        names = ("open", "release") if g else ("close", "grasp")
        for name in names:
            fn = getattr(gripper, name, None)
            if callable(fn):
                fn()
                return
        raise RuntimeError(f"WidowX: the gripper interface has none of {names}")

    # ------------------------------------------------------------------ readout
    def state(self) -> np.ndarray:
        """Current 7-DoF state from the arm's forward kinematics (and the commanded gripper)."""
        t = np.asarray(self.bot.arm.get_ee_pose(), dtype=np.float64)
        if t.shape != (4, 4):
            raise RuntimeError(f"WidowX: get_ee_pose returned shape {t.shape}, expected a 4x4 transform")
        rpy = from_interbotix_rotation(t[:3, :3])
        return np.array([*t[:3, 3], *rpy, self._gripper], dtype=np.float32)

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        return self.camera.read(), self.state()

    # ------------------------------------------------------------------ motion
    def moving_time(self, current: np.ndarray, target: np.ndarray) -> float:
        """Seconds for a move so that neither the speed nor the angular speed cap is exceeded."""
        cfg = self.config
        dist = float(np.linalg.norm(np.asarray(target[:3], np.float64) - np.asarray(current[:3], np.float64)))
        ang = rotation_angle_between(
            to_interbotix_rotation(current[3:6]), to_interbotix_rotation(target[3:6])
        )
        return max(dist / cfg.max_speed, ang / cfg.max_angular_speed, cfg.min_moving_time)

    def move_to(self, action: np.ndarray) -> MoveResult:
        check = self.safety_box.check(action)
        if not check.ok:  # refused before any command reaches the arm
            return MoveResult(False, f"refused: {check.reason}", moved=False)
        target = np.asarray(action, dtype=np.float64).reshape(7)
        current = self.state()
        mt = self.moving_time(current, target)
        roll, pitch, yaw = (float(v) for v in mat_to_euler(to_interbotix_rotation(target[3:6])))
        result = self.bot.arm.set_ee_pose_components(
            x=float(target[0]),
            y=float(target[1]),
            z=float(target[2]),
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            moving_time=mt,
            accel_time=self.config.accel_fraction * mt,
            blocking=True,
        )
        success = bool(result[1]) if isinstance(result, tuple) and len(result) == 2 else bool(result)
        if not success:  # Interbotix does not execute a pose without a valid IK solution
            return MoveResult(False, "no IK solution within the joint limits for this target", moved=False)
        g = 1.0 if target[6] >= 0.5 else 0.0
        if g != self._gripper:
            self._set_gripper(g)
            self._gripper = g
        self._sleep(self.config.settle_time)
        return MoveResult(True, state=self.state(), info={"moving_time": mt})

    def home(self) -> MoveResult:
        return self.move_to(np.asarray(self.config.home_pose, dtype=np.float32))

    def close(self) -> None:
        try:
            if self.config.sleep_on_close:
                self.bot.arm.go_to_sleep_pose()
        finally:
            self.camera.close()
            if self._shutdown is not None:
                self._shutdown()


class RealSenseCamera:
    """The D435i colour stream (paper: 1280x720 at 30 Hz), RGB uint8; ``output_size`` (W, H) resizes."""

    def __init__(
        self,
        width: int = 1280,
        height: int = 720,
        fps: int = 30,
        serial: str | None = None,
        output_size: tuple[int, int] | None = None,
        warmup_frames: int = 30,
        timeout_ms: int = 2000,
    ) -> None:
        try:
            import pyrealsense2 as rs
        except ModuleNotFoundError as e:
            raise ImportError(REALSENSE_HINT) from e
        self._rs = rs
        self.output_size = output_size
        self.timeout_ms = timeout_ms
        self._pipeline = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        self._pipeline.start(cfg)
        for _ in range(warmup_frames):  # let auto-exposure settle before the first real frame
            self._pipeline.wait_for_frames(timeout_ms)

    def read(self) -> np.ndarray:
        frames = self._pipeline.wait_for_frames(self.timeout_ms)
        color = frames.get_color_frame()
        if not color:
            raise RuntimeError("RealSense: no colour frame arrived")
        img = np.asanyarray(color.get_data()).copy()
        if self.output_size is not None:
            img = np.asarray(Image.fromarray(img).resize(self.output_size, Image.BILINEAR))
        return img

    def close(self) -> None:
        self._pipeline.stop()
