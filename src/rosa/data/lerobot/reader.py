"""Reading a LeRobotDataset v3 directory: info, tasks, episodes, frames and (PyAV-decoded) video frames."""

from __future__ import annotations

import io
import json
import os
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from rosa.data.lerobot.spec import CODEBASE_VERSION, INFO_PATH, TASKS_PATH, VIDEO_PATH, LeRobotFormatError


@dataclass
class LeRobotEpisode:
    index: int
    task: str
    rows: dict[str, np.ndarray]  # column -> per-frame values, in frame order
    meta: dict[str, Any]  # the episode's row of meta/episodes


class LeRobotReader:
    """Reads a LeRobotDataset v3 directory: info, tasks, episodes, frames and (PyAV-decoded) video frames."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        info_path = self.root / INFO_PATH
        if not info_path.is_file():
            raise LeRobotFormatError(f"not a LeRobot dataset: {info_path} is missing")
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as e:
            raise LeRobotFormatError(f"{info_path}: not valid JSON ({e})") from e
        version = str(self.info.get("codebase_version", ""))
        if not version.startswith("v3"):
            raise LeRobotFormatError(
                f"{self.root}: LeRobot codebase_version {version or 'unknown'!r} is not supported; expected "
                f"{CODEBASE_VERSION} (convert older datasets with lerobot's convert_dataset_v21_to_v30)"
            )
        self.fps = float(self.info.get("fps", 0)) or None
        self.features: dict[str, dict] = dict(self.info.get("features", {}))
        self.tasks = self._read_tasks()
        self.episodes = self._read_episodes()

    @property
    def cameras(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]

    def _read_tasks(self) -> dict[int, str]:
        # pandas and pyarrow, here and below, are the lerobot extra's: a plain install never reads a LeRobot dataset.
        import pandas as pd

        path = self.root / TASKS_PATH
        if not path.is_file():
            raise LeRobotFormatError(f"not a LeRobot v3 dataset: {path} is missing")
        df = pd.read_parquet(path)
        if "task_index" not in df.columns:
            raise LeRobotFormatError(f"{path}: expected a 'task_index' column, got {list(df.columns)}")
        names = df["task"] if "task" in df.columns else df.index
        return {int(i): str(t) for t, i in zip(names, df["task_index"], strict=True)}

    def _read_episodes(self) -> list[dict]:
        import pyarrow.parquet as pq

        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotFormatError(
                f"not a LeRobot v3 dataset: no meta/episodes/chunk-*/file-*.parquet in {self.root}"
            )
        rows: list[dict] = []
        for f in files:
            rows.extend(pq.read_table(f).to_pylist())
        for r in rows:
            for k in ("episode_index", "dataset_from_index", "dataset_to_index"):
                if k not in r:
                    raise LeRobotFormatError(f"meta/episodes: missing column {k!r} (got {sorted(r)[:12]}...)")
        return sorted(rows, key=lambda r: int(r["episode_index"]))

    def frames(self, columns: list[str]) -> dict[str, np.ndarray]:
        """All frames of all data files, sorted by global ``index``, for the given columns (+ bookkeeping)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotFormatError(
                f"not a LeRobot v3 dataset: no data/chunk-*/file-*.parquet in {self.root}"
            )
        want = list(
            dict.fromkeys(["index", "episode_index", "frame_index", "timestamp", "task_index", *columns])
        )
        tables = []
        for f in files:
            schema = pq.read_schema(f)
            missing = [c for c in want if c not in schema.names and c != "task_index"]
            if missing:
                raise LeRobotFormatError(
                    f"{f.relative_to(self.root)}: no column(s) {missing}; available: {schema.names}"
                )
            tables.append(pq.read_table(f, columns=[c for c in want if c in schema.names]))
        table = pa.concat_tables(tables)
        out = {c: _column_numpy(table.column(c)) for c in table.column_names}
        order = np.argsort(out["index"], kind="stable")
        return {c: v[order] for c, v in out.items()}

    def episode_frames(self, columns: list[str]) -> Iterator[LeRobotEpisode]:
        data = self.frames(columns)
        by_ep: dict[int, np.ndarray] = defaultdict(lambda: np.zeros(0, np.int64))
        ep_col = data["episode_index"]
        for e in np.unique(ep_col):
            by_ep[int(e)] = np.flatnonzero(ep_col == e)
        for meta in self.episodes:
            e = int(meta["episode_index"])
            idx = by_ep.get(e)
            if idx is None or len(idx) == 0:
                raise LeRobotFormatError(f"episode {e}: listed in meta/episodes but has no frames in data/")
            idx = idx[np.argsort(data["frame_index"][idx], kind="stable")]
            rows = {c: v[idx] for c, v in data.items()}
            tasks = meta.get("tasks") or []
            if "task_index" in rows and len(rows["task_index"]):
                task = self.tasks.get(int(rows["task_index"][0]), tasks[0] if tasks else "")
            else:
                task = tasks[0] if tasks else ""
            yield LeRobotEpisode(e, str(task), rows, meta)

    def video_path(self, key: str, chunk: int, file: int) -> Path:
        template = self.info.get("video_path") or VIDEO_PATH
        return self.root / template.format(video_key=key, chunk_index=int(chunk), file_index=int(file))

    def images(self, ep: LeRobotEpisode, camera: str, positions: list[int]) -> dict[int, np.ndarray]:
        """The camera images at the given frame positions of an episode (uint8 ``(H, W, 3)``)."""
        feat = self.features.get(camera)
        if feat is None:
            raise LeRobotFormatError(f"camera {camera!r} not in the dataset; cameras: {self.cameras}")
        if feat.get("dtype") == "image":  # stored in the parquet as {"bytes", "path"}
            return {p: _decode_image_cell(ep.rows[camera][p], self.root) for p in positions}
        prefix = f"videos/{camera}/"
        try:
            chunk, file = ep.meta[prefix + "chunk_index"], ep.meta[prefix + "file_index"]
            t0 = float(ep.meta[prefix + "from_timestamp"])
        except KeyError as e:
            raise LeRobotFormatError(
                f"meta/episodes: episode {ep.index} lacks {e.args[0]!r} for camera {camera}"
            ) from e
        path = self.video_path(camera, chunk, file)
        times = {p: t0 + float(ep.rows["timestamp"][p]) for p in positions}
        fps = float(feat.get("info", {}).get("video.fps", self.fps or 30.0))
        decoded = decode_video_frames(path, sorted(set(times.values())), tolerance=1.0 / fps)
        return {p: decoded[t] for p, t in times.items()}


