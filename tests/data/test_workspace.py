"""The feasible action space: the workspace box's checks, and each task's workspace around its expert keyframes."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.core import FEASIBLE_MARGIN
from rosa.data.episodes import collect_demos
from rosa.data.states import collect_states
from rosa.data.store import load_dataset, read_meta, target_array
from rosa.data.workspace import WorkspaceConfig, feasible_workspaces
from tests.data.helpers import COLLECT_TASKS, demos_cfg, states_cfg


def test_an_empty_workspace_is_refused_before_collecting(tmp_path) -> None:
    with pytest.raises(ValueError, match="workspace box is empty along z"):
        collect_states(
            states_cfg(tmp_path / "x", workspace=WorkspaceConfig(low=(0.3, -0.2, 0.3), high=(0.6, 0.2, 0.2)))
        )
    assert not (tmp_path / "x").exists()


def test_states_drawn_in_each_tasks_feasible_workspace(tmp_path) -> None:
    demos = collect_demos(demos_cfg(tmp_path / "d", episodes_per_task=2), progress=False)
    per_task, overall = feasible_workspaces(demos)
    assert set(per_task) == set(COLLECT_TASKS)
    # open_drawer's experts pull with the gripper pitched forward; pick_place's hold it level: two workspaces.
    assert per_task["open_drawer"].pitch[0] > per_task["pick_place"].pitch[1]
    out = collect_states(states_cfg(tmp_path / "s", workspace_from=str(demos)), progress=False)
    meta = read_meta(out)
    ws = meta["collection"]["workspace"]
    assert ws["from"] == str(demos) and ws["margin"] == list(FEASIBLE_MARGIN)
    ds = load_dataset(out)
    t, scenes = target_array(ds), [s.split("/")[0] for s in ds["scene"]]
    assert len(t) == 12
    for task in COLLECT_TASKS:
        w, rows = per_task[task], t[[s == task for s in scenes]]
        assert ws["scenes"][task]["roll"] == list(w.roll)
        # Read-back states: the settled arm sits within a few mm / mrad of a target drawn inside the box and arcs.
        assert np.all(rows[:, :3] >= np.asarray(w.low) - 0.005) and np.all(
            rows[:, :3] <= np.asarray(w.high) + 0.005
        )
        for d, (lo, hi) in ((3, w.roll), (4, w.pitch)):
            assert np.all(rows[:, d] >= lo - 0.01) and np.all(rows[:, d] <= hi + 0.01), (task, d, rows[:, d])
    # The plan names where the workspace came from, so a wide collection is another dataset.
    assert states_cfg(tmp_path / "s", workspace_from=str(demos)).plan() != states_cfg(tmp_path / "s").plan()
    assert "workspace_from" not in states_cfg(tmp_path / "s").plan()


def test_the_workspace_around_keyframes_holds_them_widened_by_the_margin() -> None:
    targets = np.array([[0.4, -0.1, 0.1, 0.0, 0.2, 0.5, 1.0], [0.5, 0.1, 0.2, 0.1, 0.3, 0.7, 0.0]])
    ws = WorkspaceConfig.around(targets, margin=(0.01, 0.05))
    ws.check()
    np.testing.assert_allclose(ws.low, [0.39, -0.11, 0.09], atol=1e-6)
    np.testing.assert_allclose(ws.high, [0.51, 0.11, 0.21], atol=1e-6)
    np.testing.assert_allclose(
        [ws.roll, ws.pitch, ws.yaw], [(-0.05, 0.15), (0.15, 0.35), (0.45, 0.75)], atol=1e-6
    )
    drawn = np.stack([ws.sample(np.random.default_rng(i)) for i in range(50)])
    assert np.all(drawn[:, :3] >= ws.low) and np.all(drawn[:, :3] <= ws.high)
    assert set(drawn[:, 6].tolist()) == {0.0, 1.0}


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"roll": (0.2, -0.2)}, "workspace roll range is empty"),
        ({"yaw": (-4.0, 4.0)}, "workspace yaw range spans more than a full turn"),
        ({"p_open": 1.5}, r"workspace p_open must be in \[0, 1\]"),
    ],
)
def test_a_bad_workspace_names_what_is_wrong(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        WorkspaceConfig(**kw).check()
