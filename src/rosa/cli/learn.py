"""CLI commands of the learning stage: ``rosa train``, ``rosa pretrain``, ``rosa plot``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from rosa.cli.app import app, check_out_dir, example, fail, finite_option
from rosa.cli.app import parse_pair as _pair
from rosa.cli.cleanup import cleans_up
from rosa.model.locate import BUNDLED_PREFIX, PRETRAINED_ALIAS, bundled_names, expand_pretrained, locate
from rosa.pretrain import PretrainConfig
from rosa.train.config import DEMO_RECIPE, RECIPES, TrainConfig, train_recipe

_BUNDLED = ", ".join(BUNDLED_PREFIX + n for n in bundled_names())

# TrainConfig fields whose `rosa train` flag has another name (for telling a given flag from a recipe's default).
_FLAG_OF_FIELD = {"max_steps": "steps", "save_every_steps": "save_every", "redraw_states": "fixed_states"}


def _with_recipe(ctx: typer.Context, cfg: TrainConfig, name: str) -> TrainConfig:
    """``cfg`` with recipe ``name``'s value for every field whose flag was left at its default."""

    def given(field: str) -> bool:
        # By name: typer vendors its own click, whose ParameterSource is not click's.
        source = ctx.get_parameter_source(_FLAG_OF_FIELD.get(field, field))
        return source is not None and source.name != "DEFAULT"

    unset = {f: v for f, v in train_recipe(name).overrides.items() if not given(f)}
    return dataclasses.replace(cfg, **unset)


def _check_recipe(name: str) -> str:
    try:
        return train_recipe(name).name
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


