"""CLI commands of the collection stage: ``rosa collect demos``, ``rosa collect states`` (simulated scenes) and
``rosa collect robot-states`` (a robot, sim or real)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from rosa.cli.app import check_out_dir, collect_app, example, fail
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options
from rosa.cli.robots import ROBOT_HELP, RobotOptions, robot_from_options, safety_box_from_options
from rosa.data.episodes import DemoCollectionConfig, collect_demos
from rosa.data.states import StateCollectionConfig, collect_states
from rosa.robots import RobotStatesConfig

# The keyframe extraction's and the expert's settings: fixed, so that datasets stay comparable.
DEMO_FIELDS_NOT_IN_CLI = (
    "keyframe_method",
    "eps",
    "merge_duplicates",
    "settle_gripper",
    "max_attempts",
    "variation",
    "split",
)
# workspace: the wide sampler's box (a WorkspaceConfig, set in Python); the rest: the motion planner's settings,
# fixed so that datasets stay comparable.
STATE_FIELDS_NOT_IN_CLI = (
    "workspace",
    "settle",
    "clearance",
    "path_step",
    "visible_margin",
    "max_tries",
    "split",
)


def _tasks(tasks: tuple[str, ...]) -> tuple[str, ...]:
    if not tasks:
        fail("--tasks: expected a comma-separated list of task names")
    return tasks


@dataclass(frozen=True)
class _SimCollection:
    """A ``rosa collect`` command that runs a collector on the config of its options and says what it wrote: one
    entry per simulated dataset kind, so that the demos and the states are collected and reported alike."""

    name: str
    help: str
    examples: tuple[str, ...]
    config: type
    collect: Callable[[Any], Path]
    exclude: tuple[str, ...]
    flags: dict[str, Flag]
    # The line after "wrote PATH: ", from the config and the dataset's meta.
    report: Callable[[Any, dict[str, Any]], str]


def _add_collect_command(c: _SimCollection) -> None:
    @collect_app.command(c.name, help=c.help, epilog=example(*c.examples))
    @cleans_up("out")
    @config_options(c.config, exclude=c.exclude, flags=c.flags)
    def command(fields: Fields) -> None:
        from rosa.data.store import read_meta  # datasets: not at `rosa --help`

        try:
            cfg = c.config(**fields.values)
            path = c.collect(cfg)
        except KeyError as e:  # str() of a KeyError quotes its message
            fail(str(e.args[0]) if e.args else str(e))
        except (ValueError, OSError) as e:
            fail(str(e))
        typer.echo(f"wrote {path}: {c.report(cfg, read_meta(path))}")


_DEMOS = _SimCollection(
    name="demos",
    help="Run the scripted experts, extract keyframes (paper Alg. 1) and store action samples.",
    examples=(
        "rosa collect demos --tasks pick_place,close_jar --episodes-per-task 20 --out data/demos",
        "rosa collect demos --tasks pick_place --augment-every 4 --workers 2 --out data/demos-aug",
    ),
    config=DemoCollectionConfig,
    collect=collect_demos,
    exclude=DEMO_FIELDS_NOT_IN_CLI,
    flags={
        "tasks": Flag(split=True, repeat=False, convert=_tasks),
        "out": Flag(default=..., callback=check_out_dir),
        "dense_images": Flag(decls=("--dense-images/--keyframe-images",)),
    },
    report=lambda cfg, meta: (
        f"{meta['counts']['num_samples']} action samples from {meta['collection']['episodes_kept']} episodes "
        f"({meta['collection']['episodes_dropped']} failed expert episodes dropped)"
    ),
)
_STATES = _SimCollection(
    name="states",
    help="Random safe motions in task (or irrelevant) scenes; store image + current state samples.",
    examples=(
        "rosa collect states --num-scenes 50 --samples-per-scene 20 --workspace-from data/demos --out data/states",
        "rosa collect states --scenes irrelevant --num-scenes 20 --out data/states-irrelevant",
    ),
    config=StateCollectionConfig,
    collect=collect_states,
    exclude=STATE_FIELDS_NOT_IN_CLI,
    flags={
        "tasks": Flag(split=True, repeat=False, convert=lambda t: t or None),
        "out": Flag(default=..., callback=check_out_dir),
        "workspace_from": Flag(default=None, convert=lambda v: v or ""),
    },
    report=lambda cfg, meta: (
        f"{meta['counts']['num_samples']} state samples from {cfg.num_scenes} {cfg.scenes} scenes "
        f"(shortfall {meta['collection']['shortfall']}); {meta['collection']['totals']}"
    ),
)
for _collection in (_DEMOS, _STATES):
    _add_collect_command(_collection)


@collect_app.command(
    "robot-states",
    epilog=example(
        "rosa collect robot-states --robot sim --task pick_place --num-samples 20 --out data/sim-robot-states",
        "rosa collect robot-states --robot widowx --num-samples 100 --dry-run",
    ),
)
@cleans_up("out")
@config_options(RobotStatesConfig, param="config")
@config_options(RobotOptions, param="hardware")
def collect_robot_states_cmd(
    robot: str = typer.Option(..., "--robot", help=ROBOT_HELP),
    out: Path = typer.Option(
        None, "--out", help="Dataset directory (required unless --dry-run).", callback=check_out_dir
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the planned targets; do not move."),
    config: Fields = None,  # type: ignore[assignment]  # the RobotStatesConfig options
    scene: str = typer.Option("", "--scene", help="Name of the scene setup, stored with every sample."),
    task: str = typer.Option(None, "--task", help="Sim only: the scene's task."),
    image_size: int = typer.Option(
        128, "--image-size", help="Sim only: rendered image size.", min=96, max=336
    ),
    hardware: Fields = None,  # type: ignore[assignment]  # the RobotOptions
) -> None:
    """Automated robot-state collection on a robot (paper Sec. 3.1): random safe targets, capped speed,
    a camera frame after settling, the measured state as label. Same dataset format as the sim states."""
    from rosa.data.store import write_dataset
    from rosa.progress import progress_bar
    from rosa.robots import collect_robot_states, plan_robot_states

    seed = config.values["seed"]
    hw = RobotOptions(**hardware.values)
    try:
        box = safety_box_from_options(robot, hw.box_low, hw.box_high, hw.max_tilt, for_states=True)
        cfg = RobotStatesConfig(**config.values)
        targets = plan_robot_states(box, cfg)
    except ValueError as e:
        fail(str(e))
    if dry_run:
        typer.echo(f"dry run: {len(targets)} targets inside the safety box {box.to_dict()} (nothing moves)")
        typer.echo("  #      x       y       z    roll   pitch     yaw  grip")
        for i, t in enumerate(targets):
            typer.echo(f"{i:3d} " + " ".join(f"{v:+7.3f}" for v in t[:6]) + f"  {int(t[6])}")
        return
    if out is None:
        fail("--out: required unless --dry-run")
    try:
        bot = robot_from_options(
            robot, box, task, seed, image_size, hw.camera_serial, hw.max_speed, hw.resize
        )
    except (ValueError, KeyError, ImportError) as e:
        fail(str(e))
    try:
        scene_name = scene or (f"{robot}/{getattr(bot, 'task', '')}/seed{seed}" if robot == "sim" else robot)
        bot.home()
        samples = progress_bar(
            collect_robot_states(
                bot, targets, scene=scene_name, task=getattr(bot, "task", "") or "", config=cfg
            ),
            total=len(targets),
            desc="robot-states",
            unit="sample",
        )
        meta = {
            "collection": {
                "kind": "states",
                "robot": robot,
                "scene": scene_name,
                "safety_box": box.to_dict(),
                "planned_targets": len(targets),
                "config": cfg,
            },
            "seeds": {"base": seed},
        }
        path = write_dataset(samples, out, meta=meta)
    except RuntimeError as e:
        fail(str(e))
    finally:
        bot.close()
    from rosa.data.store import read_meta

    n = read_meta(path)["counts"]["num_samples"]
    typer.echo(
        f"wrote {path}: {n} state samples from {len(targets)} planned targets ({len(targets) - n} skipped)"
    )
