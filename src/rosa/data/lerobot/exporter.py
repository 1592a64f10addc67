"""rosa dataset -> LeRobotDataset v3.

Each rosa sample becomes one frame: ``action`` = the 7-DoF target, ``observation.state`` = the robot's current
7-DoF pose (TCP pose and gripper, see :func:`current_states`), the image as a video feature, the instruction as
its task; ``meta/stats.json`` holds min/max/mean/std/count and the q01/q10/q50/q90/q99 quantiles of the action,
the state and the camera (per channel, in [0, 1], shaped ``(3, 1, 1)`` as lerobot writes image stats), which
LeRobot's policies normalise with. State samples are recognisable by their instruction
(:data:`rosa.core.STATE_INSTRUCTION`). ``info.json`` carries a ``rosa`` block (layout "samples" and our
per-episode provenance) so that importing an export gives the samples back as they were, instead of re-cutting
keyframes from what are already keyframes.
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.core import DIM_NAMES
from rosa.data.lerobot.config import ExportConfig
from rosa.data.lerobot.spec import (
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_PATH,
    INFO_PATH,
    LAYOUT_SAMPLES,
    STATE_FEATURE,
    STATE_KNOWN_FEATURE,
    STATS_PATH,
    STEP_FEATURE,
    TASKS_PATH,
    VIDEO_PATH,
)
from rosa.progress import progress_bar
from rosa.provenance import provenance

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def current_states(
    targets: np.ndarray, kinds: list[str], steps: list[int], start_state: tuple[float, ...] | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(states (N, 7), known (N,))``: the robot's pose at each sample's image, for one episode in step order.

    A state sample's target *is* its current pose. An action sample's image is taken at the keyframe the
    previous move ended on, so its state is the previous sample's target when the target changes there; an
    episode's step-0 frame is at ``start_state``. Where the pose is not known (an augmentation frame in the
    middle of a move, or a first frame with no start state) the last known pose stands in (the move's start;
    for a first frame, its own target) and ``known`` is False.
    """
    t = np.asarray(targets, dtype=np.float32)
    states = np.zeros_like(t)
    known = np.zeros(len(t), dtype=bool)
    for f in range(len(t)):
        if kinds[f] == "state":
            states[f], known[f] = t[f], True
        elif f == 0 or kinds[f - 1] == "state":
            if start_state is not None and steps[f] == 0:
                states[f], known[f] = np.asarray(start_state, dtype=np.float32), True
            else:
                states[f] = t[f]
        elif not np.array_equal(t[f], t[f - 1]):
            states[f], known[f] = t[f - 1], True
        else:
            states[f] = states[f - 1]
    return states, known


def export_lerobot(
    dataset_dir: str | os.PathLike,
    out: str | os.PathLike,
    config: ExportConfig = ExportConfig(),
    progress: bool = True,
) -> Path:
    """Write a rosa dataset as a LeRobotDataset v3 at ``out`` (replacing it atomically)."""
    # The store brings datasets, which `rosa --help` must not load: the CLI imports this package for its configs.
    from rosa.data.store import load_dataset, read_meta

    meta = read_meta(dataset_dir)
    ds = load_dataset(dataset_dir)
    if len(ds) == 0:
        raise ValueError(f"export-lerobot: {dataset_dir} holds no samples")
    cols = ds.select_columns(
        ["instruction", "kind", "task", "variation", "episode", "step", "scene"]
    ).to_dict()
    order, tasks = _episodes_and_tasks(cols, len(ds))
    first = np.asarray(ds[0]["image"].convert("RGB"))
    h, w = first.shape[:2]
    with atomic_dir(out) as tmp:
        video = _VideoWriter(
            tmp / VIDEO_PATH.format(video_key=config.camera_key, chunk_index=0, file_index=0), w, h, config
        )
        enc = _Encoded()
        bar = progress_bar(total=len(ds), desc="export-lerobot", unit="sample", disable=not progress)
        for e, rows in enumerate(order):
            t_from = video.n / config.fps
            _encode_episode(enc, ds, cols, e, rows, tasks, video, config, bar)
            enc.episodes.append(_episode_row(e, rows, cols, enc.n, t_from, video.n / config.fps, config))
            i0 = rows[0]
            enc.rosa_eps.append(
                {
                    "episode_index": e,
                    "kind": cols["kind"][i0],
                    "task": cols["task"][i0],
                    "variation": cols["variation"][i0],
                    "episode": int(cols["episode"][i0]),
                    "scene": cols["scene"][i0],
                }
            )
        bar.close()
        video.close()
        actions, state_arr = _write_tables(tmp, enc, tasks)
        info = _info(config, (h, w), video.pix_fmt, enc, tasks)
        info["rosa"] = {
            "layout": LAYOUT_SAMPLES,
            "source": str(Path(dataset_dir).resolve()),
            "source_meta": {k: meta.get(k) for k in ("counts", "bounds") if k in meta},
            "episodes": enc.rosa_eps,
            "provenance": provenance(),
        }
        atomic_write_json(tmp / INFO_PATH, info)
        stats = {
            "action": _stats(actions),
            STATE_FEATURE: _stats(state_arr),
            config.camera_key: _image_stats(enc.image_hist, enc.n),
        }
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            stats[key] = _stats(np.asarray(enc.frames[key], dtype=np.float64)[:, None])
        atomic_write_json(tmp / STATS_PATH, stats)
    return Path(out)