@app.command(
    "train",
    epilog=example(
        "rosa train --data data/demos --out runs/baseline",
        "rosa train --data data/demos --states data/states --ratio 0.25 --init pretrained --out runs/rosa",
    ),
)
@cleans_up("out")
def train_cmd(
    ctx: typer.Context,
    data: list[Path] = typer.Option(
        ..., "--data", help="Dataset dir(s): expert actions, or a mixed dataset."
    ),
    out: Path = typer.Option(
        ...,
        "--out",
        help="Run directory (rerun the same command to resume a killed run).",
        callback=check_out_dir,
    ),
    recipe: str = typer.Option(
        "paper",
        "--recipe",
        callback=_check_recipe,
        help="Training defaults: "
        + "; ".join(r.describe() for r in RECIPES.values())
        + ". Flags given explicitly override them.",
    ),
    states: list[Path] = typer.Option(None, "--states", help="Robot-state dataset(s) mixed in on the fly."),
    ratio: float = finite_option(
        TrainConfig.ratio,
        help="States per action when mixing on the fly (0.25 = the paper's 1:4).",
        min=0.0,
        max=100.0,
    ),
    fixed_states: bool = typer.Option(
        not TrainConfig.redraw_states, help="Draw the on-the-fly states once instead of every epoch."
    ),
    bounds: str = typer.Option(
        TrainConfig.bounds,
        "--bounds",
        help="Tokenizer range: actions (the action samples' range plus --bounds-margin, the same for every arm "
        "on these demos) or all (fitted on every sample, states included).",
    ),
    bounds_margin: str = typer.Option(
        ",".join(f"{m:g}" for m in TrainConfig.bounds_margin),
        "--bounds-margin",
        help="Metres,radians added to the action range (with --bounds actions).",
    ),
    shuffle_state_labels: bool = typer.Option(
        TrainConfig.shuffle_state_labels,
        help="Control: permute the training states' targets among themselves.",
    ),
    preset: str = typer.Option(
        TrainConfig.preset, help="Model preset (rosa.model.presets); 'imagebc' = the Image-BC baseline."
    ),
    model: str = typer.Option("", help="'rosa' or 'imagebc' (default: from the preset)."),
    init: str = typer.Option(
        TrainConfig.init,
        help=f"Start from this checkpoint: a VLM shipped in the package ({_BUNDLED}; '{PRETRAINED_ALIAS}' is "
        f"{BUNDLED_PREFIX}PRESET, as in rosa demo), a rosa run or checkpoint (e.g. a `rosa pretrain` output), or a "
        "VLM of a supported family, LLaVA, Idefics3 or Qwen2-VL / Qwen2.5-VL (a save_pretrained directory or "
        "an owner/name hub id). A path that does not exist fails at once; only owner/name is looked up on the hub.",
    ),
    lora: bool = typer.Option(
        TrainConfig.lora, help="Train LoRA adapters on the LM instead of all its weights."
    ),
    gradient_checkpointing: bool = typer.Option(
        TrainConfig.gradient_checkpointing,
        "--gradient-checkpointing",
        help="Recompute the LM's (and a hub tower's) activations in the backward pass: less memory, more compute, "
        "the same loss.",
    ),
    load_in: str = typer.Option(
        TrainConfig.load_in,
        "--load-in",
        help="full, 8bit or 4bit: load the pretrained LM quantised by bitsandbytes (with --lora, on a CUDA GPU).",
    ),
    freeze_vision: bool = typer.Option(False, help="Keep the vision tower's weights fixed."),
    vision_lr_scale: float = finite_option(
        TrainConfig.vision_lr_scale, help="The vision tower's lr as a fraction of --lr.", min=0.0, max=100.0
    ),
    epochs: int = typer.Option(
        TrainConfig.epochs,
        help=f"Epochs (paper: 6 in simulation; --recipe demo: {DEMO_RECIPE.default('epochs')}).",
        min=1,
        max=10000,
    ),
    steps: int = typer.Option(
        TrainConfig.max_steps,
        "--steps",
        help="Stop after this many optimizer steps (0: epochs decide).",
        min=0,
        max=1000000000,
    ),
    lr: float = finite_option(
        TrainConfig.lr,
        help="Peak learning rate (default: 2e-5 for pretrained hub models, 3e-4 for a tiny preset from --init, "
        "else 1e-3).",
        min=1e-12,
        max=10.0,
    ),
    bin_sigma: float = finite_option(
        TrainConfig.bin_sigma,
        help="Soft bin targets: std in bins of a Gaussian around each pose-token label (0 = the paper's one-hot "
        f"CE; --recipe demo: {DEMO_RECIPE.default('bin_sigma'):g}). See docs/research/2026-12-17-soft-bin-targets.",
        min=0.0,
        max=256.0,
    ),
    token_noise: float = finite_option(
        TrainConfig.token_noise,
        help="Gaussian noise (std, bins) on the teacher-forced pose tokens while training, so that later tokens "
        f"(the gripper) read the image, not the exact pose tokens (0 = off; --recipe demo: "
        f"{DEMO_RECIPE.default('token_noise'):g}).",
        min=0.0,
        max=256.0,
    ),
    vision_dropout: float = finite_option(
        TrainConfig.vision_dropout,
        help="Dropout on the projected image tokens while training (0 = off, the paper's recipe).",
        min=0.0,
        max=0.99,
    ),
    warmup_ratio: float = finite_option(
        TrainConfig.warmup_ratio,
        help="Fraction of steps with linear warmup, then cosine decay.",
        min=0.0,
        max=1.0,
    ),
    weight_decay: float = finite_option(
        TrainConfig.weight_decay, help="AdamW weight decay (not on biases and norms).", min=0.0, max=10.0
    ),
    batch_size: int = typer.Option(TrainConfig.batch_size, help="Per-process batch size.", min=1, max=65536),
    grad_accum: int = typer.Option(
        TrainConfig.grad_accum, help="Gradient accumulation steps.", min=1, max=4096
    ),
    seed: int = typer.Option(
        TrainConfig.seed,
        help="The one seed of the run (split, order, init, state draws).",
        min=0,
        max=2147483647,
    ),
    val_fraction: float = finite_option(
        TrainConfig.val_fraction, help="Fraction of episodes held out for validation.", min=0.0, max=0.99
    ),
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
    tcp_heatmap_weight: float = finite_option(
        TrainConfig.tcp_heatmap_weight,
        help="Weight of the auxiliary loss pulling the fovea's location towards the pixel the TCP projects to, "
        "on state samples whose dataset records the camera (0 = off, the paper's recipe).",
        min=0.0,
        max=1000.0,
    ),
    mixed_precision: str = typer.Option(
        TrainConfig.mixed_precision, help="auto (bf16 on a GPU that has it), no, bf16, fp16."
    ),
    save_every: int = typer.Option(
        TrainConfig.save_every_steps,
        help="Save resumable state every N optimizer steps.",
        min=1,
        max=1000000000,
    ),
    overwrite: bool = typer.Option(False, help="Delete an existing run at --out first."),
    report_to: str = typer.Option(
        TrainConfig.report_to,
        "--report-to",
        help="Experiment trackers: none, or comma-separated tensorboard (RUN/tensorboard), wandb, trackio. "
        "Offline: WANDB_MODE=offline; trackio is local by default.",
    ),
    progress: bool = typer.Option(
        TrainConfig.progress,
        help="Show progress: a bar on a terminal, a line at least every 30 s in a log file.",
    ),
) -> None:
    """Fine-tune a VLA (or Image-BC) on expert actions, with robot states mixed at an exact ratio."""
    # Every option's default above is TrainConfig's, the one place it is set; --recipe replaces the defaults of the
    # fields its recipe (rosa.train.config.RECIPES) sets.
    from rosa.train import train

    extra: dict = {"freeze_vision": True} if freeze_vision else {}
    if fovea_tokens:
        extra["fovea"] = {"tokens": fovea_tokens, "input_size": fovea_input_size}
    try:
        cfg = TrainConfig(
            data=tuple(str(d) for d in data),
            out=str(out),
            states=tuple(str(s) for s in states or ()),
            ratio=ratio,
            redraw_states=not fixed_states,
            bounds=bounds,
            bounds_margin=_pair(bounds_margin, "--bounds-margin"),
            shuffle_state_labels=shuffle_state_labels,
            preset=preset,
            model=model or ("imagebc" if preset == "imagebc" else "rosa"),
            init=expand_pretrained(init, preset),
            lora=lora,
            gradient_checkpointing=gradient_checkpointing,
            load_in=load_in,
            extra=extra,
            vision_lr_scale=vision_lr_scale,
            epochs=epochs,
            max_steps=steps,
            lr=lr,
            bin_sigma=bin_sigma,
            token_noise=token_noise,
            vision_dropout=vision_dropout,
            tcp_heatmap_weight=tcp_heatmap_weight,
            warmup_ratio=warmup_ratio,
            weight_decay=weight_decay,
            batch_size=batch_size,
            grad_accum=grad_accum,
            seed=seed,
            val_fraction=val_fraction,
            mixed_precision=mixed_precision,
            save_every_steps=save_every,
            progress=progress,
            report_to=report_to,
        )
        cfg = _with_recipe(ctx, cfg, recipe)
        if cfg.init is not None:  # a path that does not exist fails now, before any data is read
            locate(cfg.init).require()
        run = train(cfg, overwrite=overwrite)
    except (ValueError, KeyError, OSError, ImportError) as e:
        fail(str(e))
        return
    typer.echo(str(run))


