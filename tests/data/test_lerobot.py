"""LeRobot v3 import/export: a dense dataset written by the test itself, and a rosa -> LeRobot -> rosa round trip."""

from __future__ import annotations

import dataclasses
import json
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rosa.core import STATE_INSTRUCTION, Sample, euler_to_mat, mat_to_euler
from rosa.data.keyframes import GRIPPER_DWELL_TOL, extract_keyframes
from rosa.data.lerobot import (
    SIM_START_STATE,
    STATE_FEATURE,
    STATE_KNOWN_FEATURE,
    STEP_FEATURE,
    ExportConfig,
    KinematicsMapping,
    LeRobotFormatError,
    LeRobotMapping,
    current_states,
    export_lerobot,
    import_lerobot,
    iter_lerobot_samples,
)
from rosa.data.store import load_dataset, read_meta, sample_from_row, write_dataset

FPS = 10
H, W = 32, 48
HOME_EE = euler_to_mat([0.0, np.pi / 2, 0.0])  # WidowX ee frame pointing down


def _frame_image(global_frame: int) -> np.ndarray:
    """Uniform grey level that identifies the frame, robust to video compression."""
    return np.full((H, W, 3), 20 + 7 * (global_frame % 30), np.uint8)


def _trajectory(offset: float) -> tuple[np.ndarray, np.ndarray]:
    """A pick: rest, move down, stop, close, lift, stop. Returns (T, 3) positions and finger distance (T,)."""
    p0 = np.array([0.30, offset, 0.20])
    p1 = np.array([0.30, offset, 0.05])
    p2 = np.array([0.35, offset + 0.05, 0.20])
    segs = [np.repeat(p0[None], 3, 0)]
    segs.append(np.linspace(p0, p1, 8)[1:])
    segs.append(np.repeat(p1[None], 5, 0))
    segs.append(np.linspace(p1, p2, 8)[1:])
    segs.append(np.repeat(p2[None], 4, 0))
    pos = np.concatenate(segs)
    fingers = np.full(len(pos), 0.037)  # open (m between fingers)
    fingers[3 + 7 + 2 :] = 0.016  # closes while stopped at p1
    return pos, fingers


def _write_v3(root: Path, states: list[np.ndarray], robot_type: str = "wx250s") -> list[int]:
    """A LeRobot v3 dataset, written independently of rosa: one episode per ``(T, D)`` array of
    ``observation.state`` rows, a front camera video whose frames identify the frame. Returns each episode's
    first global frame."""
    episodes, rows, starts = [], [], []
    (root / "videos/observation.images.front/chunk-000").mkdir(parents=True)
    container = av.open(str(root / "videos/observation.images.front/chunk-000/file-000.mp4"), "w")
    stream = container.add_stream("libx264", rate=Fraction(FPS))
    stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
    stream.time_base = Fraction(1, FPS)
    g = 0
    for e, ep_states in enumerate(states):
        start = g
        for f, state in enumerate(ep_states):
            frame = av.VideoFrame.from_ndarray(_frame_image(g), format="rgb24")
            frame.pts = g
            for pkt in stream.encode(frame):
                container.mux(pkt)
            rows.append(
                dict(
                    index=g,
                    episode_index=e,
                    frame_index=f,
                    timestamp=f / FPS,
                    task_index=e,
                    state=list(state),
                )
            )
            g += 1
        episodes.append(
            {
                "episode_index": e,
                "tasks": [f"task {e}"],
                "length": len(ep_states),
                "data/chunk_index": 0,
                "data/file_index": 0,
                "dataset_from_index": start,
                "dataset_to_index": g,
                "videos/observation.images.front/chunk_index": 0,
                "videos/observation.images.front/file_index": 0,
                "videos/observation.images.front/from_timestamp": start / FPS,
                "videos/observation.images.front/to_timestamp": g / FPS,
            }
        )
        starts.append(start)
    for pkt in stream.encode():
        container.mux(pkt)
    container.close()
    (root / "data/chunk-000").mkdir(parents=True)
    table = pa.table(
        {
            "observation.state": pa.array([r["state"] for r in rows], pa.list_(pa.float32())),
            "timestamp": pa.array([r["timestamp"] for r in rows], pa.float32()),
            "frame_index": pa.array([r["frame_index"] for r in rows], pa.int64()),
            "episode_index": pa.array([r["episode_index"] for r in rows], pa.int64()),
            "index": pa.array([r["index"] for r in rows], pa.int64()),
            "task_index": pa.array([r["task_index"] for r in rows], pa.int64()),
        }
    )
    pq.write_table(table, root / "data/chunk-000/file-000.parquet")
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes), root / "meta/episodes/chunk-000/file-000.parquet")
    names = [f"task {e}" for e in range(len(states))]
    pd.DataFrame({"task_index": list(range(len(states)))}, index=pd.Index(names, name="task")).to_parquet(
        root / "meta/tasks.parquet"
    )
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "fps": FPS,
        "total_episodes": len(states),
        "total_frames": g,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            "observation.images.front": {"dtype": "video", "shape": [H, W, 3], "info": {"video.fps": FPS}},
            "observation.state": {"dtype": "float32", "shape": [len(states[0][0])]},
            "timestamp": {"dtype": "float32", "shape": [1]},
        },
    }
    (root / "meta/info.json").write_text(json.dumps(info))
    return starts


