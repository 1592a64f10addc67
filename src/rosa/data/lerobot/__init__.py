"""LeRobotDataset v3.0 <-> rosa datasets.

:mod:`~rosa.data.lerobot.spec` holds the v3 layout (paths, feature names) that both directions share;
:mod:`~rosa.data.lerobot.config` what an import or export is asked to do; :mod:`~rosa.data.lerobot.reader` reads
a v3 directory; :mod:`~rosa.data.lerobot.importer` turns one into rosa
samples (:func:`import_lerobot`), with :mod:`~rosa.data.lerobot.kinematics` for joint-space recordings;
:mod:`~rosa.data.lerobot.exporter` writes a rosa dataset as one
(:func:`export_lerobot`). The public names of all six are re-exported here.
None of them loads datasets, pyarrow or av before it is used, so that the CLI can read the configs' fields at
``rosa --help``.
"""

from __future__ import annotations

from rosa.data.lerobot.config import SIM_START_STATE, ExportConfig, LeRobotMapping
from rosa.data.lerobot.exporter import QUANTILES, current_states, export_lerobot
from rosa.data.lerobot.importer import import_lerobot, iter_lerobot_samples, mapped_poses
from rosa.data.lerobot.kinematics import ForwardKinematics, KinematicsMapping
from rosa.data.lerobot.reader import LeRobotEpisode, LeRobotReader, decode_video_frames
from rosa.data.lerobot.spec import (
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_CAMERA,
    EPISODES_PATH,
    INFO_PATH,
    LAYOUT_SAMPLES,
    STATE_FEATURE,
    STATE_KNOWN_FEATURE,
    STATS_PATH,
    STEP_FEATURE,
    TASKS_PATH,
    VIDEO_PATH,
    LeRobotFormatError,
)

__all__ = [
    "CODEBASE_VERSION",
    "DATA_PATH",
    "DEFAULT_CAMERA",
    "EPISODES_PATH",
    "INFO_PATH",
    "LAYOUT_SAMPLES",
    "QUANTILES",
    "SIM_START_STATE",
    "STATE_FEATURE",
    "STATE_KNOWN_FEATURE",
    "STATS_PATH",
    "STEP_FEATURE",
    "TASKS_PATH",
    "VIDEO_PATH",
    "ExportConfig",
    "ForwardKinematics",
    "KinematicsMapping",
    "LeRobotEpisode",
    "LeRobotFormatError",
    "LeRobotMapping",
    "LeRobotReader",
    "current_states",
    "decode_video_frames",
    "export_lerobot",
    "import_lerobot",
    "iter_lerobot_samples",
    "mapped_poses",
]
