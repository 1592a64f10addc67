"""`rosa demo` with a tiny budget runs end to end and writes a complete report; its state pool covers the ratio."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.experiments.demo import DemoConfig
from rosa.experiments.harness.study import MIN_SAMPLES_PER_SCENE, samples_per_scene_for
from tests.optional import needs_metaworld

# The smallest budget of every stage; each benchmark's tiny demo adds its tasks and start.
TINY_BUDGET = [
    "--demos-per-task",
    "2",
    "--epochs",
    "1",
    "--state-scenes",
    "2",
    "--eval-episodes",
    "1",
    "--eval-repeats",
    "1",
    "--workers",
    "1",
    "--no-progress",
]
TINY = [
    "--tasks",
    "pick_place",
    *TINY_BUDGET,
    "--pretrain-scenes",
    "4",
    "--pretrain-epochs",
    "1",
    "--pretrain-tower-steps",
    "20",
]


def test_tiny_demo_writes_complete_report_and_reuses_stages(tmp_path):
    out = tmp_path / "demo"
    r = CliRunner().invoke(app, ["demo", "--out", str(out), *TINY])
    assert r.exit_code == 0, r.output
    md = (out / "report.md").read_text()
    for needle in (
        "| baseline |",
        "| ROSA |",
        "success.png",
        "curves_baseline.png",
        "rollouts/rosa_pick_place.gif",
        "action pos err (cm)",
        f"soft bin targets (a Gaussian of {DemoConfig.bin_sigma:g} bins",
        f"noise of {DemoConfig.token_noise:g} bins",
    ):
        assert needle in md
    for f in (
        "report.html",
        "success.png",
        "curves_rosa.png",
        "rollouts/baseline_pick_place.gif",
        "demo.json",
    ):
        assert (out / f).stat().st_size > 0
    record = json.loads((out / "demo.json").read_text())
    assert set(record["results"]) == {"baseline", "rosa"}
    # samples_per_scene left to the demo: resolved from the demos (2 of them need few states), recorded; the
    # report's command stays the one asked for.
    assert record["config"]["samples_per_scene"] == MIN_SAMPLES_PER_SCENE
    assert "--samples-per-scene" not in md.split("## Reproduce")[-1]
    assert 0.0 <= record["results"]["rosa"]["average"]["success_rate_mean"] <= 100.0
    # Both arms are trained from the same pretrained VLM with the same seed; only ROSA sees states.
    cfgs = {
        k: json.loads((Path(v) / "train_config.json").read_text())["config"]
        for k, v in record["runs"].items()
    }
    assert (
        cfgs["baseline"]["init"] == cfgs["rosa"]["init"] and cfgs["baseline"]["seed"] == cfgs["rosa"]["seed"]
    )
    assert cfgs["baseline"]["states"] == [] and cfgs["rosa"]["states"] and cfgs["rosa"]["ratio"] == 0.25
    # One set of bounds per comparison: both arms tokenize with the demos' range, whatever states ROSA adds,
    # and ROSA's states were drawn in the feasible workspace, so they lie inside it.
    bounds = {k: json.loads((Path(v) / "data.json").read_text())["bounds"] for k, v in record["runs"].items()}
    assert (
        bounds["baseline"]["low"] == bounds["rosa"]["low"]
        and bounds["baseline"]["high"] == bounds["rosa"]["high"]
    )
    assert cfgs["rosa"]["bounds"] == cfgs["baseline"]["bounds"] == "actions"
    states_meta = json.loads((Path(record["data"]["states"]) / "meta.json").read_text())
    assert states_meta["collection"]["workspace"]["from"] == record["data"]["demos"]
    _assert_inside(Path(record["data"]["states"]), bounds["rosa"])
    # A second run reuses every finished stage: no checkpoint or evaluation record is rewritten.
    stamps = {
        p: p.stat().st_mtime_ns for p in out.rglob("*") if p.name in ("model.safetensors", "episodes.jsonl")
    }
    assert len(stamps) >= 5  # pretrain + 2 runs' final + 2 evaluations
    # Only final/ is kept (no --keep-checkpoints), and a finished run holds no resume state.
    assert not list(out.glob("work/runs/*/checkpoint-epoch-*")) and not list(out.glob("work/runs/*/resume"))
    r2 = CliRunner().invoke(app, ["demo", "--out", str(out), *TINY])
    assert r2.exit_code == 0, r2.output
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert json.loads((out / "demo.json").read_text())["results"] == record["results"]


def _assert_inside(dataset: Path, bounds: dict) -> None:
    import numpy as np

    from rosa.core import Bounds
    from rosa.data.store import load_dataset

    b = Bounds.from_dict(bounds)
    t = b.unwrap(np.asarray(load_dataset(dataset).select_columns(["target"])[:]["target"], dtype=np.float64))
    assert np.all(t >= b.low_array - 1e-6) and np.all(t <= b.high_array + 1e-6)


def test_state_pool_is_sized_to_cover_the_ratio_of_the_demos():
    # The default tasks' ~1100 training actions need 275 states at 1:4: 45 training scenes x 8 hold 360.
    assert samples_per_scene_for(1100, 0.25, 50, 0.1) == MIN_SAMPLES_PER_SCENE
    # two_in_container's long demos (1957 training actions, measured) need 489: 45 x 11 = 495.
    assert samples_per_scene_for(1957, 0.25, 50, 0.1) == 11
    for n, ratio, scenes, vf in [(1957, 0.25, 50, 0.1), (5000, 1.0, 7, 0.2), (300, 0.5, 3, 0.0)]:
        k = samples_per_scene_for(n, ratio, scenes, vf)
        n_val = min(max(round(vf * scenes), 1), scenes - 1) if vf > 0 else 0
        need = round(ratio * n)
        assert (scenes - n_val) * k >= need > (scenes - n_val) * (k - 1)  # enough, and the fewest that are
    with pytest.raises(ValueError, match="samples_per_scene"):
        DemoConfig(out="o", samples_per_scene=0)
    with pytest.raises(ValueError, match="state_scenes"):
        DemoConfig(out="o", state_scenes=0)


TINY_MW = ["--benchmark", "metaworld", "--tasks", "mw_reach", "--init", "random", *TINY_BUDGET]


@pytest.mark.slow
@needs_metaworld
def test_tiny_metaworld_demo_trains_decodes_and_reports_held_out_tasks(tmp_path):
    import numpy as np

    from rosa.core import ANGLE_DIMS
    from rosa.sim import metaworld

    out = tmp_path / "mw"
    # One held-out task of the three keeps the test short.
    r = CliRunner().invoke(app, ["demo", "--out", str(out), *TINY_MW, "--held-out-tasks", "mw_drawer_open"])
    assert r.exit_code == 0, r.output
    md = (out / "report.md").read_text()
    for needle in ("on Meta-World", "| mw_reach |", "Success rate on held-out tasks", "| mw_drawer_open |"):
        assert needle in md
    assert (out / "success_unseen.png").stat().st_size > 0
    assert md.split("## Reproduce")[-1].count("rosa demo --benchmark metaworld --out") == 1
    record = json.loads((out / "demo.json").read_text())
    assert record["config"]["benchmark"] == "metaworld"
    assert set(record["results_unseen"]) == {"baseline", "rosa"}
    # Meta-World's angles are constant 0: the bins span only the feasible margin around it, and every decoded
    # action the policies took was accepted as a move (none refused as a rotation).
    for run in record["runs"].values():
        b = json.loads((Path(run) / "data.json").read_text())["bounds"]
        low, high = np.asarray(b["low"])[list(ANGLE_DIMS)], np.asarray(b["high"])[list(ANGLE_DIMS)]
        assert np.all(high > low) and np.all(np.maximum(-low, high) <= metaworld.ANGLE_TOLERANCE)
    for res in (*record["results"].values(), *record["results_unseen"].values()):
        assert sum(res["failure_reasons"].values()) <= 1 and "unreachable" not in res["failure_reasons"]
