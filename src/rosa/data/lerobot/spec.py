"""The LeRobotDataset v3.0 layout shared by the reader, the import and the export.

The v3 layout (Hugging Face ``lerobot``, ``codebase_version`` "v3.0")::

    meta/info.json                               fps, features, path templates, totals
    meta/tasks.parquet                           task string (index "task") -> task_index
    meta/episodes/chunk-XXX/file-YYY.parquet     per episode: length, tasks, data file + row range,
                                                 per camera: video file + from/to timestamp
    data/chunk-XXX/file-YYY.parquet              one row per frame, many episodes per file
    videos/<camera key>/chunk-XXX/file-YYY.mp4   many episodes per file, back to back
"""

from __future__ import annotations

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
DEFAULT_CAMERA = "observation.images.front"  # the paper's single front camera
STEP_FEATURE = "rosa.step"
STATE_FEATURE = "observation.state"
STATE_KNOWN_FEATURE = "rosa.state_known"
LAYOUT_SAMPLES = "samples"
"""``info.json["rosa"]["layout"]`` of a rosa export: every frame is one sample (no keyframes to cut)."""


class LeRobotFormatError(ValueError):
    """A directory that is not a readable LeRobotDataset v3, or a mapping that does not fit it."""
