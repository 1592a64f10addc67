"""What an import or export of a LeRobotDataset is asked to do: :class:`LeRobotMapping` (which columns make up
the pose and the image) and :class:`ExportConfig` (how the video and metadata are written).

Light on purpose (no datasets, pyarrow or av): ``rosa data import-lerobot`` and ``export-lerobot`` generate their
options from these fields at ``rosa --help``; a field's attribute docstring is its option's help.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rosa.data.lerobot.kinematics import KinematicsMapping
from rosa.data.lerobot.spec import DEFAULT_CAMERA

SIM_START_STATE: tuple[float, ...] = (0.45, 0.0, 0.38, 0.0, 0.0, 0.0, 1.0)
"""The pose every simulated rosa episode starts from (``rosa.sim.robot.HOME_POSE``; kept here so that the export
does not import the simulator)."""


@dataclass(frozen=True)
class LeRobotMapping:
    """Which LeRobot columns make up our 7-DoF pose and image.

    ``pose_key``/``pose_indices``: the column holding the end-effector pose and the 7 indices in it of
    x, y, z, roll, pitch, yaw, gripper (gripper may come from ``gripper_key``/``gripper_index`` instead).
    ``orientation``: "rosa" when roll/pitch/yaw already follow rosa.core (relative to pointing-down home),
    "ee" when they are the raw end-effector frame as extrinsic XYZ Euler; ``home_rpy`` is then that
    frame's orientation at our home (default: WidowX ``ee_gripper_link`` pointing down = pitch +pi/2).
    ``gripper_threshold``: the raw gripper value at and above which it counts as open (finger distance,
    or a 0..1 command); ``gripper_open_high=False`` when larger means closed. ``gripper_range``: the raw
    ``(open, closed)`` readings instead; the value is normalised to 1 = open, 0 = closed and, since a rosa
    gripper is open or closed, rounded at the halfway point.
    ``kinematics``: for a joint-space recording, the robot model that turns the joint values in ``pose_key``
    into the end-effector pose (see :mod:`rosa.data.lerobot.kinematics`); ``pose_indices`` is then unused and
    the gripper is ``gripper_index`` of ``gripper_key``, or of ``pose_key`` when there is no ``gripper_key``.
    ``layout``: "auto" (rosa exports are read as samples, anything else as dense recordings), "dense" or
    "samples".
    """

    camera_key: str | None = None  # None: the dataset's only camera, or DEFAULT_CAMERA among several
    """Camera key, e.g. observation.images.front."""
    pose_key: str = "observation.state"
    """Column with the end-effector pose."""
    pose_indices: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
    """Indices of x,y,z,roll,pitch,yaw[,gripper] in --pose-key."""
    gripper_key: str | None = None
    """Column with the gripper (default: in the pose)."""
    gripper_index: int | None = field(
        default=None, metadata={"range": (0, 4096)}
    )  # None: 0 of gripper_key; with kinematics and no gripper_key, required
    """Index of the gripper in --gripper-key (default 0), or with --robot-model in --pose-key."""
    gripper_threshold: float = field(default=0.5, metadata={"range": (-1e9, 1e9)})
    """Raw value at/above which = open."""
    gripper_open_high: bool = True
    """Larger raw values mean open (False: smaller ones do)."""
    gripper_range: tuple[float, float] | None = None  # raw (open, closed); overrides the threshold
    """Raw gripper readings 'open,closed' (replaces --gripper-threshold: open above halfway)."""
    kinematics: KinematicsMapping | None = None
    """Joint-space data: the robot model whose forward kinematics gives the pose."""
    orientation: str = "rosa"  # "rosa" | "ee"
    """rosa (relative to pointing-down home) or ee (raw ee Euler)."""
    home_rpy: tuple[float, float, float] = (0.0, float(np.pi / 2), 0.0)
    """With --orientation ee: ee roll,pitch,yaw at home."""
    layout: str = "auto"  # "auto" | "dense" | "samples"
    """auto, dense (cut keyframes) or samples (frames are samples)."""
    task: str = ""  # our `task` name for the samples; default: the dataset directory name
    """Task name for the samples (default: the directory name)."""
    eps: float | None = field(
        default=None, metadata={"range": (1e-9, 1.0)}
    )  # keyframe threshold (m); None = rosa.data.keyframes.DEFAULT_EPS
    """Keyframe stillness threshold (m, default as for sim)."""
    merge_duplicates: bool = True
    """Merge consecutive keyframes at the same pose, as for sim demos."""
    settle_gripper: bool = True  # see rosa.data.episodes: the image after a gripper change shows the new grip
    """Take each keyframe's image after a gripper change has settled, as for sim demos."""
    fold_gripper: bool = True  # see rosa.data.episodes: a gripper-only keyframe joins the move before it
    """Fold gripper-only keyframes into the move before them, as for sim demos (the robot moves, then grips)."""

    def __post_init__(self) -> None:
        if self.orientation not in ("rosa", "ee"):
            raise ValueError(f"LeRobotMapping.orientation: expected 'rosa' or 'ee', got {self.orientation!r}")
        if self.layout not in ("auto", "dense", "samples"):
            raise ValueError(
                f"LeRobotMapping.layout: expected 'auto', 'dense' or 'samples', got {self.layout!r}"
            )
        if self.gripper_range is not None:
            if len(self.gripper_range) != 2 or not np.all(np.isfinite(self.gripper_range)):
                raise ValueError(
                    f"LeRobotMapping.gripper_range: expected two finite numbers (open, closed), "
                    f"got {self.gripper_range!r}"
                )
            if self.gripper_range[0] == self.gripper_range[1]:
                raise ValueError(
                    f"LeRobotMapping.gripper_range: open and closed are both {self.gripper_range[0]}; expected "
                    "two different raw readings"
                )
        if self.gripper_index is not None and self.gripper_index < 0:
            raise ValueError(
                f"LeRobotMapping.gripper_index: expected an index >= 0, got {self.gripper_index}"
            )
        if self.kinematics is not None:
            if self.gripper_index is None and not self.gripper_key:
                raise ValueError(
                    "LeRobotMapping.gripper_index: required with kinematics (the gripper's index in "
                    f"{self.pose_key!r}, beside the joint values)"
                )
            return  # pose_indices do not apply: the pose comes from forward kinematics
        n = 6 if self.gripper_key else 7
        if len(self.pose_indices) not in (n, 7):
            raise ValueError(
                f"LeRobotMapping.pose_indices: expected {n} indices ([x, y, z, roll, pitch, yaw"
                f"{'' if self.gripper_key else ', gripper'}]), got {list(self.pose_indices)}"
            )


