"""CLI commands of the evaluation stage: ``rosa eval`` (closed-loop, PerAct protocol)."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import app, check_out_dir, fail, finite_option


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option(
        ..., "--policy", help="Run or checkpoint dir; or 'oracle' / 'random' references."
    ),
    tasks: list[str] = typer.Option(
        ..., "--tasks", help="Benchmark tasks (repeat the option or comma-separate)."
    ),
    out: Path = typer.Option(
        None, "--out", help="Results dir (default: POLICY/eval[-unseen]).", callback=check_out_dir
    ),
    episodes: int = typer.Option(25, help="Episodes per task and repeat (paper: 25).", min=1, max=100000),
    repeats: int = typer.Option(
        3, help="Repeats on fresh seeds (paper: 3); SR is mean ± std over them.", min=1, max=1000
    ),
    max_steps: int = typer.Option(
        25, help="Keyframe steps per episode before it counts as failed.", min=1, max=10000
    ),
    split: str = typer.Option("train", help="'train' variants, or 'unseen' held-out variants (Tab. 4)."),
    variant: str = typer.Option(None, help="With --split unseen: only this held-out variant."),
    workers: int = typer.Option(1, help="Parallel episode worker processes.", min=1, max=256),
    videos: int = typer.Option(
        1, help="Record a GIF of the first N episodes of each task.", min=0, max=10000
    ),
    image_size: int = typer.Option(None, help="Env image size (default: the checkpoint's).", min=96, max=336),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Evaluate a policy closed-loop on fixed test seeds; rerun the same command to resume."""
    from rosa.evaluate import EvalConfig, evaluate, print_summary

    names = tuple(t for arg in tasks for t in arg.split(",") if t)
    if out is None:
        if policy in ("oracle", "random"):
            fail("--out is required for the 'oracle' and 'random' references")
        out = Path(policy) / ("eval" if split == "train" else "eval-unseen")
    try:
        cfg = EvalConfig(
            policy=policy,
            tasks=names,
            out=str(out),
            episodes=episodes,
            repeats=repeats,
            max_steps=max_steps,
            split=split,
            variant=variant,
            workers=workers,
            videos=videos,
            image_size=image_size,
        )
        summary = evaluate(cfg, progress=progress)
    except (ValueError, KeyError, FileNotFoundError) as e:
        fail(str(e))
        return
    print_summary(summary)
    typer.echo(f"results: {out / 'eval.json'}, {out / 'eval.md'}")


