"""What every robot offers (the :class:`Robot` protocol), the workspace :class:`SafetyBox`, a :class:`Camera`
protocol, and the two loops that need nothing but the protocol: closed-loop policy control
(:func:`run_policy`) and automated robot-state collection (:func:`collect_robot_states`, paper Sec. 3.1).

Poses follow :mod:`rosa.core`: ``[x, y, z, roll, pitch, yaw, gripper]`` in the robot base frame, angles
relative to the pointing-down home orientation, gripper 1 = open. An implementation translates to its own
hardware convention internally; nothing above this layer sees it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from rosa.core import ANGLE_DIMS, DIM_NAMES, STATE_INSTRUCTION, Policy, Sample, check_pose, wrap_angle
from rosa.cycles import LOOP_STEPS, cycle_label, loop_period
from rosa.data.workspace import WorkspaceConfig

_TOL = 1e-6  # m / rad: float32 targets (e.g. clipped to a limit) may sit one rounding error past it


# --------------------------------------------------------------------------- safety box
@dataclass(frozen=True)
class SafetyCheck:
    ok: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class SafetyBox:
    """Where a target may go: an axis-aligned position box (metres, base frame) and optional orientation limits.

    ``angle_low``/``angle_high`` bound roll, pitch, yaw (radians, relative to the home orientation, so a
    top-down workspace is a small range around 0 and never crosses the +-pi seam). ``None`` = unlimited.
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    angle_low: tuple[float, float, float] | None = None
    angle_high: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError(
                f"SafetyBox: low/high must be 3 values (x, y, z), got {self.low} and {self.high}"
            )
        values = [*self.low, *self.high, *(self.angle_low or ()), *(self.angle_high or ())]
        if not all(np.isfinite(float(v)) for v in values):
            raise ValueError(
                f"SafetyBox: every limit must be a finite number, got low={self.low}, high={self.high}"
            )
        for i in range(3):
            if not self.low[i] < self.high[i]:
                raise ValueError(f"SafetyBox: {DIM_NAMES[i]} range [{self.low[i]}, {self.high[i]}] is empty")
        if (self.angle_low is None) != (self.angle_high is None):
            raise ValueError("SafetyBox: give both angle_low and angle_high, or neither")
        if self.angle_low is not None:
            if len(self.angle_low) != 3 or len(self.angle_high) != 3:
                raise ValueError("SafetyBox: angle limits must be 3 values (roll, pitch, yaw)")
            for i, d in enumerate(ANGLE_DIMS):
                lo, hi = self.angle_low[i], self.angle_high[i]
                if not (-np.pi <= lo <= hi <= np.pi):
                    raise ValueError(
                        f"SafetyBox: {DIM_NAMES[d]} limits [{lo}, {hi}] must satisfy -pi <= low <= high <= pi"
                    )

    @property
    def low_array(self) -> np.ndarray:
        return np.asarray(self.low, dtype=np.float64)

    @property
    def high_array(self) -> np.ndarray:
        return np.asarray(self.high, dtype=np.float64)

    def check(self, target: np.ndarray) -> SafetyCheck:
        """Is this 7-DoF target allowed? The reason names the first offending dimension and the limit."""
        try:
            t = check_pose(target, "target").astype(np.float64)
        except ValueError as e:
            return SafetyCheck(False, str(e))
        if t.ndim != 1:
            return SafetyCheck(False, f"target: expected one 7-DoF vector, got shape {t.shape}")
        for i in range(3):
            if not self.low[i] - _TOL <= t[i] <= self.high[i] + _TOL:
                return SafetyCheck(
                    False,
                    f"{DIM_NAMES[i]}={t[i]:.4f} m is outside the safety box [{self.low[i]:.4f}, {self.high[i]:.4f}]",
                )
        if self.angle_low is not None:
            for i, d in enumerate(ANGLE_DIMS):
                a = float(wrap_angle(t[d]))
                if not self.angle_low[i] - _TOL <= a <= self.angle_high[i] + _TOL:
                    return SafetyCheck(
                        False,
                        f"{DIM_NAMES[d]}={a:.4f} rad is outside the allowed range "
                        f"[{self.angle_low[i]:.4f}, {self.angle_high[i]:.4f}]",
                    )
        return SafetyCheck(True)

    def contains(self, target: np.ndarray) -> bool:
        return self.check(target).ok

    def clip(self, target: np.ndarray) -> np.ndarray:
        """The nearest allowed target (float32 ``(7,)``): positions clamped, angles clamped on the circle."""
        t = check_pose(target, "target").astype(np.float64).reshape(7)
        t[:3] = np.clip(t[:3], self.low_array, self.high_array)
        if self.angle_low is not None:
            for i, d in enumerate(ANGLE_DIMS):
                t[d] = _clip_angle(float(t[d]), self.angle_low[i], self.angle_high[i])
        return t.astype(np.float32)

    @classmethod
    def from_workspace(cls, workspace) -> SafetyBox:
        """The box of a :class:`rosa.data.states.WorkspaceConfig` (position box + roll/pitch/yaw ranges)."""
        ranges = (workspace.roll, workspace.pitch, workspace.yaw)
        return cls(
            low=tuple(workspace.low),
            high=tuple(workspace.high),
            angle_low=tuple(float(max(r[0], -np.pi)) for r in ranges),
            angle_high=tuple(float(min(r[1], np.pi)) for r in ranges),
        )

    def to_workspace(self, p_open: float = 0.5):
        """A :class:`rosa.data.states.WorkspaceConfig` drawing targets uniformly inside this box."""
        lo = self.angle_low or (0.0, 0.0, -np.pi / 2)
        hi = self.angle_high or (0.0, 0.0, np.pi / 2)
        return WorkspaceConfig(
            low=self.low,
            high=self.high,
            roll=(lo[0], hi[0]),
            pitch=(lo[1], hi[1]),
            yaw=(lo[2], hi[2]),
            p_open=p_open,
        )

    def to_dict(self) -> dict:
        def floats(v):
            return None if v is None else [round(float(x), 6) for x in v]

        return {
            "low": floats(self.low),
            "high": floats(self.high),
            "angle_low": floats(self.angle_low),
            "angle_high": floats(self.angle_high),
        }


