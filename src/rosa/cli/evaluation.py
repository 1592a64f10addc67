"""CLI commands of the evaluation stage: ``rosa eval`` (closed-loop, PerAct protocol)."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import app, check_out_dir, example, fail, finite_option
from rosa.cli.cleanup import cleans_up, removed_if_refused
from rosa.evaluate import EvalConfig
from rosa.experiments.demo import DemoConfig


@app.command(
    "eval",
    epilog=example(
        "rosa eval --policy runs/rosa --tasks pick_place,close_jar --episodes 25 --repeats 3",
        "rosa eval --policy oracle --tasks pick_place --split unseen --out results/oracle-unseen",
    ),
)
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
    episodes: int = typer.Option(
        EvalConfig.episodes, help="Episodes per task and repeat (paper: 25).", min=1, max=100000
    ),
    repeats: int = typer.Option(
        EvalConfig.repeats,
        help="Repeats on fresh seeds (paper: 3); SR is mean ± std over them.",
        min=1,
        max=1000,
    ),
    max_steps: int = typer.Option(
        EvalConfig.max_steps, help="Keyframe steps per episode before it counts as failed.", min=1, max=10000
    ),
    split: str = typer.Option(
        EvalConfig.split, help="'train' variants, or 'unseen' held-out variants (Tab. 4)."
    ),
    variant: str = typer.Option(EvalConfig.variant, help="With --split unseen: only this held-out variant."),
    workers: int = typer.Option(
        EvalConfig.workers, help="Parallel episode worker processes.", min=1, max=256
    ),
    videos: int = typer.Option(
        EvalConfig.videos, help="Record a GIF of the first N episodes of each task.", min=0, max=10000
    ),
    image_size: int = typer.Option(
        EvalConfig.image_size, help="Env image size (default: the checkpoint's).", min=96, max=336
    ),
    progress: bool = typer.Option(
        True, help="Show progress: a bar on a terminal, a line at least every 30 s in a log file."
    ),
) -> None:
    """Evaluate a policy closed-loop on fixed test seeds; rerun the same command to resume."""
    # Every option's default above is EvalConfig's, the one place it is set.
    from rosa.evaluate import evaluate, print_summary

    names = tuple(t for arg in tasks for t in arg.split(",") if t)
    if policy not in ("oracle", "random"):
        from rosa.policy import resolve_checkpoint

        try:
            resolve_checkpoint(policy)  # a mistyped policy is refused before anything is written
        except FileNotFoundError as e:
            fail(str(e))
    if out is None:
        if policy in ("oracle", "random"):
            fail("--out is required for the 'oracle' and 'random' references")
        out = Path(policy) / ("eval" if split == "train" else "eval-unseen")
    with removed_if_refused(out):  # the default out, POLICY/eval, is only known here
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


@app.command(
    "demo",
    epilog=example(
        "rosa demo --out outputs/demo",
        "rosa demo --tasks pick_place --demos-per-task 10 --epochs 2 --eval-episodes 5 --out outputs/small",
    ),
)
@cleans_up("out")
def demo_cmd(
    out: Path = typer.Option(
        Path(DemoConfig.out),
        "--out",
        help="Output dir (report.md/.html; work/ caches stages).",
        callback=check_out_dir,
    ),
    tasks: str = typer.Option(",".join(DemoConfig.tasks), "--tasks", help="Comma-separated benchmark tasks."),
    demos_per_task: int = typer.Option(
        DemoConfig.demos_per_task, "--demos-per-task", help="Expert demos per task.", min=1, max=1000000
    ),
    epochs: int = typer.Option(
        DemoConfig.epochs, "--epochs", help="Training epochs for both arms.", min=1, max=10000
    ),
    preset: str = typer.Option(DemoConfig.preset, "--preset", help="Model preset."),
    init: str = typer.Option(
        DemoConfig.init,
        help="'pretrained' (the tiny VLM of --preset and the --pretrain-* recipe: by default for xs the bundled one, "
        "bundled:xs), 'random', a "
        "VLM shipped in the package (bundled:xs, bundled:xs-objects, ...), or a checkpoint to start from (a "
        "directory or an owner/name hub id, as for rosa train --init).",
    ),
    freeze_vision: bool = typer.Option(
        DemoConfig.freeze_vision,
        "--freeze-vision/--train-vision",
        help="Keep the pretrained vision tower fixed while fine-tuning.",
    ),
    fold_gripper: bool = typer.Option(
        DemoConfig.fold_gripper,
        "--fold-gripper/--no-fold-gripper",
        help="Fold gripper-only keyframes into the move before them (rosa collect demos --fold-gripper).",
    ),
    augment_every: int = typer.Option(
        DemoConfig.augment_every,
        "--augment-every",
        help="Demo augmentation: every k-th frame between keyframes (rosa collect demos; 0: off).",
        min=0,
        max=10000,
    ),
    augment_span: float = finite_option(
        DemoConfig.augment_span,
        "--augment-span",
        help="Augmentation frames only from this first fraction of each move.",
        min=1e-06,
        max=1.0,
    ),
    image_size: int = typer.Option(
        DemoConfig.image_size, "--image-size", help="Front camera size in px.", min=96, max=336
    ),
    ratio: float = finite_option(
        DemoConfig.ratio, "--ratio", help="ROSA's state:action ratio (0.25 = 1:4).", min=0.0, max=100.0
    ),
    bin_sigma: float = finite_option(
        DemoConfig.bin_sigma,
        "--bin-sigma",
        help="Soft pose-token targets, std in bins (0 with --token-noise 0: the paper's one-hot CE).",
        min=0.0,
        max=256.0,
    ),
    token_noise: float = finite_option(
        DemoConfig.token_noise,
        "--token-noise",
        help="Noise on the teacher-forced pose tokens, std in bins.",
        min=0.0,
        max=256.0,
    ),
    vision_dropout: float = finite_option(
        DemoConfig.vision_dropout,
        "--vision-dropout",
        help="Dropout on the projected image tokens while training (rosa train).",
        min=0.0,
        max=0.99,
    ),
    state_scenes: int = typer.Option(
        DemoConfig.state_scenes, help="Relevant scenes for robot-state data.", min=1, max=1000000
    ),
    samples_per_scene: int = typer.Option(
        DemoConfig.samples_per_scene,
        help="Robot-state samples per scene (default: enough to cover the ratio, at least 8).",
        min=1,
        max=1000000,
    ),
    pretrain_scenes: int = typer.Option(
        DemoConfig.pretrain_scenes,
        help="Scenes for the VLM pretraining data (default: the bundled VLM's recipe).",
        min=1,
        max=1000000,
    ),
    pretrain_epochs: int = typer.Option(
        DemoConfig.pretrain_epochs, help="VLM pretraining epochs (default: the recipe's).", min=1, max=10000
    ),
    pretrain_tower_steps: int = typer.Option(
        DemoConfig.pretrain_tower_steps,
        help="VLM pretraining phase-1 (tower) steps (default: the recipe's).",
        min=0,
        max=1000000000,
    ),
    eval_episodes: int = typer.Option(
        DemoConfig.eval_episodes, help="Evaluation episodes per task.", min=1, max=100000
    ),
    workspace: str = typer.Option(
        DemoConfig.workspace,
        "--workspace",
        help="Where robot states are drawn: feasible (around the experts' keyframes) or wide.",
    ),
    eval_repeats: int = typer.Option(
        DemoConfig.eval_repeats,
        help="Evaluation repeats on fresh seeds (3 is the paper's).",
        min=1,
        max=1000,
    ),
    seed: int = typer.Option(
        DemoConfig.seed, help="One seed for data, init and training of both arms.", min=0, max=2147483647
    ),
    workers: int = typer.Option(
        DemoConfig.workers, help="Worker processes for collection and evaluation.", min=1, max=256
    ),
    concurrent_arms: bool = typer.Option(
        DemoConfig.concurrent_arms,
        "--concurrent-arms/--sequential-arms",
        help="On CPU with --workers >= 2, train both arms at once (half the cores each) and evaluate each once trained.",
    ),
    progress: bool = typer.Option(
        DemoConfig.progress,
        help="Show progress: bars on a terminal, a line at least every 30 s in a log file.",
    ),
    keep_checkpoints: bool = typer.Option(
        DemoConfig.keep_checkpoints,
        "--keep-checkpoints",
        help="Keep every run's epoch checkpoints (default: only final/; resuming a killed run needs none).",
    ),
) -> None:
    """Main job: collect data, train baseline and ROSA (same seed and budget), evaluate both, write a report."""
    # Every option's default above is DemoConfig's, the one place it is set.
    from rosa.experiments.demo import run_demo
    from rosa.experiments.harness.concurrent import StageFailed

    try:
        # A mistyped bundled name or path fails now, not after collecting the data.
        if init not in ("pretrained", "random"):
            from rosa.model.locate import locate

            locate(init).require()
        cfg = DemoConfig(
            out=str(out),
            tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()),
            demos_per_task=demos_per_task,
            epochs=epochs,
            preset=preset,
            image_size=image_size,
            ratio=ratio,
            state_scenes=state_scenes,
            samples_per_scene=samples_per_scene,
            workspace=workspace,
            pretrain_scenes=pretrain_scenes,
            pretrain_epochs=pretrain_epochs,
            pretrain_tower_steps=pretrain_tower_steps,
            init=init,
            freeze_vision=freeze_vision,
            fold_gripper=fold_gripper,
            augment_every=augment_every,
            augment_span=augment_span,
            bin_sigma=bin_sigma,
            token_noise=token_noise,
            vision_dropout=vision_dropout,
            seed=seed,
            eval_episodes=eval_episodes,
            eval_repeats=eval_repeats,
            workers=workers,
            concurrent_arms=concurrent_arms,
            progress=progress,
            keep_checkpoints=keep_checkpoints,
        )
        report = run_demo(cfg)
    except (ValueError, KeyError, FileNotFoundError, StageFailed) as e:
        fail(str(e))
        return
    typer.echo(str(report))
