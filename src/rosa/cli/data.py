"""CLI commands: ``rosa collect demos|states`` and ``rosa data mix|export-llava|show``."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import check_out_dir, collect_app, data_app, example, fail, finite_option
from rosa.cli.app import parse_pair as _pair
from rosa.cli.cleanup import cleans_up, removed_if_refused
from rosa.core import FEASIBLE_MARGIN
from rosa.train.config import TrainConfig


@data_app.command(
    "mix",
    epilog=example("rosa data mix --actions data/demos --states data/states --ratio 0.25 --out data/mixed"),
)
@cleans_up("out")
def mix_cmd(
    actions: Path = typer.Option(..., "--actions", help="Dataset of expert action samples."),
    states: Path = typer.Option(..., "--states", help="Dataset of robot-state samples."),
    out: Path = typer.Option(..., "--out", help="Where to write the mixed dataset.", callback=check_out_dir),
    ratio: float = finite_option(
        0.25, help="State samples per action sample (paper: 1:4 = 0.25).", min=0.0, max=100.0
    ),
    seed: int = typer.Option(0, help="Seed of the state selection.", min=0, max=2147483647),
) -> None:
    """Mix action and state data: round(ratio * #actions) states drawn without replacement."""
    from rosa.data.mix import mix_dirs
    from rosa.data.store import read_meta

    try:
        path = mix_dirs(actions, states, out, ratio=ratio, seed=seed)
    except (ValueError, KeyError) as e:
        fail(str(e))
    m = read_meta(path)["mix"]
    typer.echo(
        f"wrote {path}: {m['n_actions']} action + {m['n_states']} state samples (ratio {ratio}, seed {seed})"
    )


@data_app.command(
    "export-llava",
    epilog=example(
        "rosa data export-llava data/mixed --out exports/llava",
        "rosa data export-llava data/demos --states data/states --out exports/llava  # the Bounds of that run",
    ),
)
@cleans_up("out")
def export_llava_cmd(
    dataset: Path = typer.Argument(..., help="A rosa dataset directory."),
    out: Path = typer.Option(
        ..., "--out", help="Export directory (llava.json + images/).", callback=check_out_dir
    ),
    bins: int = typer.Option(256, help="Number of bins per dimension.", min=2, max=4096),
    # The Bounds options are `rosa train`'s, with TrainConfig's defaults, so that a run given the same decodes
    # these tokens (both call rosa.train.data.training_bounds).
    states: list[Path] = typer.Option(
        None,
        "--states",
        help="The robot-state dataset(s) the run mixes in on the fly (they fix the Bounds only).",
    ),
    bounds: str = typer.Option(
        TrainConfig.bounds,
        "--bounds",
        help="Tokenizer range, as in rosa train: actions (the action samples' range plus --bounds-margin) or all "
        "(fitted on every sample, states included).",
    ),
    bounds_margin: str = typer.Option(
        ",".join(f"{m:g}" for m in TrainConfig.bounds_margin),
        "--bounds-margin",
        help="Metres,radians added to the action range (with --bounds actions).",
    ),
    bounds_from: list[Path] = typer.Option(
        None,
        "--bounds-from",
        help="Dataset(s) whose action samples fix the range instead (TrainConfig.bounds_from; with --bounds actions).",
    ),
) -> None:
    """Export as LLaVA conversation JSON, with action tokens from the Bounds rosa train would use."""
    from rosa.data.export import BOUNDS_FILE, export_llava

    try:
        path = export_llava(  # its bar is a plain line now and then in a log file (rosa.progress)
            dataset,
            out,
            bins=bins,
            states=tuple(str(s) for s in states or ()),
            bounds=bounds,
            bounds_margin=_pair(bounds_margin, "--bounds-margin"),
            bounds_from=tuple(str(d) for d in bounds_from or ()),
        )
    except (ValueError, KeyError) as e:
        fail(str(e))
    typer.echo(f"wrote {path / 'llava.json'} (Bounds: {path / BOUNDS_FILE})")


@data_app.command(
    "show", epilog=example("rosa data show data/demos", "rosa data show data/states -n 32 --out sheet.png")
)
def show_cmd(
    dataset: Path = typer.Argument(..., help="A rosa dataset directory."),
    out: Path = typer.Option(
        None,
        "--out",
        help="Contact sheet PNG (default: DATASET-NAME_contact_sheet.png in the current directory; the dataset "
        "itself is never written to).",
    ),
    n: int = typer.Option(16, "-n", help="Number of random samples on the contact sheet.", min=1, max=10000),
    seed: int = typer.Option(0, help="Seed of the sample choice.", min=0, max=2147483647),
) -> None:
    """Print counts and Bounds; write a contact sheet of random samples with their targets drawn."""
    from rosa.data.show import contact_sheet, print_summary

    # Not into the dataset: a dataset directory holds data only (it may be shared, or read-only).
    sheet = out or Path(f"{Path(dataset).resolve().name}_contact_sheet.png")
    with removed_if_refused(sheet):
        try:
            meta = print_summary(dataset)
            if meta.get("counts", {}).get("num_samples", 0) > 0:
                png = contact_sheet(dataset, sheet, n=n, seed=seed)
                typer.echo(
                    f"wrote the contact sheet {png.resolve()} ({min(n, meta['counts']['num_samples'])} samples)"
                )
        except (ValueError, KeyError) as e:
            fail(str(e))


def _tasks(tasks: str | None) -> tuple[str, ...] | None:
    if tasks is None:
        return None
    names = tuple(t.strip() for t in tasks.split(",") if t.strip())
    if not names:
        fail("--tasks: expected a comma-separated list of task names")
    return names


@collect_app.command(
    "demos",
    epilog=example(
        "rosa collect demos --tasks pick_place,close_jar --episodes-per-task 20 --out data/demos",
        "rosa collect demos --tasks pick_place --augment-every 4 --workers 2 --out data/demos-aug",
    ),
)
@cleans_up("out")
def collect_demos_cmd(
    tasks: str = typer.Option(..., "--tasks", help="Comma-separated task names."),
    episodes_per_task: int = typer.Option(
        10,
        "--episodes-per-task",
        help="Successful episodes kept per task.",
        min=1,
        max=1000000,
    ),
    seed: int = typer.Option(
        0, help="Base seed; every episode's seed derives from it.", min=0, max=2147483647
    ),
    out: Path = typer.Option(
        ..., "--out", help="Dataset directory (resumable: rerun the same command).", callback=check_out_dir
    ),
    image_size: int = typer.Option(128, "--image-size", min=96, max=336),
    dense_images: bool = typer.Option(
        False, "--dense-images/--keyframe-images", help="Render every control step, or keyframes only."
    ),
    augment_every: int = typer.Option(
        0,
        "--augment-every",
        help="Also use every k-th frame between keyframes (0 = off).",
        min=0,
        max=10000,
    ),
    augment_span: float = finite_option(
        1.0,
        "--augment-span",
        help="Augmentation frames only from this first fraction of each move (1 = anywhere).",
        min=1e-06,
        max=1.0,
    ),
    fold_gripper: bool = typer.Option(
        True,
        "--fold-gripper/--no-fold-gripper",
        help="Fold gripper-only keyframes into the move before them (one action: move, then open/close).",
    ),
    workers: int = typer.Option(
        1,
        "--workers",
        help="Parallel worker processes (output does not depend on it).",
        min=1,
        max=256,
    ),
) -> None:
    """Run the scripted experts, extract keyframes (paper Alg. 1) and store action samples."""
    from rosa.data.episodes import DemoCollectionConfig, collect_demos
    from rosa.data.store import read_meta

    try:
        cfg = DemoCollectionConfig(
            tasks=_tasks(tasks),
            episodes_per_task=episodes_per_task,
            seed=seed,
            out=str(out),
            image_size=image_size,
            dense_images=dense_images,
            augment_every=augment_every,
            augment_span=augment_span,
            fold_gripper=fold_gripper,
            workers=workers,
        )
        path = collect_demos(cfg)
    except (ValueError, KeyError, OSError) as e:
        fail(str(e))
    meta = read_meta(path)
    c = meta["collection"]
    typer.echo(
        f"wrote {path}: {meta['counts']['num_samples']} action samples from {c['episodes_kept']} episodes "
        f"({c['episodes_dropped']} failed expert episodes dropped)"
    )


@collect_app.command(
    "states",
    epilog=example(
        "rosa collect states --num-scenes 50 --samples-per-scene 20 --workspace-from data/demos --out data/states",
        "rosa collect states --scenes irrelevant --num-scenes 20 --out data/states-irrelevant",
    ),
)
@cleans_up("out")
def collect_states_cmd(
    scenes: str = typer.Option(
        "relevant", "--scenes", help="relevant (task scenes) or irrelevant (no task objects)."
    ),
    num_scenes: int = typer.Option(10, "--num-scenes", min=1, max=1000000),
    samples_per_scene: int = typer.Option(20, "--samples-per-scene", min=1, max=1000000),
    seed: int = typer.Option(0, help="Base seed; every scene's seed derives from it.", min=0, max=2147483647),
    out: Path = typer.Option(
        ..., "--out", help="Dataset directory (resumable: rerun the same command).", callback=check_out_dir
    ),
    tasks: str = typer.Option(
        None, "--tasks", help="Comma-separated tasks whose scenes to use (relevant only)."
    ),
    image_size: int = typer.Option(128, "--image-size", min=96, max=336),
    on_push: str = typer.Option("reset", "--on-push", help="When a motion moves an object: reset or keep."),
    motion: str = typer.Option(
        "teleport", "--motion", help="teleport (set the checked IK solution) or move (controller)."
    ),
    workers: int = typer.Option(
        1,
        "--workers",
        help="Parallel worker processes (output does not depend on it).",
        min=1,
        max=256,
    ),
    workspace_from: Path = typer.Option(
        None,
        "--workspace-from",
        help="A demos dataset: draw each task's states around its expert keyframes (the feasible action "
        "space). Without it: the wide default workspace.",
    ),
    workspace_margin: str = typer.Option(
        ",".join(f"{m:g}" for m in FEASIBLE_MARGIN),
        "--workspace-margin",
        help="Metres,radians added around the keyframes (with --workspace-from).",
    ),
) -> None:
    """Random safe motions in task (or irrelevant) scenes; store image + current state samples."""
    from rosa.data.states import StateCollectionConfig, collect_states
    from rosa.data.store import read_meta

    try:
        kwargs = {"tasks": _tasks(tasks)} if tasks else {}
        cfg = StateCollectionConfig(
            scenes=scenes,
            num_scenes=num_scenes,
            samples_per_scene=samples_per_scene,
            seed=seed,
            out=str(out),
            image_size=image_size,
            on_push=on_push,
            motion=motion,
            workers=workers,
            workspace_from=str(workspace_from) if workspace_from else "",
            workspace_margin=_pair(workspace_margin, "--workspace-margin"),
            **kwargs,
        )
        path = collect_states(cfg)
    except (ValueError, KeyError, OSError) as e:
        fail(str(e))
    meta = read_meta(path)
    c = meta["collection"]
    typer.echo(
        f"wrote {path}: {meta['counts']['num_samples']} state samples from {num_scenes} {scenes} scenes "
        f"(shortfall {c['shortfall']}); {c['totals']}"
    )
