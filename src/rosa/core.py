"""The contracts every stage shares: the 7-DoF vector, its Euler convention, Sample and Bounds.

Everything here is plain numpy so that sim, data, tokenizer, model and serve can all import it
without pulling in MuJoCo or torch.

The 7-DoF vector ``[x, y, z, roll, pitch, yaw, gripper]``
---------------------------------------------------------
* position in metres, in the robot base frame;
* orientation as **extrinsic XYZ Euler angles** in radians: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
  (the same as ``scipy.spatial.transform.Rotation.from_euler("xyz", ...)``), each in ``[-pi, pi)``;
* orientation is that of the *tool frame* relative to the **home orientation** (gripper pointing
  straight down, fingers opening along the base y axis). A top-down grasp therefore reads
  roll = pitch = 0, far from the +-pi seam where a raw end-effector frame would sit and flip
  between bin 0 and bin 255;
* gripper: 1 = open, 0 = closed.

An *Action* is a target keyframe and a *State* is the current pose: same type, different meaning.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from rosa.atomic import atomic_write_text

DIM_NAMES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
POSE_DIM = 7
POSITION_DIMS = (0, 1, 2)
ANGLE_DIMS = (3, 4, 5)
GRIPPER_DIM = 6

STATE_INSTRUCTION = "What is the current state of the robot?"
"""The one fixed instruction paired with every robot-state sample (paper Sec. 3.1)."""

SampleKind = Literal["action", "state"]
SAMPLE_KINDS: tuple[str, ...] = ("action", "state")


# --------------------------------------------------------------------------- Euler convention
def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def grasp_yaw_error_deg(pred: np.ndarray | float, true: np.ndarray | float) -> np.ndarray:
    """|pred - true| in degrees modulo a half turn: a parallel gripper grasps the same at yaw y and y + 180, so 89
    against -89 is 2 degrees off, not 178 (the experts' yaws lie in [-90, 90), ``rosa.sim.tasks.base.grasp_yaw``)."""
    d = np.degrees(np.asarray(pred, dtype=np.float64) - np.asarray(true, dtype=np.float64))
    return np.abs((d + 90.0) % 180.0 - 90.0)


def euler_to_mat(rpy: np.ndarray) -> np.ndarray:
    """Extrinsic XYZ Euler (roll, pitch, yaw) -> 3x3 rotation matrix ``Rz @ Ry @ Rx``."""
    r, p, y = (float(v) for v in np.asarray(rpy, dtype=np.float64).reshape(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def mat_to_euler(m: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> extrinsic XYZ Euler (roll, pitch, yaw), the inverse of :func:`euler_to_mat`.

    At gimbal lock (|pitch| = pi/2) roll is set to 0 and yaw absorbs the rotation.
    """
    m = np.asarray(m, dtype=np.float64).reshape(3, 3)
    sp = -m[2, 0]
    pitch = np.arcsin(np.clip(sp, -1.0, 1.0))
    if abs(sp) < 1.0 - 1e-9:
        roll = np.arctan2(m[2, 1], m[2, 2])
        yaw = np.arctan2(m[1, 0], m[0, 0])
    else:  # gimbal lock
        roll = 0.0
        yaw = np.arctan2(-m[0, 1], m[1, 1])
    return wrap_angle(np.array([roll, pitch, yaw]))


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion in MuJoCo order ``(w, x, y, z)`` -> 3x3 rotation matrix."""
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4) / np.linalg.norm(q))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit quaternion ``(w, x, y, z)`` with w >= 0."""
    m = np.asarray(m, dtype=np.float64).reshape(3, 3)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Geodesic angle in radians between two rotation matrices."""
    c = (np.trace(np.asarray(a).T @ np.asarray(b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def check_pose(v: np.ndarray, what: str = "7-DoF vector") -> np.ndarray:
    """Validate and return a float32 ``(7,)`` or ``(N, 7)`` array, with a clear error otherwise."""
    a = np.asarray(v, dtype=np.float64)
    if a.shape[-1:] != (POSE_DIM,) or a.ndim not in (1, 2):
        raise ValueError(
            f"{what}: expected shape (7,) or (N, 7) as [x, y, z, roll, pitch, yaw, gripper], got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a.reshape(-1, POSE_DIM)))
        row, col = (int(i) for i in bad[0])
        raise ValueError(f"{what}: non-finite value in row {row}, dimension '{DIM_NAMES[col]}'")
    return a.astype(np.float32)


# --------------------------------------------------------------------------- Sample
@dataclass
class Sample:
    """One training example: an observation, an instruction and a 7-DoF target.

    For ``kind == "action"`` the target is the *next* keyframe; for ``kind == "state"`` it is the
    robot's *current* state and the instruction is :data:`STATE_INSTRUCTION`.
    """

    image: np.ndarray  # uint8 (H, W, 3)
    instruction: str
    target: np.ndarray  # float32 (7,)
    kind: SampleKind
    task: str = ""
    variation: str = ""
    episode: int = -1
    step: int = -1
    scene: str = ""

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"Sample.image: expected uint8 (H, W, 3), got {img.dtype} {img.shape}")
        if self.kind not in SAMPLE_KINDS:
            raise ValueError(f"Sample.kind: expected one of {SAMPLE_KINDS}, got {self.kind!r}")
        if not isinstance(self.instruction, str) or not self.instruction.strip():
            raise ValueError("Sample.instruction: expected a non-empty string")
        self.image = img
        self.target = check_pose(
            self.target, f"Sample.target (task={self.task!r}, episode={self.episode}, step={self.step})"
        )


# --------------------------------------------------------------------------- Bounds
FEASIBLE_MARGIN = (0.02, 0.05)
"""(metres, radians) beyond the experts' keyframes: the feasible action space that robot states are drawn from
(paper Sec. 3.2) and the range that every arm of a comparison tokenizes over, so that states lie inside the
bounds and ROSA's bins are the baseline's."""

BoundsMethod = Literal["minmax", "quantile"]

CONSTANT_HALF_WIDTH = 1e-3
"""Half the range :meth:`Bounds.fit` gives a dimension whose targets are all one value (radians or metres)."""


@dataclass(frozen=True)
class Bounds:
    """Per-dimension quantisation range ``[low, high]`` for the 7-DoF vector.

    Angle dimensions (roll, pitch, yaw) are circular. For them ``low`` is the start of the
    smallest arc that holds the data and ``high = low + arc`` may exceed pi; :meth:`unwrap`
    maps any angle onto that arc (values in the uncovered gap go to the nearer end), so two
    equal angles can never land in far-apart bins. The gripper always spans ``[0, 1]``.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    method: str = "minmax"
    quantiles: tuple[float, float] = (0.0, 1.0)
    source: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.low) != POSE_DIM or len(self.high) != POSE_DIM:
            raise ValueError(
                f"Bounds: expected 7 low and 7 high values, got {len(self.low)} and {len(self.high)}"
            )
        for i, (lo, hi) in enumerate(zip(self.low, self.high, strict=True)):
            if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
                raise ValueError(f"Bounds: dimension '{DIM_NAMES[i]}' has invalid range [{lo}, {hi}]")

    @property
    def low_array(self) -> np.ndarray:
        return np.asarray(self.low, dtype=np.float64)

    @property
    def high_array(self) -> np.ndarray:
        return np.asarray(self.high, dtype=np.float64)

    def unwrap(self, v: np.ndarray) -> np.ndarray:
        """Map angle dimensions of ``(..., 7)`` onto their arc ``[low, high]`` (see class doc)."""
        v = np.array(v, dtype=np.float64, copy=True)
        for d in ANGLE_DIMS:
            lo, hi = self.low[d], self.high[d]
            a = lo + np.mod(v[..., d] - lo, 2 * np.pi)  # in [lo, lo + 2pi)
            over = a > hi
            # In the gap: go to whichever arc end is circularly nearer.
            to_low = over & ((a - hi) > (lo + 2 * np.pi - a))
            a = np.where(to_low, a - 2 * np.pi, a)
            v[..., d] = a
        return v

    @classmethod
    def fit(
        cls,
        targets: np.ndarray,
        quantiles: tuple[float, float] = (0.0, 1.0),
        margin: float = 0.0,
        source: str = "",
    ) -> Bounds:
        """Fit bounds to ``(N, 7)`` targets: min/max (or the given quantiles) per dimension.

        ``margin`` widens each non-gripper range by that fraction on both sides.
        """
        t = check_pose(targets, "Bounds.fit targets").astype(np.float64).reshape(-1, POSE_DIM)
        if len(t) == 0:
            raise ValueError("Bounds.fit: no targets given")
        qlo, qhi = quantiles
        if not (0.0 <= qlo < qhi <= 1.0):
            raise ValueError(f"Bounds.fit: quantiles must satisfy 0 <= low < high <= 1, got {quantiles}")
        low = np.zeros(POSE_DIM)
        high = np.zeros(POSE_DIM)
        for d in range(POSE_DIM):
            col = t[:, d]
            if d == GRIPPER_DIM:
                low[d], high[d] = 0.0, 1.0
                continue
            if d in ANGLE_DIMS:
                start = _smallest_arc_start(col)
                col = start + np.mod(col - start, 2 * np.pi)
            low[d], high[d] = np.quantile(col, qlo), np.quantile(col, qhi)
            if high[d] - low[d] < 1e-6:  # constant dimension: give it a tiny range
                low[d] -= CONSTANT_HALF_WIDTH
                high[d] += CONSTANT_HALF_WIDTH
            pad = margin * (high[d] - low[d])
            low[d] -= pad
            high[d] += pad
        method = "minmax" if quantiles == (0.0, 1.0) else "quantile"
        return cls(tuple(map(float, low)), tuple(map(float, high)), method, tuple(quantiles), source)

    def widen(self, position: float, angle: float, source: str = "") -> Bounds:
        """These bounds with ``position`` metres added on both sides of x, y, z and ``angle`` radians on both sides
        of roll, pitch, yaw (an arc never exceeds a full turn); the gripper keeps ``[0, 1]``."""
        if position < 0 or angle < 0:
            raise ValueError(f"Bounds.widen: margins must be >= 0, got position {position}, angle {angle}")
        low, high = list(self.low), list(self.high)
        for d in range(POSE_DIM):
            if d == GRIPPER_DIM:
                continue
            m = angle if d in ANGLE_DIMS else position
            low[d], high[d] = low[d] - m, high[d] + m
            if d in ANGLE_DIMS and high[d] - low[d] > 2 * np.pi:
                mid = (low[d] + high[d]) / 2
                low[d], high[d] = mid - np.pi, mid + np.pi
        return Bounds(
            tuple(map(float, low)),
            tuple(map(float, high)),
            self.method,
            self.quantiles,
            source or self.source,
            dict(self.extra),
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dims"] = list(DIM_NAMES)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Bounds:
        try:
            return cls(
                low=tuple(float(x) for x in d["low"]),
                high=tuple(float(x) for x in d["high"]),
                method=str(d.get("method", "minmax")),
                quantiles=tuple(d.get("quantiles", (0.0, 1.0))),
                source=str(d.get("source", "")),
                extra=dict(d.get("extra", {})),
            )
        except (KeyError, TypeError) as e:
            raise ValueError(f"Bounds: malformed bounds dict ({e}); expected keys 'low' and 'high'") from e

    def save(self, path) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path) -> Bounds:
        with open(path) as f:
            return cls.from_dict(json.load(f))


def _smallest_arc_start(angles: np.ndarray) -> float:
    """Start angle of the smallest arc covering all ``angles`` (the complement of the largest gap)."""
    a = np.sort(wrap_angle(angles))
    if len(a) == 1:
        return float(a[0])
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * np.pi]]))
    k = int(np.argmax(gaps))
    return float(a[(k + 1) % len(a)])


# --------------------------------------------------------------------------- Seeds
EVAL_SEED_START = 1 << 30
"""Seeds at or above this value are reserved for closed-loop evaluation episodes.

Every data-collection seed (demos, states, pretraining scenes) must lie below it, so training and
evaluation layouts are disjoint by construction (:func:`check_train_seed`).
"""


def check_train_seed(seed: int, what: str = "seed") -> int:
    """Return ``seed`` if it is a valid training-side seed, else raise a clear error."""
    if not isinstance(seed, (int, np.integer)) or seed < 0 or seed >= EVAL_SEED_START:
        raise ValueError(
            f"{what}={seed!r}: training-side seeds must be integers in [0, {EVAL_SEED_START}); "
            "seeds above that are reserved for evaluation episodes"
        )
    return int(seed)


def eval_seed(task: str, repeat: int, episode: int) -> int:
    """The fixed, pre-generated seed of evaluation episode ``episode`` of ``repeat`` for ``task``.

    Stable across runs and machines (CRC32 of the task name, not Python's salted ``hash``).
    """
    if repeat < 0 or episode < 0 or episode >= 10_000 or repeat >= 100:
        raise ValueError(
            f"eval_seed: need 0 <= repeat < 100 and 0 <= episode < 10000, got {repeat}, {episode}"
        )
    return EVAL_SEED_START + (zlib.crc32(task.encode()) % 100_000) * 1_000_000 + repeat * 10_000 + episode


# --------------------------------------------------------------------------- Policy protocol
@runtime_checkable
class Policy(Protocol):
    """Anything that maps an image and an instruction to a 7-DoF action in physical units.

    ``predict(image, instruction)`` takes one uint8 ``(H, W, 3)`` image and a string and returns
    float32 ``(7,)``; given a list/array of images and a list of strings it returns ``(B, 7)``.
    """

    def predict(self, image, instruction): ...