def _pretrain_tasks(text: str) -> tuple[str, ...]:
    from rosa.pretrain import EVERY_TASK

    return EVERY_TASK if text.strip() == "all" else tuple(t.strip() for t in text.split(",") if t.strip())


@app.command("pretrain", epilog=example("rosa pretrain --out runs/vlm --scenes 2000 --workers 2"))
@cleans_up("out")
def pretrain_cmd(
    out: Path = typer.Option(
        ..., "--out", help="Output directory: data/ (the VQA set) and the checkpoint.", callback=check_out_dir
    ),
    preset: str = typer.Option(PretrainConfig.preset, help="Tiny model preset to pretrain."),
    scenes: int = typer.Option(
        PretrainConfig.scenes, help="Simulated scenes to caption.", min=1, max=1000000
    ),
    epochs: int = typer.Option(
        PretrainConfig.epochs, help="Phase-2 (VQA) pretraining epochs.", min=1, max=10000
    ),
    steps: int = typer.Option(
        PretrainConfig.max_steps,
        "--steps",
        help="Stop after this many optimizer steps (0: epochs decide).",
        min=0,
        max=1000000000,
    ),
    lr: float = finite_option(PretrainConfig.lr, help="Phase-2 peak learning rate.", min=1e-12, max=10.0),
    batch_size: int = typer.Option(
        PretrainConfig.batch_size, help="Per-process batch size.", min=1, max=65536
    ),
    tower_steps: int = typer.Option(
        PretrainConfig.tower_steps,
        help="Phase-1 tower localisation steps, 0 skips it.",
        min=0,
        max=1000000000,
    ),
    arm_fraction: float = finite_option(
        PretrainConfig.arm_fraction,
        help="Share of scenes with the arm at a random pose and a 'where is the gripper' question.",
        min=0.0,
        max=1.0,
    ),
    arm_near_fraction: float = finite_option(
        PretrainConfig.arm_near_fraction,
        help="Share of those posed scenes with the fingertips 0-16 cm above a scene object.",
        min=0.0,
        max=1.0,
    ),
    unseen_fraction: float = finite_option(
        PretrainConfig.unseen_fraction,
        help="Share of scenes from their task's held-out variants (objects the demos never show).",
        min=0.0,
        max=1.0,
    ),
    tasks: str = typer.Option(
        ",".join(PretrainConfig.tasks),
        help="Comma-separated simulator tasks whose scenes are captioned, or 'all' for every benchmark task.",
    ),
    where_answer: str = typer.Option(
        PretrainConfig.where_answer,
        "--where-answer",
        help="How 'where is the X in the image?' is answered: tokens (<act_u><act_v>, the action tokens) or "
        "text ('37 52', per cent of the image width and height: the action tokens then mean nothing yet).",
    ),
    seed: int = typer.Option(
        PretrainConfig.seed, help="Seed of the scene generation and of training.", min=0, max=2147483647
    ),
    workers: int = typer.Option(PretrainConfig.workers, help="Processes rendering scenes.", min=1, max=256),
    progress: bool = typer.Option(
        PretrainConfig.progress,
        help="Show progress: bars on a terminal, a line at least every 30 s in a log file.",
    ),
) -> None:
    """Vision-language pretraining on simulator VQA (no robot state, no actions): a start for `rosa train --init`."""
    # Every option's default above is PretrainConfig's (the bundled VLM's recipe), the one place it is set.
    from rosa.train.pretrain import pretrain

    try:
        cfg = PretrainConfig(
            out=str(out),
            preset=preset,
            scenes=scenes,
            epochs=epochs,
            max_steps=steps,
            lr=lr,
            batch_size=batch_size,
            tower_steps=tower_steps,
            arm_fraction=arm_fraction,
            arm_near_fraction=arm_near_fraction,
            unseen_fraction=unseen_fraction,
            tasks=_pretrain_tasks(tasks),
            where_answer=where_answer.strip(),
            seed=seed,
            workers=workers,
            progress=progress,
        )
        ckpt = pretrain(cfg)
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