# The per-frame columns of data/chunk-000/file-000.parquet, in the order they are written.
_FRAME_COLUMNS = (
    "action",
    STATE_FEATURE,
    STATE_KNOWN_FEATURE,
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
    STEP_FEATURE,
)


@dataclass
class _Encoded:
    """What the frames written so far add up to: the per-frame columns, the episode rows, the pixel counts."""

    frames: dict[str, list] = field(default_factory=lambda: {k: [] for k in _FRAME_COLUMNS})
    episodes: list[dict] = field(default_factory=list)
    rosa_eps: list[dict] = field(default_factory=list)
    image_hist: np.ndarray = field(
        default_factory=lambda: np.zeros((3, 256), dtype=np.int64)
    )  # exact image stats
    n: int = 0  # frames written, over all episodes


def _episodes_and_tasks(cols: dict[str, list], n: int) -> tuple[list[list[int]], dict[str, int]]:
    """The sample indices of each LeRobot episode, one per (kind, task, variation, episode, scene), frames in
    step order; and each instruction's task index, in order of first appearance."""
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i in range(n):
        groups[
            (cols["kind"][i], cols["task"][i], cols["variation"][i], cols["episode"][i], cols["scene"][i])
        ].append(i)
    order = [sorted(rows, key=lambda i: cols["step"][i]) for rows in groups.values()]
    tasks: dict[str, int] = {}
    for i in range(n):
        tasks.setdefault(cols["instruction"][i], len(tasks))
    return order, tasks


def _encode_episode(
    enc: _Encoded,
    ds: Any,
    cols: dict[str, list],
    e: int,
    rows: list[int],
    tasks: dict[str, int],
    video: _VideoWriter,
    config: ExportConfig,
    bar: Any,
) -> None:
    """Append episode ``e`` (sample indices ``rows``) to the video and to ``enc``'s frame columns."""
    h, w = video.height, video.width
    states, known = current_states(
        np.stack([np.asarray(ds[i]["target"], dtype=np.float32) for i in rows]),
        [cols["kind"][i] for i in rows],
        [int(cols["step"][i]) for i in rows],
        config.start_state,
    )
    frames = enc.frames
    for f, i in enumerate(rows):
        row = ds[i]
        img = np.asarray(row["image"].convert("RGB"), dtype=np.uint8)
        if img.shape[:2] != (h, w):
            raise ValueError(
                f"export-lerobot: sample {i} is {img.shape[1]}x{img.shape[0]}, the first is {w}x{h}; "
                "a LeRobot video needs one image size"
            )
        video.write(img)
        for c in range(3):
            enc.image_hist[c] += np.bincount(img[..., c].ravel(), minlength=256)
        frames["action"].append(np.asarray(row["target"], dtype=np.float32))
        frames[STATE_FEATURE].append(states[f])
        frames[STATE_KNOWN_FEATURE].append(bool(known[f]))
        frames["timestamp"].append(np.float32(f / config.fps))
        frames["frame_index"].append(f)
        frames["episode_index"].append(e)
        frames["index"].append(enc.n)
        frames["task_index"].append(tasks[row["instruction"]])
        frames[STEP_FEATURE].append(int(row["step"]))
        enc.n += 1
        bar.update(1)


def _episode_row(
    e: int, rows: list[int], cols: dict[str, list], g: int, t_from: float, t_to: float, config: ExportConfig
) -> dict:
    """Episode ``e``'s row of meta/episodes: its task, its frames ``[g - len(rows), g)`` and its video span."""
    return {
        "episode_index": e,
        "tasks": [cols["instruction"][rows[0]]],
        "length": len(rows),
        "data/chunk_index": 0,
        "data/file_index": 0,
        "dataset_from_index": g - len(rows),
        "dataset_to_index": g,
        f"videos/{config.camera_key}/chunk_index": 0,
        f"videos/{config.camera_key}/file_index": 0,
        f"videos/{config.camera_key}/from_timestamp": t_from,
        f"videos/{config.camera_key}/to_timestamp": t_to,
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
    }