@dataclass(frozen=True)
class ExportConfig:
    """How ``export_lerobot`` writes a rosa dataset as a LeRobotDataset v3."""

    fps: int = field(
        default=10, metadata={"range": (1, 1000)}
    )  # keyframe samples have no real frame rate; any fixed rate gives valid timestamps
    """Frame rate written to the dataset and video."""
    camera_key: str = DEFAULT_CAMERA
    """The camera feature the images are written as."""
    codec: str = "libx264"  # h264: decodable everywhere; lerobot also accepts hevc and libsvtav1
    """Video encoder: libx264, hevc or libsvtav1."""
    crf: int = field(default=18, metadata={"range": (0, 63)})  # visually lossless for training images
    """Video quality (lower = better)."""
    gop: int = 2  # lerobot's default keyframe interval: cheap random access
    """Frames between the video's keyframes."""
    robot_type: str = ""
    """robot_type in info.json."""
    # Simulated rosa demos start at home; None for data recorded elsewhere whose start is not known (see
    # current_states).
    start_state: tuple[float, ...] | None = SIM_START_STATE
    """The robot's pose when an episode starts (its step-0 frame's state), or None where it is not known."""

    def __post_init__(self) -> None:
        if self.start_state is not None and len(self.start_state) != 7:
            raise ValueError(
                f"ExportConfig.start_state: expected 7 numbers [x, y, z, roll, pitch, yaw, gripper] or None, "
                f"got {self.start_state!r}"
            )
