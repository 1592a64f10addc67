"""LeRobotDataset v3 -> rosa dataset.

A dense real-robot recording is imported like our sim demos: the 7-DoF end-effector pose per frame (picked out
of a state column by :class:`LeRobotMapping`), keyframes by :func:`rosa.data.keyframes.extract_keyframes`,
duplicate keyframes merged, and one action sample per keyframe pair (image at ``k_j``, target = pose at
``k_{j+1}``) via :mod:`rosa.data.episodes`. Frames are decoded with PyAV and matched to the frame timestamps as
lerobot does (``video time = from_timestamp + timestamp``). A joint-space recording gets its pose by forward
kinematics of a robot model (:mod:`rosa.data.lerobot.kinematics`). A rosa export (``info.json["rosa"]["layout"] ==
"samples"``) is read back frame by frame, as the samples it was written from.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rosa.core import GRIPPER_DIM, STATE_INSTRUCTION, Sample, euler_to_mat, mat_to_euler
from rosa.data.episodes import sample_frames
from rosa.data.keyframes import (
    DEFAULT_EPS,
    extract_keyframes,
    fold_gripper_keyframes,
    merge_duplicate_keyframes,
    settle_gripper_keyframes,
)
from rosa.data.lerobot.config import LeRobotMapping
from rosa.data.lerobot.kinematics import ForwardKinematics
from rosa.data.lerobot.reader import LeRobotEpisode, LeRobotReader
from rosa.data.lerobot.spec import DEFAULT_CAMERA, LAYOUT_SAMPLES, STEP_FEATURE, LeRobotFormatError
from rosa.progress import progress_bar


def mapped_poses(
    ep: LeRobotEpisode, mapping: LeRobotMapping, fk: ForwardKinematics | None = None
) -> np.ndarray:
    """The episode's 7-DoF poses ``(T, 7)`` in rosa's convention, per the mapping (``fk``: the mapping's loaded
    robot model, so that a caller with many episodes loads it once)."""
    raw = np.asarray(ep.rows[mapping.pose_key], dtype=np.float64)
    if raw.ndim == 1:
        raw = raw[:, None]
    width = raw.shape[1]
    poses = np.zeros((len(raw), 7))
    if mapping.kinematics is not None:
        fk = fk or ForwardKinematics(mapping.kinematics)
        own_gripper = None if mapping.gripper_key else mapping.gripper_index
        if own_gripper is not None and own_gripper >= width:
            raise LeRobotFormatError(
                f"mapping: gripper_index {own_gripper} exceeds the width {width} of column {mapping.pose_key!r}"
            )
        pos, rot = fk(raw[:, fk.joint_columns(width, own_gripper)])
        poses[:, :3] = pos
        poses[:, 3:6] = [mat_to_euler(r) for r in rot]
        g = raw[:, own_gripper] if own_gripper is not None else None
    else:
        idx = list(mapping.pose_indices)
        if max(idx) >= width:
            raise LeRobotFormatError(
                f"mapping: pose_indices {idx} exceed the width {width} of column {mapping.pose_key!r}"
            )
        poses[:, :6] = raw[:, idx[:6]]
        g = None if mapping.gripper_key else raw[:, idx[6]]
    if g is None:
        g = np.asarray(ep.rows[mapping.gripper_key], dtype=np.float64)
        k = mapping.gripper_index or 0
        if g.ndim == 2 and k >= g.shape[1]:
            raise LeRobotFormatError(
                f"mapping: gripper_index {k} exceeds the width {g.shape[1]} of column {mapping.gripper_key!r}"
            )
        g = g[:, k] if g.ndim == 2 else g
    poses[:, GRIPPER_DIM] = _open(g, mapping)
    if mapping.orientation == "ee":
        home_t = euler_to_mat(np.asarray(mapping.home_rpy)).T
        for i in range(len(poses)):
            poses[i, 3:6] = mat_to_euler(euler_to_mat(poses[i, 3:6]) @ home_t)
    if not np.all(np.isfinite(poses)):
        raise LeRobotFormatError(f"episode {ep.index}: non-finite values in the mapped poses")
    return poses.astype(np.float32)


def _open(g: np.ndarray, mapping: LeRobotMapping) -> np.ndarray:
    """Raw gripper readings -> 1.0 open / 0.0 closed."""
    if mapping.gripper_range is not None:
        open_, closed = mapping.gripper_range
        return ((g - closed) / (open_ - closed) >= 0.5).astype(np.float64)
    opened = g >= mapping.gripper_threshold
    return (opened if mapping.gripper_open_high else ~opened).astype(np.float64)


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
    fk = ForwardKinematics(mapping.kinematics) if mapping.kinematics is not None else None
    for ep in reader.episode_frames(cols):
        poses = mapped_poses(ep, mapping, fk)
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
    # The store brings datasets, which `rosa --help` must not load: the CLI imports this package for its configs.
    from rosa.data.store import write_dataset

    reader = LeRobotReader(path)  # validate up front, before any output exists
    source: dict = {}
    if mapping.kinematics is not None:
        fk = ForwardKinematics(mapping.kinematics)  # a bad model or frame name fails here, too
        source["robot_model"] = {"sha256": fk.sha256, "joints": fk.joint_names}
    samples = iter_lerobot_samples(path, mapping)
    if progress:
        samples = progress_bar(samples, desc="import-lerobot", unit="sample")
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
                **source,
            }
        },
    )
