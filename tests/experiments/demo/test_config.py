"""The demo's config: each benchmark's defaults, clear errors, and the command line that gives a config."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.experiments.demo import DemoConfig, demo_config, reproduce_command
from rosa.sim import metaworld
from tests.optional import needs_metaworld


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


def test_bad_demo_config_is_a_clear_error(tmp_path):
    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path / "x"), "--ratio", "0"])
    assert r.exit_code == 2 and "ratio" in r.output
    r = CliRunner().invoke(
        app, ["demo", "--out", str(tmp_path / "x"), "--augment-every", "20", "--augment-span", "1.5"]
    )
    assert r.exit_code == 2 and "--augment-span" in r.output


@needs_metaworld
def test_metaworld_defaults_are_its_kept_training_tasks_and_the_command_line_wins():
    cfg = demo_config("metaworld", out="o")
    kept = metaworld.tasks()
    assert cfg.tasks and all(t in kept and not kept[t].held_out for t in cfg.tasks)
    assert "mw_reach" in cfg.tasks and not set(cfg.tasks) & metaworld.EXCLUDED
    assert cfg.held_out_tasks == tuple(t for t, s in kept.items() if s.held_out)
    assert demo_config("metaworld", out="o", demos_per_task=3).demos_per_task == 3
    assert reproduce_command(cfg) == "rosa demo --benchmark metaworld --out o"
    assert reproduce_command(demo_config("metaworld", out="o", epochs=2)).endswith("--out o --epochs 2")
    # The tabletop keeps DemoConfig's own defaults, and its command line no --benchmark.
    assert demo_config(out="o") == DemoConfig(out="o") and DemoConfig(out="o").held_out_tasks == ()
    assert "--benchmark" not in reproduce_command(DemoConfig(out="o"))


@needs_metaworld
def test_held_out_tasks_are_meta_worlds_test_tasks_only_and_a_subset_is_reproduced(tmp_path):
    cfg = demo_config("metaworld", out="o", held_out_tasks=("mw_drawer_open",))
    assert cfg.held_out_tasks == ("mw_drawer_open",)
    assert reproduce_command(cfg) == "rosa demo --benchmark metaworld --out o --held-out-tasks mw_drawer_open"
    with pytest.raises(ValueError, match=r"\['mw_reach'\] are not held-out tasks of benchmark 'metaworld'"):
        demo_config("metaworld", out="o", held_out_tasks=("mw_reach",))
    with pytest.raises(ValueError, match="only Meta-World has held-out tasks"):
        DemoConfig(out="o", held_out_tasks=("mw_drawer_open",))
    out = str(tmp_path / "o")
    r = CliRunner().invoke(
        app, ["demo", "--out", out, "--benchmark", "metaworld", "--held-out-tasks", "nope"]
    )
    assert r.exit_code == 2 and "are not held-out tasks" in r.output and "Traceback" not in r.output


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
