"""`rosa demo` with a tiny budget runs end to end and writes a complete report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.experiments.demo import MIN_SAMPLES_PER_SCENE, DemoConfig, reproduce_command, samples_per_scene_for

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


def test_reproduce_command_names_every_changed_option():
    cfg = DemoConfig(out="o", tasks=("pick_place",), epochs=3, ratio=0.5)
    cmd = reproduce_command(cfg)
    assert "--tasks pick_place" in cmd and "--epochs 3" in cmd and "--ratio 0.5" in cmd and "--out o" in cmd
    assert "--preset" not in cmd and "vision" not in cmd
    tower = reproduce_command(DemoConfig(out="o", freeze_vision=not DemoConfig.freeze_vision))
    assert ("--freeze-vision" if not DemoConfig.freeze_vision else "--train-vision") in tower.split()
    sequential = reproduce_command(DemoConfig(out="o", concurrent_arms=not DemoConfig.concurrent_arms))
    assert (
        "--concurrent-arms" if not DemoConfig.concurrent_arms else "--sequential-arms"
    ) in sequential.split()
    folded = reproduce_command(DemoConfig(out="o", fold_gripper=not DemoConfig.fold_gripper))
    assert ("--fold-gripper" if not DemoConfig.fold_gripper else "--no-fold-gripper") in folded.split()
    assert "True" not in folded and "False" not in folded  # boolean options are flags, not values
    aug = reproduce_command(DemoConfig(out="o", augment_every=20, augment_span=0.5))
    assert "--augment-every 20" in aug and "--augment-span 0.5" in aug
    assert "--vision-dropout 0.1" in reproduce_command(DemoConfig(out="o", vision_dropout=0.1))


def test_report_names_what_the_arms_started_from():
    from rosa.experiments.demo import _start

    assert _start("pretrained") == "the tiny pretrained VLM" and _start("random") == "random init"
    assert _start("runs/vlm/final") == "the checkpoint `runs/vlm/final`"  # not "random init"


def test_bad_demo_config_is_a_clear_error(tmp_path):
    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path / "x"), "--ratio", "0"])
    assert r.exit_code == 2 and "ratio" in r.output
    r = CliRunner().invoke(
        app, ["demo", "--out", str(tmp_path / "x"), "--augment-every", "20", "--augment-span", "1.5"]
    )
    assert r.exit_code == 2 and "--augment-span" in r.output


def test_noise_note_only_when_the_gap_is_inside_two_standard_errors():
    from rosa.experiments.demo import noise_note

    assert "within sampling noise" in noise_note(4.0, 5.3, 75)  # SE of the difference ~3.4 points
    assert "3.4 points" in noise_note(4.0, 5.3, 75)
    assert noise_note(10.0, 60.0, 75) == ""  # a real gap
    assert noise_note(0.0, 0.0, 75) == ""  # nothing to compare
    assert noise_note(5.0, 6.0, 0) == ""


def test_the_report_names_the_objective_each_run_resolved(tmp_path):
    from rosa.experiments.demo import _objective

    def said(**resolved) -> str:
        (tmp_path / "train_config.json").write_text(json.dumps({"resolved": resolved}))
        return _objective(tmp_path)

    assert "one-hot cross-entropy (the paper's objective)" in said(bin_sigma=0.0, token_noise=0.0)
    soft = said(bin_sigma=16.0, token_noise=8.0)
    assert "a Gaussian of 16 bins" in soft and "noise of 8 bins" in soft and "paper's objective" not in soft
    assert _objective(tmp_path / "missing") == ""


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


needs_metaworld = pytest.mark.skipif(
    not __import__("rosa.sim.metaworld", fromlist=["available"]).available(),
    reason="metaworld is not installed (make setup installs it with --no-deps)",
)

TINY_MW = ["--benchmark", "metaworld", "--tasks", "mw_reach", "--init", "random", *TINY_BUDGET]


@needs_metaworld
def test_tiny_metaworld_demo_trains_decodes_and_reports_held_out_tasks(tmp_path, monkeypatch):
    import numpy as np

    from rosa.core import ANGLE_DIMS
    from rosa.sim import metaworld

    # One held-out task of the three keeps the test short; the demo evaluates whatever unseen_tasks names.
    monkeypatch.setattr(DemoConfig, "unseen_tasks", property(lambda self: ("mw_drawer_open",)))
    out = tmp_path / "mw"
    r = CliRunner().invoke(app, ["demo", "--out", str(out), *TINY_MW])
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


@needs_metaworld
def test_metaworld_defaults_are_its_kept_training_tasks_and_the_command_line_wins():
    from rosa.experiments.demo import demo_config
    from rosa.sim import metaworld

    cfg = demo_config("metaworld", out="o")
    kept = metaworld.tasks()
    assert cfg.tasks and all(t in kept and not kept[t].held_out for t in cfg.tasks)
    assert "mw_reach" in cfg.tasks and not set(cfg.tasks) & metaworld.EXCLUDED
    assert cfg.unseen_tasks == tuple(t for t, s in kept.items() if s.held_out)
    assert demo_config("metaworld", out="o", demos_per_task=3).demos_per_task == 3
    assert reproduce_command(cfg) == "rosa demo --benchmark metaworld --out o"
    assert reproduce_command(demo_config("metaworld", out="o", epochs=2)).endswith("--out o --epochs 2")
    # The tabletop keeps DemoConfig's own defaults, and its command line no --benchmark.
    assert demo_config(out="o") == DemoConfig(out="o") and DemoConfig(out="o").unseen_tasks == ()
    assert "--benchmark" not in reproduce_command(DemoConfig(out="o"))


@needs_metaworld
def test_a_task_of_the_other_benchmark_is_a_clear_error():
    with pytest.raises(ValueError, match="not training tasks of benchmark 'metaworld'"):
        DemoConfig(out="o", benchmark="metaworld", tasks=("pick_place",))
    with pytest.raises(ValueError, match="mw_drawer_open"):  # held out: never trained on
        DemoConfig(out="o", benchmark="metaworld", tasks=("mw_drawer_open",))
    with pytest.raises(ValueError, match="--benchmark metaworld"):
        DemoConfig(out="o", tasks=("mw_reach",))
    with pytest.raises(ValueError, match="DemoConfig.benchmark: expected one of"):
        DemoConfig(out="o", benchmark="libero")