def _write_dense_lerobot(root: Path) -> list[dict]:
    """A 2-episode LeRobot v3 dataset in the WidowX's raw ee convention."""
    yaw = [0.0, 0.4]
    states, truth = [], []
    for e in range(2):
        pos, fingers = _trajectory(0.05 * e)
        ee_rpy = mat_to_euler(euler_to_mat([0.0, 0.0, yaw[e]]) @ HOME_EE)  # raw Interbotix Euler
        # an unrelated dim at 6, gripper at 7
        states.append(np.asarray([[*pos[f], *ee_rpy, 0.123, fingers[f]] for f in range(len(pos))]))
        truth.append({"pos": pos, "fingers": fingers, "yaw": yaw[e]})
    for t, start in zip(truth, _write_v3(root, states), strict=True):
        t["start"] = start
    return truth


WIDOWX_MAPPING = LeRobotMapping(
    pose_indices=(0, 1, 2, 3, 4, 5, 7), orientation="ee", gripper_threshold=0.026, task="pick"
)


@pytest.mark.parametrize("fold", [True, False])
def test_import_dense_recording_cuts_keyframes_like_sim_demos(tmp_path, fold):
    truth = _write_dense_lerobot(tmp_path / "lr")
    mapping = dataclasses.replace(WIDOWX_MAPPING, fold_gripper=fold)
    out = import_lerobot(tmp_path / "lr", tmp_path / "ds", mapping, progress=False)
    ds = load_dataset(out)
    samples = [sample_from_row(ds[i]) for i in range(len(ds))]
    assert read_meta(out)["source"]["format"] == "lerobot-v3.0"
    for e, t in enumerate(truth):
        mine = [s for s in samples if s.episode == e]
        grip = (t["fingers"] >= 0.026).astype(float)
        keys = extract_keyframes(t["pos"], grip)
        # settle_gripper may move a keyframe that follows a gripper change along the dwell after it
        allowed = set(keys)
        for k in keys:
            if k > 0 and grip[k] != grip[k - 1]:
                f = k
                while (
                    f + 1 < len(grip)
                    and grip[f + 1] == grip[k]
                    and np.linalg.norm(t["pos"][f + 1] - t["pos"][k]) < GRIPPER_DWELL_TOL
                ):
                    f += 1
                    allowed.add(f)
        # every sample: image of its observation frame, target = a later keyframe's pose in rosa's convention
        assert len(mine) >= (2 if fold else 3)
        # Unfolded, one sample asks only to close the gripper where the arm stands; folded, every sample moves it.
        gripper_only = [s for s in mine if np.linalg.norm(s.target[:3] - t["pos"][s.step]) < 5e-3]
        assert (len(gripper_only) == 0) if fold else (len(gripper_only) >= 1)
        for s in mine:
            assert s.kind == "action" and s.instruction == f"task {e}" and s.task == "pick"
            assert s.step in allowed
            later = [k for k in sorted(allowed) if k > s.step]
            assert any(np.allclose(s.target[:3], t["pos"][k], atol=1e-6) for k in later)
            # ee pointing down, turned by yaw about the vertical -> rosa rpy (0, 0, yaw)
            np.testing.assert_allclose(s.target[3:6], [0.0, 0.0, t["yaw"]], atol=1e-5)
            expected = _frame_image(t["start"] + s.step)
            assert np.abs(s.image.astype(int) - expected.astype(int)).mean() < 3  # the right video frame
        # the grasp shows up: some target closes the gripper (folded: the first, "go down and close"), and unfolded
        # the first sample still keeps it open
        assert mine[0].image.shape == (H, W, 3)
        assert {float(s.target[6]) for s in mine} == ({0.0} if fold else {0.0, 1.0})
        np.testing.assert_allclose(mine[-1].target[:3], t["pos"][-1], atol=1e-6)