def _clip_angle(a: float, lo: float, hi: float) -> float:
    a = float(wrap_angle(a))
    if lo <= a <= hi:
        return a
    # Outside the allowed arc: go to the circularly nearer end.
    d_lo = abs(float(wrap_angle(a - lo)))
    d_hi = abs(float(wrap_angle(a - hi)))
    return lo if d_lo <= d_hi else hi


# --------------------------------------------------------------------------- robot protocol
@dataclass
class MoveResult:
    """What one ``move_to`` did. ``ok`` False means the robot refused or failed; ``reason`` says why.

    ``moved`` tells whether the arm may have moved at all (a target refused by the safety box never moves it).
    ``success`` is the task outcome when the robot can know it (simulation), else ``None``.
    """

    ok: bool
    reason: str = ""
    state: np.ndarray | None = None
    moved: bool = True
    success: bool | None = None
    info: dict = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """A robot arm driven by absolute 7-DoF keyframe targets.

    * ``observe()`` -> ``(image uint8 (H, W, 3), state float32 (7,))``: the camera view and the current pose;
    * ``move_to(action)`` -> :class:`MoveResult`: go to the target (after checking ``safety_box``; a target
      outside it is refused *before* anything moves), *then* set the gripper, as the simulator does: with
      ``fold_gripper`` (rosa.data.episodes) one action is "move there, then close";
    * ``home()`` -> :class:`MoveResult`: back to the home pose, gripper open;
    * ``close()``: release hardware.
    """

    safety_box: SafetyBox

    def observe(self) -> tuple[np.ndarray, np.ndarray]: ...

    def move_to(self, action: np.ndarray) -> MoveResult: ...

    def home(self) -> MoveResult: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- camera
@runtime_checkable
class Camera(Protocol):
    """Anything that returns the latest RGB frame as uint8 ``(H, W, 3)``."""

    def read(self) -> np.ndarray: ...

    def close(self) -> None: ...


class FakeCamera:
    """A camera for tests and dry runs: returns a fixed image, or calls ``frame_fn()`` for each read."""

    def __init__(
        self, image: np.ndarray | None = None, frame_fn: Callable[[], np.ndarray] | None = None
    ) -> None:
        if image is None and frame_fn is None:
            image = np.zeros((224, 224, 3), np.uint8)
        self._image = None if image is None else _check_image(image, "FakeCamera image")
        self._frame_fn = frame_fn
        self.reads = 0

    def read(self) -> np.ndarray:
        self.reads += 1
        if self._frame_fn is not None:
            return _check_image(self._frame_fn(), "FakeCamera frame")
        return self._image.copy()

    def close(self) -> None:
        pass


def _check_image(image: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what}: expected uint8 RGB (H, W, 3), got {a.dtype} {a.shape}")
    return a


# --------------------------------------------------------------------------- closed-loop control
@dataclass
class StepRecord:
    step: int
    state: np.ndarray
    action: np.ndarray
    ok: bool
    reason: str = ""


@dataclass
class RunResult:
    """A closed-loop run. ``stop`` is why it ended: "success", "safety_stop", "move_failed", or, when it ran out its
    steps, "stalled" / "looping" / "max_steps" (the labels of :mod:`rosa.cycles`: the last actions one and the
    same, cycling through two or three, or still moving)."""

    steps: list[StepRecord]
    stop: str
    message: str = ""
    success: bool | None = None


