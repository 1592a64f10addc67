"""Training recipes (rosa.train.config.RECIPES): `rosa train --recipe demo` builds the very TrainConfig that each arm of
`rosa demo` trains with, and explicit flags override a recipe."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from rosa.cli import app
from rosa.experiments.demo import DemoConfig, arms
from rosa.experiments.harness.runner import PretrainSpec, Workspace
from rosa.experiments.harness.study import MIN_SAMPLES_PER_SCENE
from rosa.train.config import DEMO_RECIPE, PAPER_RECIPE, RECIPES, TrainConfig, TrainRecipe

# The only fields allowed to differ: where the run is written (the workspace names it when it trains).
DIFFERING = ("out",)


@pytest.fixture
def cli_config(monkeypatch, tmp_path):
    """``rosa train ARGS`` -> the TrainConfig it would train (nothing is trained)."""
    import rosa.train

    seen: list[TrainConfig] = []

    def capture(cfg: TrainConfig, overwrite: bool = False) -> Path:
        seen.append(cfg)
        return Path(cfg.out)

    monkeypatch.setattr(rosa.train, "train", capture)

    def run(*args: str) -> TrainConfig:
        r = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), *args])
        assert r.exit_code == 0, r.output
        return seen.pop()

    return run


def _demo_arm_configs(root: Path) -> dict[str, TrainConfig]:
    """The TrainConfig of each arm of the default `rosa demo` (as run_demo names them; nothing collected)."""
    cfg = DemoConfig(samples_per_scene=MIN_SAMPLES_PER_SCENE)
    ws = Workspace(root / "work", workers=cfg.workers, progress=cfg.progress)
    pre = PretrainSpec(
        cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, cfg.seed, cfg.pretrain_tower_steps
    )
    return {arm.name: ws.train_config(arm, pre, make=False) for arm in arms(cfg)}


@pytest.mark.parametrize("init", ["pretrained", "bundled:xs"])
def test_recipe_demo_is_the_demo_arms_training_config(cli_config, tmp_path, init):
    demo = _demo_arm_configs(tmp_path)
    base, rosa = demo["baseline"], demo["rosa"]
    assert len(rosa.states) == 1 and rosa.ratio == 0.25 and not base.states
    common = ["--recipe", "demo", "--data", base.data[0], "--init", init]
    got = {
        # No states: the demo's baseline records ratio 0 where `rosa train` keeps the 1:4 default unused.
        "baseline": cli_config(*common, "--ratio", "0"),
        "rosa": cli_config(*common, "--states", rosa.states[0], "--ratio", str(rosa.ratio)),
    }
    for name, arm in demo.items():
        want = {k: v for k, v in dataclasses.asdict(arm).items() if k not in DIFFERING}
        have = {k: v for k, v in dataclasses.asdict(got[name]).items() if k not in DIFFERING}
        assert have == want, name


def test_the_demo_reads_its_recipe_from_the_one_place():
    for field in DEMO_RECIPE.overrides:
        assert getattr(DemoConfig(), field) == DEMO_RECIPE.default(field)
    assert DEMO_RECIPE.overrides and set(DEMO_RECIPE.overrides) <= {
        f.name for f in dataclasses.fields(DemoConfig)
    }


def test_explicit_flags_override_the_recipe(cli_config):
    cfg = cli_config("--recipe", "demo", "--data", "d", "--epochs", "3", "--bin-sigma", "0")
    assert (cfg.epochs, cfg.bin_sigma, cfg.token_noise) == (3, 0.0, DEMO_RECIPE.default("token_noise"))


def test_recipe_paper_is_trainconfigs_defaults(cli_config):
    assert PAPER_RECIPE.overrides == {}
    assert cli_config("--recipe", "paper", "--data", "d") == cli_config("--data", "d")
    assert cli_config("--data", "d").epochs == TrainConfig.epochs


def test_an_unknown_recipe_is_refused_naming_the_recipes(tmp_path):
    r = CliRunner().invoke(app, ["train", "--data", "d", "--out", str(tmp_path / "r"), "--recipe", "fast"])
    assert r.exit_code == 2 and "paper, demo" in r.output, r.output


def test_every_recipe_field_is_a_train_flag_and_a_trainconfig_field():
    params = {p.name for p in typer.main.get_command(app).commands["train"].params}  # type: ignore[attr-defined]
    for recipe in RECIPES.values():
        for field in recipe.overrides:
            assert field in params, (recipe.name, field)
    with pytest.raises(ValueError, match="unknown TrainConfig fields"):
        TrainRecipe("bad", "", {"epoch": 3})
    with pytest.raises(TypeError):
        DEMO_RECIPE.overrides["epochs"] = 1  # type: ignore[index]