def test_mapping_errors_are_clear(tmp_path):
    _write_dense_lerobot(tmp_path / "lr")
    with pytest.raises(LeRobotFormatError, match="camera 'wrist' not in the dataset"):
        list(iter_lerobot_samples(tmp_path / "lr", LeRobotMapping(camera_key="wrist")))
    with pytest.raises(LeRobotFormatError, match="column 'obs.ee' not in the dataset"):
        list(iter_lerobot_samples(tmp_path / "lr", LeRobotMapping(pose_key="obs.ee")))
    with pytest.raises(LeRobotFormatError, match="exceed the width 8"):
        list(iter_lerobot_samples(tmp_path / "lr", LeRobotMapping(pose_indices=(0, 1, 2, 3, 4, 5, 9))))
    with pytest.raises(ValueError, match="pose_indices"):
        LeRobotMapping(pose_indices=(0, 1, 2))
    info = json.loads((tmp_path / "lr/meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (tmp_path / "lr/meta/info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match="v2.1.*v3.0"):
        import_lerobot(tmp_path / "lr", tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()
    with pytest.raises(LeRobotFormatError, match="info.json is missing"):
        import_lerobot(tmp_path / "nothing", tmp_path / "ds", progress=False)


def _rosa_samples() -> list[Sample]:
    rng = np.random.default_rng(0)
    out = []
    for e in range(2):
        for step in (0, 7, 15):
            img = np.zeros((H, W, 3), np.uint8)
            img[:, : W // 2] = 40 * e + 10 * step % 200
            img[:, W // 2 :] = 200 - step
            out.append(
                Sample(
                    img,
                    "put the banana in the plate",
                    rng.uniform(-1, 1, 7).astype(np.float32),
                    "action",
                    task="banana",
                    variation=f"v{e}",
                    episode=e,
                    step=step,
                    scene=f"s{e}",
                )
            )
    for step in range(3):
        img = np.full((H, W, 3), 90 + 30 * step, np.uint8)
        out.append(
            Sample(
                img,
                STATE_INSTRUCTION,
                rng.uniform(-1, 1, 7).astype(np.float32),
                "state",
                task="banana",
                episode=0,
                step=step,
                scene="states",
            )
        )
    return out


def test_export_then_import_round_trip(tmp_path):
    original = _rosa_samples()
    write_dataset(original, tmp_path / "ours")
    lr = export_lerobot(tmp_path / "ours", tmp_path / "lr", ExportConfig(fps=5), progress=False)
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == len(original)
    assert (
        info["total_episodes"] == 3
        and (lr / "videos/observation.images.front/chunk-000/file-000.mp4").is_file()
    )
    assert set(pd.read_parquet(lr / "meta/tasks.parquet").index) == {
        STATE_INSTRUCTION,
        "put the banana in the plate",
    }

    back = import_lerobot(lr, tmp_path / "again", progress=False)
    ds = load_dataset(back)
    got = {(s.kind, s.episode, s.step, s.scene): s for s in (sample_from_row(ds[i]) for i in range(len(ds)))}
    assert len(got) == len(original)
    for s in original:
        g = got[(s.kind, s.episode, s.step, s.scene)]
        np.testing.assert_array_equal(g.target, s.target)
        assert (g.instruction, g.task, g.variation) == (s.instruction, s.task, s.variation)
        assert np.abs(g.image.astype(int) - s.image.astype(int)).mean() < 3  # h264 at crf 18


def test_export_refuses_mixed_image_sizes(tmp_path):
    s = _rosa_samples()[:2]
    s[1] = Sample(
        np.zeros((16, 16, 3), np.uint8), s[1].instruction, s[1].target, "action", episode=0, step=99
    )
    write_dataset(s, tmp_path / "ours")
    with pytest.raises(ValueError, match="one image size"):
        export_lerobot(tmp_path / "ours", tmp_path / "lr", progress=False)
    assert not (tmp_path / "lr").exists()


def test_cli_import_and_export(tmp_path):
    from typer.testing import CliRunner

    from rosa.cli import app

    runner = CliRunner()
    _write_dense_lerobot(tmp_path / "lr")
    r = runner.invoke(
        app,
        [
            "data",
            "import-lerobot",
            str(tmp_path / "lr"),
            "--out",
            str(tmp_path / "ds"),
            "--pose-indices",
            "0,1,2,3,4,5,7",
            "--orientation",
            "ee",
            "--gripper-threshold",
            "0.026",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "{'action': 4}" in r.output  # 2 per episode: to the grasp and close, then the lift
    r = runner.invoke(app, ["data", "export-lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "back")])
    assert r.exit_code == 0, r.output
    assert "4 frames in 2 episodes" in r.output
    r = runner.invoke(
        app,
        [
            "data",
            "import-lerobot",
            str(tmp_path / "lr"),
            "--out",
            str(tmp_path / "unfolded"),
            "--pose-indices",
            "0,1,2,3,4,5,7",
            "--orientation",
            "ee",
            "--gripper-threshold",
            "0.026",
            "--no-fold-gripper",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "{'action': 6}" in r.output
    r = runner.invoke(
        app,
        ["data", "import-lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "x"), "--camera", "wrist"],
    )
    assert r.exit_code == 2 and "camera 'wrist'" in r.output


# --------------------------------------------------------------------------- observation.state and stats
def test_export_writes_the_current_state_and_image_stats(tmp_path):
    original = _rosa_samples()
    write_dataset(original, tmp_path / "ours")
    lr = export_lerobot(tmp_path / "ours", tmp_path / "lr", ExportConfig(fps=5), progress=False)
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["features"][STATE_FEATURE] == {
        "dtype": "float32",
        "shape": [7],
        "names": info["features"]["action"]["names"],
    }
    table = pq.read_table(lr / "data/chunk-000/file-000.parquet").to_pandas()
    by_scene = {}
    for s in original:
        by_scene.setdefault((s.kind, s.episode, s.scene), []).append(s)
    for ep, frames in table.groupby("episode_index"):
        frames = frames.sort_values("frame_index")
        meta = info["rosa"]["episodes"][ep]
        src = sorted(by_scene[(meta["kind"], meta["episode"], meta["scene"])], key=lambda s: s.step)
        states = np.stack(frames[STATE_FEATURE].to_numpy())
        known = frames[STATE_KNOWN_FEATURE].to_numpy()
        if meta["kind"] == "state":  # a state sample's target is where the robot is
            np.testing.assert_array_equal(states, np.stack([s.target for s in src]))
            assert known.all()
        else:  # step 0 at the start pose, then where the previous move ended
            np.testing.assert_allclose(states[0], SIM_START_STATE)
            np.testing.assert_array_equal(states[1:], np.stack([s.target for s in src[:-1]]))
            assert known.all()
    stats = json.loads((lr / "meta/stats.json").read_text())
    pixels = np.stack([s.image for s in original]).reshape(-1, 3) / 255.0
    cam = stats["observation.images.front"]
    assert np.asarray(cam["mean"]).shape == (3, 1, 1) and cam["count"] == [len(original)]
    np.testing.assert_allclose(np.asarray(cam["mean"]).ravel(), pixels.mean(0), atol=1e-9)
    np.testing.assert_allclose(np.asarray(cam["std"]).ravel(), pixels.std(0), atol=1e-6)
    np.testing.assert_allclose(np.asarray(cam["min"]).ravel(), pixels.min(0))
    np.testing.assert_allclose(np.asarray(cam["max"]).ravel(), pixels.max(0))
    np.testing.assert_allclose(
        np.asarray(cam["q50"]).ravel(), np.quantile(pixels, 0.5, axis=0, method="inverted_cdf")
    )
    all_states = np.stack(table[STATE_FEATURE].to_numpy())
    np.testing.assert_allclose(stats[STATE_FEATURE]["mean"], all_states.mean(0), rtol=1e-5, atol=1e-6)
    for key in ("action", STATE_FEATURE):
        assert {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= set(stats[key])
    # Every numeric feature LeRobot normalises or indexes by has stats.
    assert {k for k, f in info["features"].items() if f["dtype"] not in ("bool", "string")} <= set(stats) | {
        STEP_FEATURE
    }
    # And the export still imports back as the samples it was made from.
    back = load_dataset(import_lerobot(lr, tmp_path / "again", progress=False))
    assert len(back) == len(original)


def test_current_states_where_the_pose_is_and_is_not_known():
    t = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)
    t[2] = t[1]  # an augmentation frame: the same target as the frame before, the pose mid-move
    states, known = current_states(t, ["action"] * 5, [0, 4, 6, 9, 12], SIM_START_STATE)
    np.testing.assert_allclose(states[0], SIM_START_STATE)
    np.testing.assert_array_equal(states[1], t[0])
    np.testing.assert_array_equal(states[2], states[1])  # the move's start stands in
    np.testing.assert_array_equal(states[3], t[2])
    assert known.tolist() == [True, True, False, True, True]
    # No known start (or a first frame after step 0): its own target stands in, flagged unknown.
    states, known = current_states(t[:2], ["action"] * 2, [3, 5], SIM_START_STATE)
    np.testing.assert_array_equal(states[0], t[0])
    assert known.tolist() == [False, True]
    states, known = current_states(t[:2], ["action"] * 2, [0, 5], None)
    assert known.tolist() == [False, True]


def test_the_start_state_is_the_simulators_home_pose_and_is_checked():
    from rosa.sim.robot import HOME_POSE

    np.testing.assert_array_equal(np.asarray(SIM_START_STATE), HOME_POSE)
    with pytest.raises(ValueError, match="start_state"):
        ExportConfig(start_state=(0.0, 1.0))


def test_cli_export_start_state(tmp_path):
    from typer.testing import CliRunner

    from rosa.cli import app

    write_dataset(_rosa_samples(), tmp_path / "ours")
    runner = CliRunner()
    args = ["data", "export-lerobot", str(tmp_path / "ours"), "--fps", "5"]
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "lr"), "--start-state", "unknown"])
    assert r.exit_code == 0, r.output
    table = pq.read_table(tmp_path / "lr/data/chunk-000/file-000.parquet").to_pandas()
    firsts = table[(table["frame_index"] == 0) & (table["task_index"] == 0)]
    assert len(firsts) == 2 and not firsts[STATE_KNOWN_FEATURE].any()  # the action episodes' step-0 frames
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "lr2"), "--start-state", "0.4,0,0.3,0,0,0,1"])
    assert r.exit_code == 0, r.output
    table = pq.read_table(tmp_path / "lr2/data/chunk-000/file-000.parquet").to_pandas()
    first = table[(table["frame_index"] == 0) & (table["task_index"] == 0)].iloc[0]
    np.testing.assert_allclose(first[STATE_FEATURE], [0.4, 0, 0.3, 0, 0, 0, 1], rtol=1e-6)
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "lr3"), "--start-state", "up"])
    assert r.exit_code == 2 and "--start-state" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "lr4"), "--start-state", "1,2"])
    assert r.exit_code == 2 and "start_state" in r.output


