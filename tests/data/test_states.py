"""State collection in the simulator: two tasks, worker independence, kill + resume, labels, bad input."""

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
from rosa.data.episodes import collect_demos
from rosa.data.states import StateCollectionConfig, collect_states, next_state_sample
from rosa.data.store import load_dataset, read_meta, target_array
from rosa.data.workspace import SafetyChecker, WorkspaceConfig
from tests.data.helpers import COLLECT_SIZE, COLLECT_TASKS, demos_cfg, states_cfg


def _same_table(a: Path, b: Path) -> None:
    da, db = load_dataset(a), load_dataset(b)
    assert len(da) == len(db)
    assert da.data.table.equals(db.data.table)


@pytest.mark.slow
def test_collect_states_kill_resume_and_workers(tmp_path) -> None:
    """States for two tasks; then the same collection run as a CLI subprocess with 2 workers, killed (SIGKILL, whole
    process group) after its first finished shard and resumed with 1 worker, equals the uninterrupted run."""
    ref = collect_states(states_cfg(tmp_path / "ref"), progress=False)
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
        ",".join(COLLECT_TASKS),
        "--num-scenes",
        "4",
        "--samples-per-scene",
        "3",
        "--seed",
        "5",
        "--out",
        str(out),
        "--image-size",
        str(COLLECT_SIZE),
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


def test_bad_state_inputs(tmp_path) -> None:
    with pytest.raises(KeyError, match="unknown task"):
        collect_states(states_cfg(tmp_path / "x", tasks=("no_such_task",)))
    with pytest.raises(ValueError, match="on_push"):
        collect_states(states_cfg(tmp_path / "x", on_push="ignore"))
    with pytest.raises(ValueError, match="scenes must be one of"):
        collect_states(states_cfg(tmp_path / "x", scenes="kitchen"))
    assert not (tmp_path / "x").exists()


def test_a_workspace_without_the_scenes_task_is_refused(tmp_path) -> None:
    demos = collect_demos(demos_cfg(tmp_path / "d", tasks=("pick_place",)), progress=False)
    with pytest.raises(ValueError, match=r"holds no expert keyframes of task\(s\) \['open_drawer'\]"):
        collect_states(states_cfg(tmp_path / "s", workspace_from=str(demos)), progress=False)
    r = CliRunner().invoke(
        app,
        ["collect", "states", "--out", str(tmp_path / "s2"), "--workspace-from", str(tmp_path / "nothing")],
    )
    assert r.exit_code != 0 and "workspace_from" in r.output and "Traceback" not in r.output


def test_meta_world_demos_and_states_through_the_collect_pipeline(tmp_path) -> None:
    pytest.importorskip(
        "metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)"
    )
    demos = collect_demos(demos_cfg(tmp_path / "d", tasks=("mw_reach",), seed=0), progress=False)
    targets = target_array(load_dataset(demos))
    assert len(targets) >= 1 and np.all(targets[:, 3:6] == 0)
    states = collect_states(
        StateCollectionConfig(
            tasks=("mw_reach",),
            num_scenes=1,
            samples_per_scene=2,
            out=str(tmp_path / "s"),
            image_size=COLLECT_SIZE,
            workspace_from=str(demos),
        ),
        progress=False,
    )
    ds = load_dataset(states)
    labels = target_array(ds)
    assert len(ds) == 2 and set(ds["instruction"]) == {STATE_INSTRUCTION}
    assert np.all(labels[:, 3:6] == 0) and set(labels[:, 6].tolist()) <= {0.0, 1.0}
