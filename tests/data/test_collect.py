"""Collection in the simulator: demos and states for two tasks, worker independence, kill + resume, labels."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.core import STATE_INSTRUCTION
from rosa.data.episodes import (
    DemoCollectionConfig,
    collect_demos,
    fold_gripper_keyframes,
    sample_frames,
    settle_gripper_keyframes,
)
from rosa.data.states import (
    SafetyChecker,
    StateCollectionConfig,
    WorkspaceConfig,
    collect_states,
    next_state_sample,
)
from rosa.data.store import load_dataset, read_meta, target_array

TASKS = ("pick_place", "open_drawer")
SIZE = 96


def _states_cfg(out: Path, **kw) -> StateCollectionConfig:
    base = dict(tasks=TASKS, num_scenes=4, samples_per_scene=3, seed=5, out=str(out), image_size=SIZE)
    return StateCollectionConfig(**{**base, **kw})


def _same_table(a: Path, b: Path) -> None:
    da, db = load_dataset(a), load_dataset(b)
    assert len(da) == len(db)
    assert da.data.table.equals(db.data.table)


def test_collect_demos_two_tasks(tmp_path) -> None:
    cfg = DemoCollectionConfig(
        tasks=TASKS, episodes_per_task=1, seed=3, out=str(tmp_path / "demos"), image_size=SIZE
    )
    out = collect_demos(cfg, progress=False)
    ds, meta = load_dataset(out), read_meta(out)
    col = meta["collection"]
    assert col["episodes_kept"] == 2 and col["slots_without_success"] == 0
    assert col["episodes_dropped"] == sum(len(e["failed_seeds"]) for e in col["episodes"])
    assert meta["counts"]["by_kind"] == {"action": len(ds)}
    assert set(meta["counts"]["by_task"]) == set(TASKS)
    for ep in col["episodes"]:
        keys = ep["keyframes"]
        assert keys == sorted(keys) and keys[0] == 0 and keys[-1] == ep["frames"] - 1
        assert meta["counts"]["by_task"][ep["task"]] == len(sample_frames(keys))
    rows = ds.remove_columns(["image"])[:]
    for task in TASKS:
        instr = {i for i, t in zip(rows["instruction"], rows["task"], strict=True) if t == task}
        assert len(instr) == 1 and instr != {STATE_INSTRUCTION}
    t = target_array(ds)
    assert set(np.unique(t[:, 6]).tolist()) == {0.0, 1.0}  # both tasks close and open the gripper
    # Consecutive samples of an episode have different targets (no "stay where you are" samples).
    assert all(
        np.abs(t[i] - t[i + 1]).max() > 1e-3
        for i in range(len(t) - 1)
        if rows["episode"][i] == rows["episode"][i + 1]
    )
    assert meta["camera"]["image_size"] == SIZE and np.asarray(meta["camera"]["matrix"]).shape == (3, 4)
    assert ds[0]["image"].size == (SIZE, SIZE)
    # After a gripper change the next observation is taken once the fingers have moved, not one control step
    # after the command (where it would look the same as the observation that asked for the change).
    steps, episodes = rows["step"], list(zip(rows["task"], rows["episode"], strict=True))
    changes = [  # sample i asks for the change; sample i + 1 is observed after it
        i
        for i in range(1, len(t) - 1)
        if episodes[i - 1] == episodes[i] == episodes[i + 1] and (t[i, 6] >= 0.5) != (t[i - 1, 6] >= 0.5)
    ]
    assert changes and all(steps[i + 1] - steps[i] > 3 for i in changes)
    assert all(
        np.abs(np.asarray(ds[i]["image"], float) - np.asarray(ds[i + 1]["image"], float)).mean() > 0.1
        for i in changes
    )


def test_settle_gripper_keyframes_moves_to_the_end_of_the_dwell() -> None:
    # A stop at frame 3, the gripper closes at frame 4 (command flips), the arm holds still to frame 7, then lifts.
    z = [0.3, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1001, 0.1002, 0.12, 0.15, 0.2, 0.2]
    g = [1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0]
    poses = np.zeros((len(z), 7))
    poses[:, 2], poses[:, 6] = z, g
    assert settle_gripper_keyframes(poses, [0, 3, 4, 10, 11]) == [0, 3, 7, 10, 11]
    # The dwell never reaches the next keyframe, and keyframes not after a change stay.
    assert settle_gripper_keyframes(poses, [0, 3, 4, 6, 11]) == [0, 3, 5, 6, 11]
    assert settle_gripper_keyframes(poses, [0, 2, 10, 11]) == [0, 2, 10, 11]


def test_fold_gripper_keyframes_makes_the_move_and_the_grip_one_action() -> None:
    # Home (0), above the item (3), down at it (6), closed there (8), lifted (11), carried (14), released (16).
    xyz = (
        [(0, 0, 0.5)] * 2
        + [(0.3, 0, 0.3)] * 3
        + [(0.3, 0, 0.1)] * 4
        + [(0.3, 0, 0.25)] * 3
        + [(0.5, 0.2, 0.25)] * 5
    )
    g = [1] * 7 + [0] * 9 + [1]
    poses = np.zeros((len(xyz), 7))
    poses[:, :3], poses[:, 6] = xyz, g
    poses[8, 2] += 0.002  # the fingers' grip shifts the arm a little, within the duplicate tolerance
    keys = [0, 3, 6, 8, 11, 14, 16]
    assert fold_gripper_keyframes(poses, keys) == [0, 3, 8, 11, 16]
    # The targets: from above the item, "down and closed"; from there, the lift; from the carry pose, the release.
    targets = [poses[b, [2, 6]] for _, b in sample_frames(fold_gripper_keyframes(poses, keys))]
    np.testing.assert_allclose(targets, [(0.3, 1), (0.102, 0), (0.25, 0), (0.25, 1)])
    # The first keyframe (the reset image) is never replaced, and a gripper change with a move is not folded.
    poses0 = poses.copy()
    poses0[1, 6] = 0
    assert fold_gripper_keyframes(poses0, [0, 1, 6]) == [0, 1, 6]
    moved = poses.copy()
    moved[8, 2] = 0.12
    assert fold_gripper_keyframes(moved, keys) == [0, 3, 6, 8, 11, 16]


def test_augmentation_frames_come_only_from_the_first_span_of_each_move() -> None:
    keys = [0, 60, 100]
    # PerAct's augmentation: every m-th frame up to the next keyframe, each paired with that keyframe.
    assert sample_frames(keys, 15) == [(0, 60), (15, 60), (30, 60), (45, 60), (60, 100), (75, 100), (90, 100)]
    # With a span of one half, nothing from the second half of a move (the arm nearly at its target).
    half = sample_frames(keys, 15, 0.5)
    assert half == [(0, 60), (15, 60), (30, 60), (60, 100), (75, 100)]
    assert all(o - a <= 0.5 * (b - a) for (o, b), a in zip(half, [0, 0, 0, 60, 60], strict=True))
    assert sample_frames(keys, 0, 0.5) == sample_frames(keys)  # no augmentation, no effect
    for bad in (0.0, -0.2, 1.5):
        with pytest.raises(ValueError, match="augment_span"):
            sample_frames(keys, 15, bad)
    with pytest.raises(ValueError, match="augment_span"):
        collect_demos(
            DemoCollectionConfig(tasks=TASKS, augment_every=5, augment_span=0.0, out="x"), progress=False
        )


def test_a_full_span_keeps_the_collection_key_of_earlier_datasets() -> None:
    base = DemoCollectionConfig(tasks=TASKS, augment_every=10)
    assert "augment_span" not in base.plan()  # datasets collected before the field existed keep their key
    assert DemoCollectionConfig(tasks=TASKS, augment_every=10, augment_span=0.5).plan()["augment_span"] == 0.5


@pytest.mark.slow
def test_collect_states_kill_resume_and_workers(tmp_path) -> None:
    """States for two tasks; then the same collection run as a CLI subprocess with 2 workers, killed (SIGKILL, whole
    process group) after its first finished shard and resumed with 1 worker, equals the uninterrupted run."""
    ref = collect_states(_states_cfg(tmp_path / "ref"), progress=False)
    ds, meta = load_dataset(ref), read_meta(ref)
    assert len(ds) == 12 and meta["counts"]["by_kind"] == {"state": 12}
    rows = ds.remove_columns(["image"])[:]
    assert set(rows["instruction"]) == {STATE_INSTRUCTION}
    assert Counter(s.split("/")[0] for s in rows["scene"]) == {"pick_place": 6, "open_drawer": 6}
    t = target_array(ds)
    ws = WorkspaceConfig()
    assert np.all(t[:, :3] >= np.array(ws.low) - 0.01) and np.all(t[:, :3] <= np.array(ws.high) + 0.01)
    assert set(np.unique(t[:, 6]).tolist()) <= {0.0, 1.0}
    assert meta["collection"]["totals"]["kept"] == 12

    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-c",
        "from rosa.cli import main; main()",
        "collect",
        "states",
        "--tasks",
        ",".join(TASKS),
        "--num-scenes",
        "4",
        "--samples-per-scene",
        "3",
        "--seed",
        "5",
        "--out",
        str(out),
        "--image-size",
        str(SIZE),
    ]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    shards = out / "shards"
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None and not list(shards.glob("unit-*/unit.json")):
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.fail(
            f"collection exited (rc={proc.returncode}) before it could be killed: {proc.stderr.read()[-1500:]}"
        )
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    assert not (out / "meta.json").exists()
    assert 1 <= len(list(shards.glob("unit-*/unit.json"))) < 4
    result = subprocess.run([*cmd, "--workers", "1"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    _same_table(ref, out)


def _on_gripper(u: float, v: float, left: np.ndarray, right: np.ndarray, hand: np.ndarray) -> bool:
    """Whether pixel point (u, v) lies on the rendered gripper: between the two fingers (inside the box around
    both finger masks) when both are visible, else within 3 px of the visible finger or the hand (link 7)."""
    if left.sum() >= 5 and right.sum() >= 5:
        rows, cols = np.nonzero(left | right)
        return bool(cols.min() - 2 <= u <= cols.max() + 3 and rows.min() - 2 <= v <= rows.max() + 3)
    rows, cols = np.nonzero(left | right | hand)
    return bool(np.sqrt((cols + 0.5 - u) ** 2 + (rows + 0.5 - v) ** 2).min() <= 3.0)


@pytest.mark.parametrize("motion", ["teleport", "move"])
def test_state_labels_lie_on_the_rendered_gripper(motion: str) -> None:
    import mujoco

    from rosa.sim import make_env

    env = make_env("pick_place", image_size=128)
    env.reset(seed=11)
    cfg = StateCollectionConfig(tasks=("pick_place",), out="unused", motion=motion)
    checker = SafetyChecker(env, cfg.clearance, cfg.path_step, cfg.visible_margin)
    checker.sync()
    model, data = env.sim.model, env.sim.data
    bid = {
        n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"panda0_{n}")
        for n in ("leftfinger", "rightfinger", "link7")
    }
    seg = mujoco.Renderer(model, 128, 128)
    seg.enable_segmentation_rendering()
    rng = np.random.default_rng(0)
    stats: Counter = Counter()
    checked = 0
    try:
        for _ in range(6):
            sample, image = next_state_sample(env, checker, rng, cfg, stats, reset_seed=11)
            assert sample is not None
            np.testing.assert_array_equal(
                image, env.render()
            )  # the stored image shows the scene as it is now
            seg.update_scene(data, camera="front")
            ids = seg.render()
            is_geom = ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            body = np.where(is_geom, model.geom_bodyid[np.clip(ids[..., 0], 0, None)], -1)
            left, right, hand = (body == bid[n] for n in ("leftfinger", "rightfinger", "link7"))
            if (left | right).sum() < 10:  # fingers hidden behind the arm in this view: nothing to compare
                continue
            u, v = env.project(sample.target[:3])[0]
            assert _on_gripper(u, v, left, right, hand), (
                f"state projects to ({u:.1f}, {v:.1f}), off the rendered fingers"
            )
            # The same check rejects a label 15 cm to the side, so it can catch wrong labels.
            u2, v2 = env.project(sample.target[:3] + np.array([0.0, 0.15, 0.0]))[0]
            assert not _on_gripper(u2, v2, left, right, hand)
            # Gripper label = measured finger opening.
            assert sample.target[6] == (1.0 if env.robot_state().finger_distance > 0.04 else 0.0)
            checked += 1
    finally:
        seg.close()
        env.close()
    assert checked >= 4


def test_bad_inputs(tmp_path) -> None:
    with pytest.raises(KeyError, match="unknown task"):
        collect_demos(DemoCollectionConfig(tasks=("no_such_task",), out=str(tmp_path / "x")))
    with pytest.raises(KeyError, match="unknown task"):
        collect_states(_states_cfg(tmp_path / "x", tasks=("no_such_task",)))
    with pytest.raises(ValueError, match="workspace box is empty along z"):
        collect_states(
            _states_cfg(tmp_path / "x", workspace=WorkspaceConfig(low=(0.3, -0.2, 0.3), high=(0.6, 0.2, 0.2)))
        )
    with pytest.raises(ValueError, match="on_push"):
        collect_states(_states_cfg(tmp_path / "x", on_push="ignore"))
    with pytest.raises(ValueError, match="scenes must be one of"):
        collect_states(_states_cfg(tmp_path / "x", scenes="kitchen"))
    result = CliRunner().invoke(app, ["collect", "demos", "--tasks", "nope", "--out", str(tmp_path / "y")])
    assert result.exit_code == 2 and "unknown task" in result.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_a_changed_expert_changes_the_demo_plan(monkeypatch) -> None:
    """Cached demo sets are keyed by the plan (rosa.experiments.harness.runner) and collections resume only into the same
    plan, so demos recorded by an earlier expert are never reused or extended by a changed one."""
    import rosa.sim.tasks.base as base
    from rosa.data.episodes import DemoCollectionConfig
    from rosa.experiments.harness.runner import config_hash

    cfg = DemoCollectionConfig(tasks=("pick_place",), episodes_per_task=2, out="x")
    now = cfg.plan()
    assert now["expert_version"] == base.EXPERT_VERSION
    monkeypatch.setattr(base, "EXPERT_VERSION", base.EXPERT_VERSION + 1)
    assert config_hash(cfg.plan()) != config_hash(now)


def test_states_drawn_in_each_tasks_feasible_workspace(tmp_path) -> None:
    from rosa.core import FEASIBLE_MARGIN
    from rosa.data.states import feasible_workspaces

    demos = collect_demos(
        DemoCollectionConfig(
            tasks=TASKS, episodes_per_task=2, seed=3, out=str(tmp_path / "d"), image_size=SIZE
        ),
        progress=False,
    )
    per_task, overall = feasible_workspaces(demos)
    assert set(per_task) == set(TASKS)
    # open_drawer's experts pull with the gripper pitched forward; pick_place's hold it level: two workspaces.
    assert per_task["open_drawer"].pitch[0] > per_task["pick_place"].pitch[1]
    out = collect_states(_states_cfg(tmp_path / "s", workspace_from=str(demos)), progress=False)
    meta = read_meta(out)
    ws = meta["collection"]["workspace"]
    assert ws["from"] == str(demos) and ws["margin"] == list(FEASIBLE_MARGIN)
    ds = load_dataset(out)
    t, scenes = target_array(ds), [s.split("/")[0] for s in ds["scene"]]
    assert len(t) == 12
    for task in TASKS:
        w, rows = per_task[task], t[[s == task for s in scenes]]
        assert ws["scenes"][task]["roll"] == list(w.roll)
        # Read-back states: the settled arm sits within a few mm / mrad of a target drawn inside the box and arcs.
        assert np.all(rows[:, :3] >= np.asarray(w.low) - 0.005) and np.all(
            rows[:, :3] <= np.asarray(w.high) + 0.005
        )
        for d, (lo, hi) in ((3, w.roll), (4, w.pitch)):
            assert np.all(rows[:, d] >= lo - 0.01) and np.all(rows[:, d] <= hi + 0.01), (task, d, rows[:, d])
    # The plan names where the workspace came from, so a wide collection is another dataset.
    assert _states_cfg(tmp_path / "s", workspace_from=str(demos)).plan() != _states_cfg(tmp_path / "s").plan()
    assert "workspace_from" not in _states_cfg(tmp_path / "s").plan()


def test_a_workspace_without_the_scenes_task_is_refused(tmp_path) -> None:
    demos = collect_demos(
        DemoCollectionConfig(
            tasks=("pick_place",), episodes_per_task=1, seed=3, out=str(tmp_path / "d"), image_size=SIZE
        ),
        progress=False,
    )
    with pytest.raises(ValueError, match=r"holds no expert keyframes of task\(s\) \['open_drawer'\]"):
        collect_states(_states_cfg(tmp_path / "s", workspace_from=str(demos)), progress=False)
    r = CliRunner().invoke(
        app,
        ["collect", "states", "--out", str(tmp_path / "s2"), "--workspace-from", str(tmp_path / "nothing")],
    )
    assert r.exit_code != 0 and "workspace_from" in r.output and "Traceback" not in r.output


def test_meta_world_demos_and_states_through_the_collect_pipeline(tmp_path) -> None:
    pytest.importorskip(
        "metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)"
    )
    demos = collect_demos(
        DemoCollectionConfig(
            tasks=("mw_reach",), episodes_per_task=1, out=str(tmp_path / "d"), image_size=SIZE
        ),
        progress=False,
    )
    targets = target_array(load_dataset(demos))
    assert len(targets) >= 1 and np.all(targets[:, 3:6] == 0)
    states = collect_states(
        StateCollectionConfig(
            tasks=("mw_reach",),
            num_scenes=1,
            samples_per_scene=2,
            out=str(tmp_path / "s"),
            image_size=SIZE,
            workspace_from=str(demos),
        ),
        progress=False,
    )
    ds = load_dataset(states)
    labels = target_array(ds)
    assert len(ds) == 2 and set(ds["instruction"]) == {STATE_INSTRUCTION}
    assert np.all(labels[:, 3:6] == 0) and set(labels[:, 6].tolist()) <= {0.0, 1.0}