# --------------------------------------------------------------------------- joint-space data, forward kinematics
# A planar arm on a lift: slide `lift` along z, then hinges `shoulder` and `elbow` about z with links of 0.3 m and
# 0.2 m; the tool frame sits at the end of the forearm. Its pose has a closed form (see _planar_fk).
PLANAR_MJCF = """<mujoco model="planar">
  <worldbody>
    <body name="base">
      <joint name="lift" type="slide" axis="0 0 1"/>
      <geom type="box" size=".02 .02 .02"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.01"/>
        <body name="fore" pos="0.3 0 0">
          <joint name="elbow" type="hinge" axis="0 0 1"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.01"/>
          <site name="tool" pos="0.2 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
_INERTIAL = '<inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
# The same arm as a URDF; its tool is a link on a fixed joint (as in most URDFs), addressed as a body.
PLANAR_URDF = f"""<?xml version="1.0"?>
<robot name="planar">
  <link name="world_base"/>
  <link name="base">{_INERTIAL}</link>
  <link name="upper">{_INERTIAL}</link>
  <link name="fore">{_INERTIAL}</link>
  <link name="tool"/>
  <joint name="lift" type="prismatic"><parent link="world_base"/><child link="base"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3.14" upper="3.14" effort="1" velocity="1"/></joint>
  <joint name="tool_mount" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