@app.command("demo")
def demo_cmd(
    out: Path = typer.Option(
        Path("outputs/demo"),
        "--out",
        help="Output dir (report.md/.html; work/ caches stages).",
        callback=check_out_dir,
    ),
    tasks: str = typer.Option(
        None, "--tasks", help="Comma-separated benchmark tasks (default: the demo's three)."
    ),
    demos_per_task: int = typer.Option(
        None, "--demos-per-task", help="Expert demos per task.", min=1, max=1000000
    ),
    epochs: int = typer.Option(None, "--epochs", help="Training epochs for both arms.", min=1, max=10000),
    preset: str = typer.Option("xs", "--preset", help="Model preset."),
    init: str = typer.Option(
        "pretrained", help="'pretrained' (the tiny VLM), 'random', or a checkpoint to start from."
    ),
    freeze_vision: bool = typer.Option(
        None,
        "--freeze-vision/--train-vision",
        help="Keep the pretrained vision tower fixed while fine-tuning (default: DemoConfig's).",
    ),
    fold_gripper: bool = typer.Option(
        None,
        "--fold-gripper/--no-fold-gripper",
        help="Fold gripper-only keyframes into the move before them (rosa collect demos --fold-gripper).",
    ),
    augment_every: int = typer.Option(
        None,
        "--augment-every",
        help="Demo augmentation: every k-th frame between keyframes (rosa collect demos).",
        min=0,
        max=10000,
    ),
    augment_span: float = finite_option(
        None,
        "--augment-span",
        help="Augmentation frames only from this first fraction of each move.",
        min=1e-06,
        max=1.0,
    ),
    image_size: int = typer.Option(
        None, "--image-size", help="Front camera size in px (default 96).", min=96, max=336
    ),
    ratio: float = finite_option(
        None, "--ratio", help="ROSA's state:action ratio (default 0.25 = 1:4).", min=0.0, max=100.0
    ),
    bin_sigma: float = finite_option(
        None,
        "--bin-sigma",
        help="Soft pose-token targets, std in bins (default 16; 0 with --token-noise 0: the paper's one-hot CE).",
        min=0.0,
        max=256.0,
    ),
    token_noise: float = finite_option(
        None,
        "--token-noise",
        help="Noise on the teacher-forced pose tokens, std in bins (default 8).",
        min=0.0,
        max=256.0,
    ),
    vision_dropout: float = finite_option(
        None,
        "--vision-dropout",
        help="Dropout on the projected image tokens while training (rosa train).",
        min=0.0,
        max=0.99,
    ),
    state_scenes: int = typer.Option(None, help="Relevant scenes for robot-state data.", min=1, max=1000000),
    samples_per_scene: int = typer.Option(None, help="Robot-state samples per scene.", min=1, max=1000000),
    pretrain_scenes: int = typer.Option(
        None, help="Scenes for the VLM pretraining data.", min=1, max=1000000
    ),
    pretrain_epochs: int = typer.Option(None, help="VLM pretraining epochs.", min=1, max=10000),
    pretrain_tower_steps: int = typer.Option(
        None, help="VLM pretraining phase-1 (tower) steps.", min=0, max=1000000000
    ),
    eval_episodes: int = typer.Option(
        None, help="Evaluation episodes per task (default 25).", min=1, max=100000
    ),
    workspace: str = typer.Option(
        None,
        "--workspace",
        help="Where robot states are drawn: feasible (around the experts' keyframes; default) or wide.",
    ),
    eval_repeats: int = typer.Option(
        None,
        help="Evaluation repeats on fresh seeds (default 3, the paper's).",
        min=1,
        max=1000,
    ),
    seed: int = typer.Option(
        0, help="One seed for data, init and training of both arms.", min=0, max=2147483647
    ),
    workers: int = typer.Option(2, help="Worker processes for collection and evaluation.", min=1, max=256),
    concurrent_arms: bool = typer.Option(
        None,
        "--concurrent-arms/--sequential-arms",
        help="On CPU with --workers >= 2, train both arms at once (half the cores each) and evaluate each once trained (default on).",
    ),
    progress: bool = typer.Option(
        True, help="Show progress: bars on a terminal, a line at least every 30 s in a log file."
    ),
    keep_checkpoints: bool = typer.Option(
        False,
        "--keep-checkpoints",
        help="Keep every run's epoch checkpoints (default: only final/; resuming a killed run needs none).",
    ),
) -> None:
    """Main job: collect data, train baseline and ROSA (same seed and budget), evaluate both, write a report."""
    from dataclasses import fields

    from rosa.experiments.concurrent import StageFailed
    from rosa.experiments.demo import DemoConfig, run_demo

    given = {
        "tasks": tuple(t for t in tasks.split(",") if t) if tasks else None,
        "demos_per_task": demos_per_task,
        "epochs": epochs,
        "state_scenes": state_scenes,
        "samples_per_scene": samples_per_scene,
        "pretrain_scenes": pretrain_scenes,
        "pretrain_epochs": pretrain_epochs,
        "pretrain_tower_steps": pretrain_tower_steps,
        "eval_episodes": eval_episodes,
        "eval_repeats": eval_repeats,
        "image_size": image_size,
        "ratio": ratio,
        "fold_gripper": fold_gripper,
        "bin_sigma": bin_sigma,
        "token_noise": token_noise,
        "augment_every": augment_every,
        "augment_span": augment_span,
        "vision_dropout": vision_dropout,
        "concurrent_arms": concurrent_arms,
        "freeze_vision": freeze_vision,
        "workspace": workspace,
    }
    defaults = {f.name: f.default for f in fields(DemoConfig)}
    kw = {k: (v if v is not None else defaults[k]) for k, v in given.items()}
    try:
        cfg = DemoConfig(
            out=str(out),
            preset=preset,
            init=init,
            seed=seed,
            workers=workers,
            progress=progress,
            keep_checkpoints=keep_checkpoints,
            **kw,
        )
        report = run_demo(cfg)
    except (ValueError, KeyError, FileNotFoundError, StageFailed) as e:
        fail(str(e))
        return
    typer.echo(str(report))
