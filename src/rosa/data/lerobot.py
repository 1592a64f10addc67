"""LeRobotDataset v3.0 <-> rosa datasets.

The v3 layout (Hugging Face ``lerobot``, ``codebase_version`` "v3.0")::

    meta/info.json                               fps, features, path templates, totals
    meta/tasks.parquet                           task string (index "task") -> task_index
    meta/episodes/chunk-XXX/file-YYY.parquet     per episode: length, tasks, data file + row range,
                                                 per camera: video file + from/to timestamp
    data/chunk-XXX/file-YYY.parquet              one row per frame, many episodes per file
    videos/<camera key>/chunk-XXX/file-YYY.mp4   many episodes per file, back to back

**Import** (:func:`import_lerobot`) of a dense real-robot recording works like our sim demos: the 7-DoF
end-effector pose per frame (picked out of a state column by :class:`LeRobotMapping`), keyframes by
:func:`rosa.data.keyframes.extract_keyframes`, duplicate keyframes merged, and one action sample per
keyframe pair (image at ``k_j``, target = pose at ``k_{j+1}``) via :mod:`rosa.data.episodes`.
Frames are decoded with PyAV and matched to the frame timestamps as lerobot does
(``video time = from_timestamp + timestamp``).

**Export** (:func:`export_lerobot`) writes each rosa sample as one frame: ``action`` = the 7-DoF target,
``observation.state`` = the robot's current 7-DoF pose (TCP pose and gripper, see :func:`current_states`),
the image as a video feature, the instruction as its task; ``meta/stats.json`` holds min/max/mean/std/count and
the q01/q10/q50/q90/q99 quantiles of the action, the state and the camera (per channel, in [0, 1], shaped
``(3, 1, 1)`` as lerobot writes image stats), which LeRobot's policies normalise with. State samples are recognisable by their
instruction (:data:`rosa.core.STATE_INSTRUCTION`). ``info.json`` carries a ``rosa`` block (layout "samples"
and our per-episode provenance) so that importing an export gives the samples back as they were, instead of
re-cutting keyframes from what are already keyframes.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.core import DIM_NAMES, GRIPPER_DIM, STATE_INSTRUCTION, Sample, euler_to_mat, mat_to_euler
from rosa.provenance import provenance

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
SIM_START_STATE: tuple[float, ...] = (0.45, 0.0, 0.38, 0.0, 0.0, 0.0, 1.0)
"""The pose every simulated rosa episode starts from (``rosa.sim.robot.HOME_POSE``; kept here so that the export
does not import the simulator)."""
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
LAYOUT_SAMPLES = "samples"


class LeRobotFormatError(ValueError):
    """A directory that is not a readable LeRobotDataset v3, or a mapping that does not fit it."""


@dataclass(frozen=True)
class LeRobotMapping:
    """Which LeRobot columns make up our 7-DoF pose and image.

    ``pose_key``/``pose_indices``: the column holding the end-effector pose and the 7 indices in it of
    x, y, z, roll, pitch, yaw, gripper (gripper may come from ``gripper_key``/``gripper_index`` instead).
    ``orientation``: "rosa" when roll/pitch/yaw already follow rosa.core (relative to pointing-down home),
    "ee" when they are the raw end-effector frame as extrinsic XYZ Euler; ``home_rpy`` is then that
    frame's orientation at our home (default: WidowX ``ee_gripper_link`` pointing down = pitch +pi/2).
    ``gripper_threshold``: the raw gripper value at and above which it counts as open (finger distance,
    or a 0..1 command); ``gripper_open_high=False`` when larger means closed.
    ``layout``: "auto" (rosa exports are read as samples, anything else as dense recordings), "dense" or
    "samples".
    """

    camera_key: str | None = None  # None: the dataset's only camera, or DEFAULT_CAMERA among several
    pose_key: str = "observation.state"
    pose_indices: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
    gripper_key: str | None = None
    gripper_index: int = 0
    gripper_threshold: float = 0.5
    gripper_open_high: bool = True
    orientation: str = "rosa"  # "rosa" | "ee"
    home_rpy: tuple[float, float, float] = (0.0, float(np.pi / 2), 0.0)
    layout: str = "auto"  # "auto" | "dense" | "samples"
    task: str = ""  # our `task` name for the samples; default: the dataset directory name
    eps: float | None = None  # keyframe threshold (m); None = rosa.data.keyframes.DEFAULT_EPS
    merge_duplicates: bool = True
    settle_gripper: bool = True  # see rosa.data.episodes: the image after a gripper change shows the new grip
    fold_gripper: bool = True  # see rosa.data.episodes: a gripper-only keyframe joins the move before it

    def __post_init__(self) -> None:
        if self.orientation not in ("rosa", "ee"):
            raise ValueError(f"LeRobotMapping.orientation: expected 'rosa' or 'ee', got {self.orientation!r}")
        if self.layout not in ("auto", "dense", "samples"):
            raise ValueError(
                f"LeRobotMapping.layout: expected 'auto', 'dense' or 'samples', got {self.layout!r}"
            )
        n = 6 if self.gripper_key else 7
        if len(self.pose_indices) not in (n, 7):
            raise ValueError(
                f"LeRobotMapping.pose_indices: expected {n} indices ([x, y, z, roll, pitch, yaw"
                f"{'' if self.gripper_key else ', gripper'}]), got {list(self.pose_indices)}"
            )


# --------------------------------------------------------------------------- reading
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
    import io

    from PIL import Image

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


# --------------------------------------------------------------------------- import
def mapped_poses(ep: LeRobotEpisode, mapping: LeRobotMapping) -> np.ndarray:
    """The episode's 7-DoF poses ``(T, 7)`` in rosa's convention, per the mapping."""
    raw = np.asarray(ep.rows[mapping.pose_key], dtype=np.float64)
    if raw.ndim == 1:
        raw = raw[:, None]
    width = raw.shape[1]
    idx = list(mapping.pose_indices)
    if max(idx) >= width:
        raise LeRobotFormatError(
            f"mapping: pose_indices {idx} exceed the width {width} of column {mapping.pose_key!r}"
        )
    poses = np.zeros((len(raw), 7))
    poses[:, :6] = raw[:, idx[:6]]
    if mapping.gripper_key:
        g = np.asarray(ep.rows[mapping.gripper_key], dtype=np.float64)
        g = g[:, mapping.gripper_index] if g.ndim == 2 else g
    else:
        g = raw[:, idx[6]]
    opened = g >= mapping.gripper_threshold
    poses[:, GRIPPER_DIM] = (opened if mapping.gripper_open_high else ~opened).astype(np.float64)
    if mapping.orientation == "ee":
        home_t = euler_to_mat(np.asarray(mapping.home_rpy)).T
        for i in range(len(poses)):
            poses[i, 3:6] = mat_to_euler(euler_to_mat(poses[i, 3:6]) @ home_t)
    if not np.all(np.isfinite(poses)):
        raise LeRobotFormatError(f"episode {ep.index}: non-finite values in the mapped poses")
    return poses.astype(np.float32)


def _pick_camera(reader: LeRobotReader, key: str | None) -> str:
    cams = reader.cameras
    if key is not None:
        if key not in cams:
            raise LeRobotFormatError(f"camera {key!r} not in the dataset; cameras: {cams or 'none'}")
        return key
    if len(cams) == 1:
        return cams[0]
    if DEFAULT_CAMERA in cams:
        return DEFAULT_CAMERA
    raise LeRobotFormatError(f"the dataset has cameras {cams}; choose one with the camera mapping option")


def iter_lerobot_samples(
    path: str | os.PathLike, mapping: LeRobotMapping = LeRobotMapping()
) -> Iterator[Sample]:
    """Samples from a LeRobot v3 dataset (see the module docstring for the two layouts)."""
    from rosa.data.episodes import (
        fold_gripper_keyframes,
        merge_duplicate_keyframes,
        sample_frames,
        settle_gripper_keyframes,
    )
    from rosa.data.keyframes import DEFAULT_EPS, extract_keyframes

    reader = LeRobotReader(path)
    camera = _pick_camera(reader, mapping.camera_key)
    rosa_meta = reader.info.get("rosa") or {}
    layout = mapping.layout
    if layout == "auto":
        layout = LAYOUT_SAMPLES if rosa_meta.get("layout") == LAYOUT_SAMPLES else "dense"
    task_name = mapping.task or Path(path).resolve().name
    image_cols = [camera] if reader.features[camera].get("dtype") == "image" else []

    if layout == LAYOUT_SAMPLES:
        cols = ["action", *image_cols] + ([STEP_FEATURE] if STEP_FEATURE in reader.features else [])
        ep_meta = {int(e["episode_index"]): e for e in rosa_meta.get("episodes", [])}
        for ep in reader.episode_frames(cols):
            n = len(ep.rows["index"])
            imgs = reader.images(ep, camera, list(range(n)))
            prov = ep_meta.get(ep.index, {})
            for i in range(n):
                kind = "state" if ep.task == STATE_INSTRUCTION else "action"
                yield Sample(
                    image=imgs[i],
                    instruction=ep.task,
                    target=np.asarray(ep.rows["action"][i], dtype=np.float32)[:7],
                    kind=prov.get("kind", kind),
                    task=prov.get("task", task_name),
                    variation=prov.get("variation", ""),
                    episode=int(prov.get("episode", ep.index)),
                    step=int(ep.rows[STEP_FEATURE][i]) if STEP_FEATURE in ep.rows else i,
                    scene=prov.get("scene", ""),
                )
        return

    for key in [mapping.pose_key] + ([mapping.gripper_key] if mapping.gripper_key else []):
        if key not in reader.features:
            raise LeRobotFormatError(
                f"mapping: column {key!r} not in the dataset; features: {sorted(reader.features)}"
            )
    cols = [mapping.pose_key, *image_cols] + ([mapping.gripper_key] if mapping.gripper_key else [])
    eps = DEFAULT_EPS if mapping.eps is None else mapping.eps
    for ep in reader.episode_frames(cols):
        poses = mapped_poses(ep, mapping)
        keys = extract_keyframes(poses[:, :3], poses[:, GRIPPER_DIM], eps=eps)
        if mapping.merge_duplicates:
            keys = merge_duplicate_keyframes(poses, keys)
        if mapping.settle_gripper:
            keys = settle_gripper_keyframes(poses, keys)
        if mapping.fold_gripper:
            keys = fold_gripper_keyframes(poses, keys)
        pairs = sample_frames(keys)
        imgs = reader.images(ep, camera, sorted({obs for obs, _ in pairs}))
        for obs, tgt in pairs:
            yield Sample(
                image=imgs[obs],
                instruction=ep.task,
                target=poses[tgt],
                kind="action",
                task=task_name,
                variation=str(ep.task),
                episode=ep.index,
                step=obs,
                scene=f"lerobot/{Path(path).name}/episode{ep.index}",
            )


def import_lerobot(
    path: str | os.PathLike,
    out: str | os.PathLike,
    mapping: LeRobotMapping = LeRobotMapping(),
    progress: bool = True,
) -> Path:
    """Convert a LeRobot v3 dataset into a rosa dataset directory at ``out``."""
    from tqdm import tqdm

    from rosa.data.store import write_dataset

    reader = LeRobotReader(path)  # validate up front, before any output exists
    samples = iter_lerobot_samples(path, mapping)
    if progress:
        samples = tqdm(samples, desc="import-lerobot", unit="sample")
    return write_dataset(
        samples,
        out,
        meta={
            "source": {
                "format": f"lerobot-{reader.info.get('codebase_version')}",
                "path": str(Path(path).resolve()),
                "robot_type": reader.info.get("robot_type"),
                "fps": reader.fps,
                "episodes": len(reader.episodes),
                "mapping": asdict(mapping),
            }
        },
    )


# --------------------------------------------------------------------------- export
@dataclass(frozen=True)
class ExportConfig:
    fps: int = 10  # keyframe samples have no real frame rate; any fixed rate gives valid timestamps
    camera_key: str = DEFAULT_CAMERA
    codec: str = "libx264"  # h264: decodable everywhere; lerobot also accepts hevc and libsvtav1
    crf: int = 18  # visually lossless for training images
    gop: int = 2  # lerobot's default keyframe interval: cheap random access
    robot_type: str = ""
    # The robot's pose when an episode starts (its step-0 frame's state). Simulated rosa demos start at home;
    # None for data recorded elsewhere whose start is not known (see current_states).
    start_state: tuple[float, ...] | None = SIM_START_STATE

    def __post_init__(self) -> None:
        if self.start_state is not None and len(self.start_state) != 7:
            raise ValueError(
                f"ExportConfig.start_state: expected 7 numbers [x, y, z, roll, pitch, yaw, gripper] or None, "
                f"got {self.start_state!r}"
            )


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
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq
    from tqdm import tqdm

    from rosa.data.store import load_dataset, read_meta

    meta = read_meta(dataset_dir)
    ds = load_dataset(dataset_dir)
    if len(ds) == 0:
        raise ValueError(f"export-lerobot: {dataset_dir} holds no samples")
    cols = ds.select_columns(
        ["instruction", "kind", "task", "variation", "episode", "step", "scene"]
    ).to_dict()
    # One LeRobot episode per (kind, task, variation, episode, scene), frames in step order.
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i in range(len(ds)):
        groups[
            (cols["kind"][i], cols["task"][i], cols["variation"][i], cols["episode"][i], cols["scene"][i])
        ].append(i)
    order = [sorted(rows, key=lambda i: cols["step"][i]) for rows in groups.values()]
    tasks: dict[str, int] = {}
    for i in range(len(ds)):
        tasks.setdefault(cols["instruction"][i], len(tasks))

    first = np.asarray(ds[0]["image"].convert("RGB"))
    h, w = first.shape[:2]
    with atomic_dir(out) as tmp:
        video = _VideoWriter(
            tmp / VIDEO_PATH.format(video_key=config.camera_key, chunk_index=0, file_index=0), w, h, config
        )
        image_hist = np.zeros((3, 256), dtype=np.int64)  # per-channel pixel counts: exact image stats
        frames: dict[str, list] = {
            k: []
            for k in (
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
        }
        episodes: list[dict] = []
        rosa_eps: list[dict] = []
        bar = tqdm(total=len(ds), desc="export-lerobot", unit="sample", disable=not progress)
        g = 0
        for e, rows in enumerate(order):
            t_from = video.n / config.fps
            states, known = current_states(
                np.stack([np.asarray(ds[i]["target"], dtype=np.float32) for i in rows]),
                [cols["kind"][i] for i in rows],
                [int(cols["step"][i]) for i in rows],
                config.start_state,
            )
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
                    image_hist[c] += np.bincount(img[..., c].ravel(), minlength=256)
                frames["action"].append(np.asarray(row["target"], dtype=np.float32))
                frames[STATE_FEATURE].append(states[f])
                frames[STATE_KNOWN_FEATURE].append(bool(known[f]))
                frames["timestamp"].append(np.float32(f / config.fps))
                frames["frame_index"].append(f)
                frames["episode_index"].append(e)
                frames["index"].append(g)
                frames["task_index"].append(tasks[row["instruction"]])
                frames[STEP_FEATURE].append(int(row["step"]))
                g += 1
                bar.update(1)
            i0 = rows[0]
            episodes.append(
                {
                    "episode_index": e,
                    "tasks": [cols["instruction"][i0]],
                    "length": len(rows),
                    "data/chunk_index": 0,
                    "data/file_index": 0,
                    "dataset_from_index": g - len(rows),
                    "dataset_to_index": g,
                    f"videos/{config.camera_key}/chunk_index": 0,
                    f"videos/{config.camera_key}/file_index": 0,
                    f"videos/{config.camera_key}/from_timestamp": t_from,
                    f"videos/{config.camera_key}/to_timestamp": video.n / config.fps,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                }
            )
            rosa_eps.append(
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
            pq, pa.Table.from_pylist(episodes), tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        )
        task_df = pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task"))
        task_df.to_parquet(tmp / TASKS_PATH)
        scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}  # noqa: E731
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": config.robot_type or None,
            "total_episodes": len(episodes),
            "total_frames": g,
            "total_tasks": len(tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": config.fps,
            "splits": {"train": f"0:{len(episodes)}"},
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
                        "video.pix_fmt": video.pix_fmt,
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
            "rosa": {
                "layout": LAYOUT_SAMPLES,
                "source": str(Path(dataset_dir).resolve()),
                "source_meta": {k: meta.get(k) for k in ("counts", "bounds") if k in meta},
                "episodes": rosa_eps,
                "provenance": provenance(),
            },
        }
        atomic_write_json(tmp / INFO_PATH, info)
        stats = {
            "action": _stats(actions),
            STATE_FEATURE: _stats(state_arr),
            config.camera_key: _image_stats(image_hist, g),
        }
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            stats[key] = _stats(np.asarray(frames[key], dtype=np.float64)[:, None])
        atomic_write_json(tmp / STATS_PATH, stats)
    return Path(out)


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