</robot>
"""
GRIP_OPEN, GRIP_CLOSED = 0.04, 0.005  # raw finger readings


def _planar_fk(q: np.ndarray) -> np.ndarray:
    """Closed-form tool pose ``(T, 6)`` of the planar arm for joint values ``[lift, shoulder, elbow]``."""
    d, a, b = q[:, 0], q[:, 1], q[:, 2]
    x = 0.3 * np.cos(a) + 0.2 * np.cos(a + b)
    y = 0.3 * np.sin(a) + 0.2 * np.sin(a + b)
    yaw = (a + b + np.pi) % (2 * np.pi) - np.pi
    zero = np.zeros_like(d)
    return np.stack([x, y, 0.1 + d, zero, zero, yaw], 1)


def _joint_trajectory(offset: float) -> np.ndarray:
    """A pick in joint space: rest, move, stop, close, move, stop. Rows ``[lift, shoulder, elbow, gripper]``."""
    w0, w1, w2 = np.array([0.0, 0.2, 0.5]), np.array([-0.05, 0.6, 0.9]), np.array([0.02, -0.3, 1.2])
    w0, w1, w2 = w0 + [0, offset, 0], w1 + [0, offset, 0], w2 + [0, offset, 0]
    q = np.concatenate(
        [np.repeat(w0[None], 3, 0), np.linspace(w0, w1, 8)[1:], np.repeat(w1[None], 5, 0)]
        + [np.linspace(w1, w2, 8)[1:], np.repeat(w2[None], 4, 0)]
    )
    grip = np.full(len(q), GRIP_OPEN)
    grip[3 + 7 + 2 :] = GRIP_CLOSED  # closes while stopped at w1
    return np.concatenate([q, grip[:, None]], 1).astype(np.float32)


def _write_joint_lerobot(tmp_path: Path) -> tuple[Path, list[np.ndarray]]:
    states = [_joint_trajectory(0.0), _joint_trajectory(0.3)]
    _write_v3(tmp_path / "so", states, robot_type="planar")
    (tmp_path / "arm.xml").write_text(PLANAR_MJCF)
    (tmp_path / "arm.urdf").write_text(PLANAR_URDF)
    return tmp_path / "so", states


def _kin(tmp_path: Path, **kw) -> LeRobotMapping:
    k = {"robot_model": str(tmp_path / "arm.xml"), "ee_site": "tool", **kw}
    return LeRobotMapping(
        kinematics=KinematicsMapping(**k),
        gripper_index=3,
        gripper_range=(GRIP_OPEN, GRIP_CLOSED),
        task="pick",
    )


def _check_fk_samples(ds_dir: Path, states: list[np.ndarray]) -> None:
    """Every imported target is the closed-form pose of one of its episode's frames, with the right gripper."""
    ds = load_dataset(ds_dir)
    samples = [sample_from_row(ds[i]) for i in range(len(ds))]
    assert len(samples) == 4  # per episode: to the grasp and close, then the lift (as for the WidowX data)
    for s in samples:
        q = states[s.episode].astype(np.float64)
        truth = _planar_fk(q[:, :3])
        err = np.abs(truth - s.target[:6]).max(1)
        assert err.min() < 1e-5, (s.episode, s.step, err.min())
        at_pose = q[err < 1e-5, 3]  # the arm rests at a keyframe, where the gripper may change
        assert s.target[6] in (at_pose > (GRIP_OPEN + GRIP_CLOSED) / 2).astype(np.float32)
    assert {float(s.target[6]) for s in samples} == {0.0}  # folded: both moves end closed