def run_policy(
    robot: Robot,
    policy: Policy,
    instruction: str,
    max_steps: int = 25,
    on_step: Callable[[StepRecord], None] | None = None,
    stop_on_cycle: bool = False,
) -> RunResult:
    """Keyframe control: observe -> predict the next keyframe -> check it against the safety box -> move.

    An out-of-box prediction is a *safety stop*: the run ends with a message and the arm stays where it is.
    ``stop_on_cycle`` ends the run as soon as the last ``LOOP_STEPS`` actions repeat one action or a cycle of two or
    three: a greedy policy that sees (nearly) the same image again answers the same, so it will not leave the cycle,
    and on a real arm the remaining steps only wear it (``rosa eval`` keeps going, as the protocol says).
    """
    if max_steps < 1:
        raise ValueError(f"max_steps: expected >= 1, got {max_steps}")
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError("instruction: expected a non-empty string")
    steps: list[StepRecord] = []
    for i in range(max_steps):
        image, state = robot.observe()
        action = np.asarray(policy.predict(image, instruction), dtype=np.float32).reshape(-1)
        check = robot.safety_box.check(action)
        if not check.ok:
            rec = StepRecord(i, state, action, False, check.reason)
            steps.append(rec)
            if on_step:
                on_step(rec)
            return RunResult(
                steps, "safety_stop", f"safety stop at step {i}: {check.reason}; the arm was not moved"
            )
        res = robot.move_to(action)
        rec = StepRecord(i, state, action, res.ok, res.reason)
        steps.append(rec)
        if on_step:
            on_step(rec)
        if not res.ok:
            return RunResult(steps, "move_failed", f"move failed at step {i}: {res.reason}", res.success)
        if res.success:
            return RunResult(steps, "success", f"task succeeded after {i + 1} steps", True)
        if (
            stop_on_cycle
            and i + 1 < max_steps
            and (period := loop_period([r.action for r in steps])) is not None
        ):
            return _cycle_result(steps, period, f"stopped early at step {i}, caught in a cycle")
    period = loop_period([rec.action for rec in steps])
    if period is None:
        return RunResult(steps, "max_steps", f"stopped after the step limit of {max_steps}", False)
    return _cycle_result(steps, period, f"stopped after the step limit of {max_steps}")


def _cycle_result(steps: list[StepRecord], period: int, when: str) -> RunResult:
    what = "the same action" if period == 1 else f"a cycle of {period} actions"
    return RunResult(
        steps, cycle_label(period), f"{when}; the last {LOOP_STEPS} steps repeated {what}", False
    )


# --------------------------------------------------------------------------- robot-state collection
@dataclass(frozen=True)
class RobotStatesConfig:
    """Automated robot-state collection on a robot (paper Sec. 3.1: random moves in a safe space).

    Targets are drawn by the data stage's :class:`rosa.data.states.WorkspaceConfig` sampler (the same one
    the simulated collection uses); ``p_open`` is the probability of an open-gripper target.
    """

    num_samples: int = field(default=100, metadata={"range": (1, 1_000_000)})
    """Random safe targets to visit."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """Seed of the target sampling."""
    p_open: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    """Probability that a target has the gripper open."""
    home_every: int = field(default=0, metadata={"range": (0, 1_000_000)})  # re-centres a drifting real arm
    """Return home after this many moves (0 = never)."""
    max_failures: int = field(default=50, metadata={"range": (1, 1_000_000)})
    """Give up after this many refused or failed moves in a row."""


def plan_robot_states(box: SafetyBox, config: RobotStatesConfig) -> np.ndarray:
    """The random safe targets a collection run will visit, in order (``--dry-run`` prints these)."""
    if config.num_samples < 1:
        raise ValueError(f"num_samples: expected >= 1, got {config.num_samples}")
    workspace = box.to_workspace(config.p_open)
    workspace.check()
    rng = np.random.default_rng(config.seed)
    return np.stack([workspace.sample(rng) for _ in range(config.num_samples)]).astype(np.float32)


def collect_robot_states(
    robot: Robot,
    targets: np.ndarray,
    scene: str = "",
    task: str = "",
    config: RobotStatesConfig = RobotStatesConfig(),
) -> Iterator[Sample]:
    """Visit each target and yield a state Sample of what the robot *reads back* once it has settled.

    The label is the measured state, not the commanded target, so tracking error never leaks into the labels.
    Targets outside the robot's safety box are skipped (never sent); failed moves are skipped and counted.
    """
    fails = 0
    for i, target in enumerate(np.asarray(targets, dtype=np.float32).reshape(-1, 7)):
        if config.home_every and i and i % config.home_every == 0:
            robot.home()
        if not robot.safety_box.check(target).ok:
            continue
        res = robot.move_to(target)
        if not res.ok:
            fails += 1
            if fails >= config.max_failures:
                raise RuntimeError(
                    f"state collection: {fails} moves in a row failed (last: {res.reason}); check the safety box"
                )
            continue
        fails = 0
        image, state = robot.observe()
        yield Sample(
            image=image,
            instruction=STATE_INSTRUCTION,
            target=state,
            kind="state",
            task=task,
            episode=0,
            step=i,
            scene=scene,
        )
