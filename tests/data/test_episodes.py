"""Demo collection in the simulator: two tasks' expert demos, augmentation frames, the plan, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.core import STATE_INSTRUCTION
from rosa.data.episodes import DemoCollectionConfig, collect_demos, sample_frames
from rosa.data.store import load_dataset, read_meta, target_array
from tests.data.helpers import COLLECT_SIZE, COLLECT_TASKS, demos_cfg


def test_collect_demos_two_tasks(tmp_path) -> None:
    cfg = demos_cfg(tmp_path / "demos")
    out = collect_demos(cfg, progress=False)
    ds, meta = load_dataset(out), read_meta(out)
    col = meta["collection"]
    assert col["episodes_kept"] == 2 and col["slots_without_success"] == 0
    assert col["episodes_dropped"] == sum(len(e["failed_seeds"]) for e in col["episodes"])
    assert meta["counts"]["by_kind"] == {"action": len(ds)}
    assert set(meta["counts"]["by_task"]) == set(COLLECT_TASKS)
    for ep in col["episodes"]:
        keys = ep["keyframes"]
        assert keys == sorted(keys) and keys[0] == 0 and keys[-1] == ep["frames"] - 1
        assert meta["counts"]["by_task"][ep["task"]] == len(sample_frames(keys))
    rows = ds.remove_columns(["image"])[:]
    for task in COLLECT_TASKS:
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
    camera = meta["camera"]
    assert camera["image_size"] == COLLECT_SIZE and np.asarray(camera["matrix"]).shape == (3, 4)
    assert ds[0]["image"].size == (COLLECT_SIZE, COLLECT_SIZE)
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
            DemoCollectionConfig(tasks=COLLECT_TASKS, augment_every=5, augment_span=0.0, out="x"),
            progress=False,
        )


def test_a_full_span_keeps_the_collection_key_of_earlier_datasets() -> None:
    base = DemoCollectionConfig(tasks=COLLECT_TASKS, augment_every=10)
    assert "augment_span" not in base.plan()  # datasets collected before the field existed keep their key
    assert (
        DemoCollectionConfig(tasks=COLLECT_TASKS, augment_every=10, augment_span=0.5).plan()["augment_span"]
        == 0.5
    )


def test_bad_demo_inputs(tmp_path) -> None:
    with pytest.raises(KeyError, match="unknown task"):
        collect_demos(DemoCollectionConfig(tasks=("no_such_task",), out=str(tmp_path / "x")))
    result = CliRunner().invoke(app, ["collect", "demos", "--tasks", "nope", "--out", str(tmp_path / "y")])
    assert result.exit_code == 2 and "unknown task" in result.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_a_changed_expert_changes_the_demo_plan(monkeypatch) -> None:
    """Cached demo sets are keyed by the plan (rosa.experiments.harness.runner) and collections resume only into the same
    plan, so demos recorded by an earlier expert are never reused or extended by a changed one."""
    import rosa.sim.tasks.base as base
    from rosa.experiments.harness.runner import config_hash

    cfg = DemoCollectionConfig(tasks=("pick_place",), episodes_per_task=2, out="x")
    now = cfg.plan()
    assert now["expert_version"] == base.EXPERT_VERSION
    monkeypatch.setattr(base, "EXPERT_VERSION", base.EXPERT_VERSION + 1)
    assert config_hash(cfg.plan()) != config_hash(now)