def test_joint_space_import_by_forward_kinematics(tmp_path):
    from rosa.data.lerobot import LeRobotEpisode, mapped_poses

    root, states = _write_joint_lerobot(tmp_path)
    # every frame: the mapped pose is the closed form
    for mapping in (
        _kin(tmp_path),
        _kin(tmp_path, ee_site=None, ee_body="tool", robot_model=str(tmp_path / "arm.urdf")),
    ):
        for e, q in enumerate(states):
            poses = mapped_poses(LeRobotEpisode(e, "", {"observation.state": q}, {}), mapping)
            np.testing.assert_allclose(poses[:, :6], _planar_fk(q[:, :3].astype(np.float64)), atol=1e-5)
            np.testing.assert_array_equal(poses[:, 6], (q[:, 3] > 0.02).astype(np.float32))
    out = import_lerobot(root, tmp_path / "ds", _kin(tmp_path), progress=False)
    _check_fk_samples(out, states)
    meta = read_meta(out)["source"]
    assert meta["robot_model"]["joints"] == ["lift", "shoulder", "elbow"]
    assert meta["mapping"]["kinematics"]["ee_site"] == "tool"


def test_joint_space_options_reorder_units_and_orientation(tmp_path):
    from rosa.data.lerobot import LeRobotEpisode, mapped_poses

    _write_joint_lerobot(tmp_path)
    q = _joint_trajectory(0.1).astype(np.float64)
    truth = _planar_fk(q[:, :3])
    # columns [gripper, elbow (deg), shoulder (deg), lift]: named joints, explicit gripper index, degrees
    cols = np.stack([q[:, 3], np.degrees(q[:, 2]), np.degrees(q[:, 1]), q[:, 0]], 1)
    mapping = dataclasses.replace(
        _kin(tmp_path, joints=("elbow", "shoulder", "lift"), joint_units="deg"), gripper_index=0
    )
    poses = mapped_poses(LeRobotEpisode(0, "", {"observation.state": cols}, {}), mapping)
    np.testing.assert_allclose(poses[:, :6], truth, atol=1e-5)
    # the raw tool frame relative to a home orientation, as for the WidowX's ee frame
    home = (0.0, np.pi / 2, 0.0)
    ee = dataclasses.replace(_kin(tmp_path), orientation="ee", home_rpy=home)
    poses = mapped_poses(LeRobotEpisode(0, "", {"observation.state": q}, {}), ee)
    for p, t in zip(poses, truth, strict=True):
        want = mat_to_euler(euler_to_mat(t[3:6]) @ euler_to_mat(home).T)
        np.testing.assert_allclose(euler_to_mat(p[3:6]), euler_to_mat(want), atol=1e-5)