def _write_tables(tmp: Path, enc: _Encoded, tasks: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """Write the frames, episodes and tasks parquet files; returns the action and state arrays (for the stats)."""
    # The lerobot extra's: a plain install reads and writes rosa datasets without them.
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    frames = enc.frames
    actions = np.stack(frames["action"]).astype(np.float32)
    state_arr = np.stack(frames[STATE_FEATURE]).astype(np.float32)
    table = pa.table(
        {
            "action": pa.FixedSizeListArray.from_arrays(pa.array(actions.reshape(-1), pa.float32()), 7),
            STATE_FEATURE: pa.FixedSizeListArray.from_arrays(
                pa.array(state_arr.reshape(-1), pa.float32()), 7
            ),
            STATE_KNOWN_FEATURE: pa.array(frames[STATE_KNOWN_FEATURE], pa.bool_()),
            "timestamp": pa.array(frames["timestamp"], pa.float32()),
            "frame_index": pa.array(frames["frame_index"], pa.int64()),
            "episode_index": pa.array(frames["episode_index"], pa.int64()),
            "index": pa.array(frames["index"], pa.int64()),
            "task_index": pa.array(frames["task_index"], pa.int64()),
            STEP_FEATURE: pa.array(frames[STEP_FEATURE], pa.int64()),
        }
    )
    _write_parquet(pq, table, tmp / DATA_PATH.format(chunk_index=0, file_index=0))
    _write_parquet(
        pq, pa.Table.from_pylist(enc.episodes), tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
    )
    task_df = pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task"))
    task_df.to_parquet(tmp / TASKS_PATH)
    return actions, state_arr


def _info(
    config: ExportConfig, size: tuple[int, int], pix_fmt: str, enc: _Encoded, tasks: dict[str, int]
) -> dict:
    """meta/info.json but its ``rosa`` block: the layout, the counts and the features."""
    h, w = size
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}  # noqa: E731
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": config.robot_type or None,
        "total_episodes": len(enc.episodes),
        "total_frames": enc.n,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": config.fps,
        "splits": {"train": f"0:{len(enc.episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": {
            config.camera_key: {
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": h,
                    "video.width": w,
                    "video.codec": "h264" if config.codec == "libx264" else config.codec,
                    "video.pix_fmt": pix_fmt,
                    "video.is_depth_map": False,
                    "video.fps": config.fps,
                    "video.channels": 3,
                    "has_audio": False,
                },
            },
            "action": {"dtype": "float32", "shape": [7], "names": list(DIM_NAMES)},
            STATE_FEATURE: {"dtype": "float32", "shape": [7], "names": list(DIM_NAMES)},
            STATE_KNOWN_FEATURE: scalar("bool"),
            STEP_FEATURE: scalar("int64"),
            "timestamp": scalar("float32"),
            "frame_index": scalar("int64"),
            "episode_index": scalar("int64"),
            "index": scalar("int64"),
            "task_index": scalar("int64"),
        },
    }


def _write_parquet(pq, table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _stats(x: np.ndarray) -> dict[str, list]:
    out = {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [int(len(x))],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0).tolist()
    return out


def _image_stats(hist: np.ndarray, frames: int) -> dict[str, list]:
    """Per-channel stats of pixel values in [0, 1] from ``(3, 256)`` counts, shaped ``(3, 1, 1)`` like lerobot's
    image stats; ``count`` is the number of frames, as lerobot counts images."""
    values = np.arange(256) / 255.0
    n = hist.sum(1)
    mean = (hist * values).sum(1) / n
    std = np.sqrt(np.maximum((hist * values**2).sum(1) / n - mean**2, 0.0))
    cum = np.cumsum(hist, 1) / n[:, None]

    def per_channel(v: np.ndarray) -> list:
        return [[[float(x)]] for x in v]

    out = {
        "min": per_channel(values[np.argmax(hist > 0, 1)]),
        "max": per_channel(values[255 - np.argmax(hist[:, ::-1] > 0, 1)]),
        "mean": per_channel(mean),
        "std": per_channel(std),
        "count": [int(frames)],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = per_channel(values[np.argmax(cum >= q, 1)])
    return out


class _VideoWriter:
    """Append RGB frames to one MP4 with PyAV; frame ``n`` has pts ``n`` in a ``1/fps`` time base."""

    def __init__(self, path: Path, width: int, height: int, config: ExportConfig) -> None:
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), mode="w")
        self._stream = self._container.add_stream(config.codec, rate=Fraction(config.fps))
        self._stream.width, self._stream.height = width, height
        # 4:2:0 needs even sizes; odd-sized images keep full chroma instead of being cropped.
        self.width, self.height = width, height
        self.pix_fmt = "yuv420p" if width % 2 == 0 and height % 2 == 0 else "yuv444p"
        self._stream.pix_fmt = self.pix_fmt
        self._stream.time_base = Fraction(1, config.fps)
        self._stream.options = {"crf": str(config.crf), "g": str(config.gop)}
        self.n = 0

    def write(self, image: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(image, format="rgb24")
        frame.pts = self.n
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.n += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
