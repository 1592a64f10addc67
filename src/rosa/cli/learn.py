"""CLI commands of the learning stage: ``rosa train``, ``rosa pretrain``, ``rosa plot``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from rosa.cli.app import app, check_out_dir, example, fail
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options
from rosa.model.locate import BUNDLED_PREFIX, PRETRAINED_ALIAS, bundled_names, expand_pretrained, locate
from rosa.pretrain import PretrainConfig
from rosa.train.config import DEMO_RECIPE, RECIPES, TrainConfig, train_recipe

_BUNDLED = ", ".join(BUNDLED_PREFIX + n for n in bundled_names())


def _with_recipe(cfg: TrainConfig, given: frozenset[str], name: str) -> TrainConfig:
    """``cfg`` with recipe ``name``'s value for every field whose flag was not ``given``."""
    unset = {f: v for f, v in train_recipe(name).overrides.items() if f not in given}
    return dataclasses.replace(cfg, **unset)


def _check_recipe(name: str) -> str:
    try:
        return train_recipe(name).name
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


# The options `rosa train` words differently from TrainConfig's field docs, or spells as it did before each option
# was named as its field (the older spellings stay accepted, unlisted, for the scripts that use them).
TRAIN_FLAGS = {
    "out": Flag(callback=check_out_dir),
    "redraw_states": Flag(aliases={"--fixed-states": False, "--no-fixed-states": True}),
    "model": Flag(default="", help="'rosa' or 'imagebc' (default: from the preset)."),
    "init": Flag(
        help=f"Start from this checkpoint: a VLM shipped in the package ({_BUNDLED}; '{PRETRAINED_ALIAS}' is "
        f"{BUNDLED_PREFIX}PRESET, as in rosa demo), a rosa run or checkpoint (e.g. a `rosa pretrain` output), or a "
        "VLM of a supported family, LLaVA, Idefics3 or Qwen2-VL / Qwen2.5-VL (a save_pretrained directory or "
        "an owner/name hub id). A path that does not exist fails at once; only owner/name is looked up on the hub."
    ),
    "epochs": Flag(help=f"Epochs (paper: 6 in simulation; --recipe demo: {DEMO_RECIPE.default('epochs')})."),
    "max_steps": Flag(aliases={"--steps": None}),
    "bin_sigma": Flag(
        help="Soft bin targets: std in bins of a Gaussian around each pose-token label (0 = the paper's one-hot "
        f"CE; --recipe demo: {DEMO_RECIPE.default('bin_sigma'):g}). See docs/research/2026-12-17-soft-bin-targets."
    ),
    "token_noise": Flag(
        help="Gaussian noise (std, bins) on the teacher-forced pose tokens while training, so that later tokens "
        f"(the gripper) read the image, not the exact pose tokens (0 = off; --recipe demo: "
        f"{DEMO_RECIPE.default('token_noise'):g})."
    ),
    "save_every_steps": Flag(aliases={"--save-every": None}),
}


@app.command(
    "train",
    epilog=example(
        "rosa train --data data/demos --out runs/baseline",
        "rosa train --data data/demos --states data/states --ratio 0.25 --init pretrained --out runs/rosa",
    ),
)
@cleans_up("out")
@config_options(
    TrainConfig,
    # extra: the model builder's options, set by --freeze-vision and --fovea-*; tensorboard: an older spelling
    # of --report-to tensorboard.
    exclude=("extra", "tensorboard"),
    flags=TRAIN_FLAGS,
)
def train_cmd(
    fields: Fields,
    recipe: str = typer.Option(
        "paper",
        "--recipe",
        callback=_check_recipe,
        help="Training defaults: "
        + "; ".join(r.describe() for r in RECIPES.values())
        + ". Flags given explicitly override them.",
    ),
    freeze_vision: bool = typer.Option(False, help="Keep the vision tower's weights fixed."),
    fovea_tokens: int = typer.Option(
        0,
        help="Give the keypoint tower a fovea of this many extra image tokens (a crop of the image at a learned "
        "location; added, freshly initialised, to an --init checkpoint's tower). 0 = off, the paper's tower.",
        min=0,
        max=256,
    ),
    fovea_input_size: int = typer.Option(
        0,
        help="With --fovea-tokens: the image size the tower is fed and crops from (0 = the preset's).",
        min=0,
        max=4096,
    ),
    overwrite: bool = typer.Option(False, help="Delete an existing run at --out first."),
) -> None:
    """Fine-tune a VLA (or Image-BC) on expert actions, with robot states mixed at an exact ratio."""
    # Every option's default is TrainConfig's, the one place it is set; --recipe replaces the defaults of the
    # fields its recipe (rosa.train.config.RECIPES) sets.
    from rosa.train import train

    values = dict(fields.values)
    values["model"] = values["model"] or ("imagebc" if values["preset"] == "imagebc" else "rosa")
    extra: dict = {"freeze_vision": True} if freeze_vision else {}
    if fovea_tokens:
        extra["fovea"] = {"tokens": fovea_tokens, "input_size": fovea_input_size}
    try:
        values["init"] = expand_pretrained(values["init"], values["preset"])
        cfg = _with_recipe(TrainConfig(**values, extra=extra), fields.given, recipe)
        if cfg.init is not None:  # a path that does not exist fails now, before any data is read
            locate(cfg.init).require()
        run = train(cfg, overwrite=overwrite)
    except (ValueError, KeyError, OSError, ImportError) as e:
        fail(str(e))
        return
    typer.echo(str(run))


def _pretrain_tasks(tasks: tuple[str, ...]) -> tuple[str, ...]:
    from rosa.pretrain import EVERY_TASK

    return EVERY_TASK if tasks == ("all",) else tasks


@app.command("pretrain", epilog=example("rosa pretrain --out runs/vlm --scenes 2000 --workers 2"))
@cleans_up("out")
@config_options(
    PretrainConfig,
    flags={
        "out": Flag(callback=check_out_dir),
        "max_steps": Flag(aliases={"--steps": None}),
        "tasks": Flag(
            split=True,
            repeat=False,
            convert=_pretrain_tasks,
            help="Comma-separated simulator tasks whose scenes are captioned, or 'all' for every benchmark task.",
        ),
        "where_answer": Flag(convert=str.strip),
    },
)
def pretrain_cmd(fields: Fields) -> None:
    """Vision-language pretraining on simulator VQA (no robot state, no actions): a start for `rosa train --init`."""
    # Every option's default is PretrainConfig's (the bundled VLM's recipe), the one place it is set.
    from rosa.train.pretrain import pretrain

    try:
        ckpt = pretrain(PretrainConfig(**fields.values))
    except (ValueError, KeyError, OSError) as e:
        fail(str(e))
        return
    typer.echo(str(ckpt))


@app.command("plot", epilog=example("rosa plot runs/rosa", "rosa plot runs/rosa --out rosa-curves.png"))
@cleans_up("out")
def plot_cmd(
    run: Path = typer.Argument(..., help="A training run directory (holds metrics.jsonl)."),
    out: Path = typer.Option(None, help="PNG to write (default: RUN/curves.png)."),
) -> None:
    """Draw loss, learning-rate and validation curves of a run to RUN/curves.png."""
    import warnings

    from rosa.plot import FewPointsWarning, plot_run

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FewPointsWarning)
            path = plot_run(run, out)
        for w in caught:  # a short run's empty panels are named, not drawn without a word
            if issubclass(w.category, FewPointsWarning):
                typer.secho(f"warning: {w.message}", fg=typer.colors.YELLOW, err=True)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    except (ValueError, FileNotFoundError) as e:
        fail(str(e))
        return
    typer.echo(str(path))