def test_joint_space_errors_name_the_thing(tmp_path):
    root, _ = _write_joint_lerobot(tmp_path)
    cases = [
        (
            dict(robot_model=str(tmp_path / "none.xml")),
            r"robot model .*none.xml is missing; expected an MJCF",
        ),
        (dict(ee_site="hand"), r"no site named 'hand'; its sites: \['tool'\]"),
        (dict(ee_site=None, ee_body="hand"), r"no body named 'hand'; its bodies: \['world', 'base', 'upper'"),
        (
            dict(joints=("lift", "wrist", "elbow")),
            r"no joint named 'wrist'; its joints: \['lift', 'shoulder'",
        ),
        (dict(joints=("shoulder", "elbow")), r"joint count mismatch: .*\(3\) against 2 model joints"),
        (dict(joint_indices=(0, 1, 7)), r"joint_indices \[7\] are outside the joint column's 4 values"),
    ]
    for kw, match in cases:
        with pytest.raises(LeRobotFormatError, match=match):
            import_lerobot(root, tmp_path / "ds", _kin(tmp_path, **kw), progress=False)
        assert not (tmp_path / "ds").exists()
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(LeRobotFormatError, match="bad.xml: MuJoCo cannot load it"):
        import_lerobot(
            root, tmp_path / "ds", _kin(tmp_path, robot_model=str(tmp_path / "bad.xml")), progress=False
        )
    with pytest.raises(LeRobotFormatError, match="gripper_index 9 exceeds the width 4"):
        import_lerobot(
            root, tmp_path / "ds", dataclasses.replace(_kin(tmp_path), gripper_index=9), progress=False
        )
    with pytest.raises(ValueError, match="exactly one of ee_site and ee_body"):
        KinematicsMapping(robot_model="arm.xml", ee_site="tool", ee_body="fore")
    with pytest.raises(ValueError, match="joint_units: expected 'rad' or 'deg'"):
        KinematicsMapping(robot_model="arm.xml", ee_site="tool", joint_units="grad")
    with pytest.raises(ValueError, match="gripper_index: required with kinematics"):
        LeRobotMapping(kinematics=KinematicsMapping(robot_model="arm.xml", ee_site="tool"))
    with pytest.raises(ValueError, match="gripper_range: open and closed are both"):
        LeRobotMapping(gripper_range=(1.0, 1.0))


