"""CLI commands of the evaluation stage: ``rosa eval`` (closed-loop, PerAct protocol)."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import app, check_out_dir, example, fail
from rosa.cli.cleanup import cleans_up, removed_if_refused
from rosa.cli.options import Fields, Flag, config_options
from rosa.evaluate import EvalConfig
from rosa.experiments.demo import DemoConfig


@app.command(
    "eval",
    epilog=example(
        "rosa eval --policy runs/rosa --tasks pick_place,close_jar --episodes 25 --repeats 3",
        "rosa eval --policy oracle --tasks pick_place --split unseen --out results/oracle-unseen",
    ),
)
@config_options(
    EvalConfig,
    flags={
        "tasks": Flag(split=True),
        "out": Flag(
            default=None,
            help="Results dir (default: POLICY/eval[-unseen]).",
            callback=check_out_dir,
        ),
    },
)
def eval_cmd(
    fields: Fields,
    progress: bool = typer.Option(
        True, help="Show progress: a bar on a terminal, a line at least every 30 s in a log file."
    ),
) -> None:
    """Evaluate a policy closed-loop on fixed test seeds; rerun the same command to resume."""
    # Every option's default is EvalConfig's, the one place it is set.
    from rosa.evaluate import evaluate, print_summary

    values = dict(fields.values)
    policy, split = values["policy"], values["split"]
    if policy not in ("oracle", "random"):
        from rosa.model.checkpoint import resolve_checkpoint

        try:
            resolve_checkpoint(policy)  # a mistyped policy is refused before anything is written
        except FileNotFoundError as e:
            fail(str(e))
    if values["out"] is None:
        if policy in ("oracle", "random"):
            fail("--out is required for the 'oracle' and 'random' references")
        values["out"] = str(Path(policy) / ("eval" if split == "train" else "eval-unseen"))
    out = Path(values["out"])
    with removed_if_refused(out):  # the default out, POLICY/eval, is only known here
        try:
            summary = evaluate(EvalConfig(**values), progress=progress)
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
        "rosa demo --benchmark metaworld --out outputs/metaworld",
    ),
)
@cleans_up("out")
@config_options(
    DemoConfig,
    flags={
        "out": Flag(callback=check_out_dir),
        "tasks": Flag(split=True, repeat=False),
        "held_out_tasks": Flag(split=True, repeat=False),
        "freeze_vision": Flag(decls=("--freeze-vision/--train-vision",)),
        "concurrent_arms": Flag(decls=("--concurrent-arms/--sequential-arms",)),
        "keep_checkpoints": Flag(decls=("--keep-checkpoints",)),
    },
)
def demo_cmd(fields: Fields) -> None:
    """Main job: collect data, train baseline and ROSA (same seed and budget), evaluate both, write a report."""
    # Every option's default is DemoConfig's, the one place it is set (or, on Meta-World, metaworld_defaults').
    from rosa.experiments.demo import demo_config, run_demo
    from rosa.experiments.harness.concurrent import StageFailed

    init = fields.values["init"]
    try:
        # A mistyped bundled name or path fails now, not after collecting the data.
        if init not in ("pretrained", "random"):
            from rosa.model.locate import locate

            locate(init).require()
        # The benchmark's defaults (rosa.experiments.demo.demo_config) where an option was left out.
        given = {k: fields.values[k] for k in fields.given if k != "benchmark"}
        report = run_demo(demo_config(fields.values["benchmark"], **given))
    except (ValueError, KeyError, FileNotFoundError, StageFailed) as e:
        fail(str(e))
        return
    typer.echo(str(report))