def _column_numpy(col) -> np.ndarray:
    """A pyarrow column -> numpy; list columns become 2-D float arrays, struct columns an object array."""
    import pyarrow as pa

    t = col.type
    if pa.types.is_list(t) or pa.types.is_fixed_size_list(t) or pa.types.is_large_list(t):
        vals = col.to_pylist()
        try:
            return np.asarray(vals, dtype=np.float64)
        except ValueError as e:
            raise LeRobotFormatError(f"column of ragged lists cannot be read as vectors ({e})") from e
    if pa.types.is_struct(t):
        return np.asarray(col.to_pylist(), dtype=object)
    return col.to_numpy()


def _decode_image_cell(cell: Any, root: Path) -> np.ndarray:
    if isinstance(cell, dict) and cell.get("bytes"):
        return np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"), dtype=np.uint8)
    if isinstance(cell, dict) and cell.get("path"):
        return np.asarray(Image.open(root / cell["path"]).convert("RGB"), dtype=np.uint8)
    raise LeRobotFormatError("image cell: expected {'bytes': ...} or {'path': ...}")


def decode_video_frames(path: Path, times: list[float], tolerance: float) -> dict[float, np.ndarray]:
    """Decode ``path`` once, front to back, keeping the frame nearest each requested time (seconds)."""
    import av

    if not path.is_file():
        raise LeRobotFormatError(f"video file {path} is missing")
    want = sorted(times)
    out: dict[float, np.ndarray] = {}
    j = 0
    prev = None  # (time, frame)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            t = float(frame.time) if frame.time is not None else float(frame.pts * stream.time_base)
            while j < len(want) and t >= want[j] - 1e-9:
                best = prev if prev is not None and abs(prev[0] - want[j]) < abs(t - want[j]) else (t, frame)
                _keep(out, want[j], best, tolerance, path)
                j += 1
            if j == len(want):
                break
            prev = (t, frame)
    while j < len(want):  # requests after the last frame: the last frame if it is close enough
        if prev is None:
            raise LeRobotFormatError(f"video {path} has no frames")
        _keep(out, want[j], prev, tolerance, path)
        j += 1
    return out


def _keep(out: dict, t: float, best: tuple, tolerance: float, path: Path) -> None:
    if abs(best[0] - t) > tolerance:
        raise LeRobotFormatError(
            f"video {path}: no frame within {tolerance:.3f} s of t={t:.3f} s (nearest at {best[0]:.3f} s); "
            "the episode's timestamps and its video disagree"
        )
    out[t] = best[1].to_ndarray(format="rgb24")