def test_cli_joint_space_import(tmp_path):
    from typer.testing import CliRunner

    from rosa.cli import app

    root, states = _write_joint_lerobot(tmp_path)
    grip = ["--gripper-index", "3", "--gripper-range", "0.04,0.005"]
    urdf, mjcf = ["--robot-model", str(tmp_path / "arm.urdf")], ["--robot-model", str(tmp_path / "arm.xml")]

    def invoke(out: str, *args: str):
        return CliRunner().invoke(
            app, ["data", "import-lerobot", str(root), "--out", str(tmp_path / out), *args]
        )

    r = invoke("ds", *grip, *urdf, "--ee-body", "tool", "--joints", "lift,shoulder,elbow")
    assert r.exit_code == 0, r.output
    assert "{'action': 4}" in r.output
    _check_fk_samples(tmp_path / "ds", states)
    for args, message in [
        ([*grip, "--ee-site", "tool"], "--ee-site: only with --robot-model"),
        ([*grip, *mjcf, "--ee-site", "hand"], "no site named 'hand'"),
        ([*mjcf, "--ee-site", "tool"], "--gripper-index: required with --robot-model"),
        ([*grip, *mjcf], "--ee-site/--ee-body: expected exactly one with --robot-model"),
        (
            [*grip, *mjcf, "--ee-site", "tool", "--joint-units", "grad"],
            "joint_units: expected 'rad' or 'deg'",
        ),
        ([*grip, "--robot-model", str(tmp_path / "none.urdf"), "--ee-body", "tool"], "none.urdf is missing"),
        (["--gripper-range", "0.04"], "--gripper-range: expected 2 comma-separated numbers"),
    ]:
        r = invoke("x", *args)
        assert r.exit_code == 2 and message in r.output, (args, r.output)
    assert not (tmp_path / "x").exists()
