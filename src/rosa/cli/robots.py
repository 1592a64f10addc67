"""CLI helpers shared by the commands that drive a robot (``rosa run``, ``rosa collect robot-states``), and
``rosa collect robot-states`` itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rosa.cli.app import check_out_dir, collect_app, example, fail, finite_option, parse_floats
from rosa.cli.cleanup import cleans_up
from rosa.robots.widowx import MAX_TOOL_SPEED

ROBOT_HELP = "Robot: 'sim' (the MuJoCo env) or 'widowx' (WidowX 250s + RealSense D435i)."
# The safety-box and WidowX options `rosa run` and `rosa collect robot-states` share (one definition, so the two
# commands cannot drift apart).
BOX_LOW_OPTION = typer.Option(None, "--box-low", help="Safety box lower corner 'x,y,z' (m).")
BOX_HIGH_OPTION = typer.Option(None, "--box-high", help="Safety box upper corner 'x,y,z' (m).")
MAX_TILT_OPTION = finite_option(
    None, "--max-tilt", help="Largest |roll|, |pitch| from pointing down (rad).", min=0.0, max=1.5708
)
MAX_SPEED_OPTION = finite_option(
    0.10,
    "--max-speed",
    min=0.005,
    max=MAX_TOOL_SPEED,
    help=f"WidowX: tool speed cap (m/s, at most the hardware ceiling {MAX_TOOL_SPEED}).",
)
CAMERA_SERIAL_OPTION = typer.Option(None, "--camera-serial", help="WidowX: RealSense serial number.")
RESIZE_OPTION = typer.Option(None, "--resize", help="WidowX: resize camera frames to 'W,H'.")


def safety_box_from_options(
    robot: str, low: str | None, high: str | None, max_tilt: float | None, for_states: bool = False
):
    """The box from the options, defaulting per robot. Sim: the controller's workspace for ``run``, and for
    state collection the data stage's :class:`rosa.data.states.WorkspaceConfig` (as ``rosa collect states``)."""
    from rosa.robots import SafetyBox

    lo, hi = parse_floats(low, 3, "--box-low"), parse_floats(high, 3, "--box-high")
    if robot == "widowx":
        from rosa.robots.widowx import default_safety_box

        base = default_safety_box()
        # Refused, not clipped: a box the operator mistyped should be retyped, not silently shrunk.
        if lo is not None or hi is not None:
            from rosa.robots.widowx import check_reach

            try:
                box = SafetyBox(low=lo or base.low, high=hi or base.high)
            except ValueError as e:
                fail(f"--box-low/--box-high: {e}")
            check_reach(box, "--box-low/--box-high")
    elif for_states:
        from rosa.data.states import WorkspaceConfig

        base = SafetyBox.from_workspace(WorkspaceConfig())
    else:
        from rosa.robots.sim import default_sim_safety_box

        base = default_sim_safety_box()
    angle_low, angle_high = base.angle_low, base.angle_high
    if max_tilt is not None:
        t = float(max_tilt)
        yaw_lo, yaw_hi = (angle_low[2], angle_high[2]) if angle_low else (-np.pi, np.pi)
        angle_low, angle_high = (-t, -t, yaw_lo), (t, t, yaw_hi)
    return SafetyBox(low=lo or base.low, high=hi or base.high, angle_low=angle_low, angle_high=angle_high)


def robot_from_options(
    robot: str,
    box,
    task: str | None,
    seed: int,
    image_size: int,
    camera_serial: str | None,
    max_speed: float,
    resize: str | None,
):
    from rosa.robots import ROBOTS, make_robot

    if robot not in ROBOTS:
        fail(f"--robot: expected one of {ROBOTS}, got {robot!r}")
    if robot == "sim":
        from rosa.sim.envs import list_tasks

        task = task or next(iter(list_tasks()))
        return make_robot("sim", task=task, seed=seed, image_size=image_size, safety_box=box)
    from rosa.robots.widowx import RealSenseCamera, WidowXConfig

    size = parse_floats(resize, 2, "--resize")
    cfg = WidowXConfig(max_speed=max_speed, safety_box=box)
    camera = RealSenseCamera(
        serial=camera_serial, output_size=None if size is None else (int(size[0]), int(size[1]))
    )
    try:
        return make_robot("widowx", config=cfg, camera=camera)
    except BaseException:
        camera.close()  # release the camera when the arm cannot be reached
        raise


# --------------------------------------------------------------------------- rosa collect robot-states
@collect_app.command(
    "robot-states",
    epilog=example(
        "rosa collect robot-states --robot sim --task pick_place --num-samples 20 --out data/sim-robot-states",
        "rosa collect robot-states --robot widowx --num-samples 100 --dry-run",
    ),
)
@cleans_up("out")
def collect_robot_states_cmd(
    robot: str = typer.Option(..., "--robot", help=ROBOT_HELP),
    num_samples: int = typer.Option(
        100, "--num-samples", help="Random safe targets to visit.", min=1, max=1000000
    ),
    out: Path = typer.Option(
        None, "--out", help="Dataset directory (required unless --dry-run).", callback=check_out_dir
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the planned targets; do not move."),
    seed: int = typer.Option(0, help="Seed of the target sampling.", min=0, max=2147483647),
    scene: str = typer.Option("", "--scene", help="Name of the scene setup, stored with every sample."),
    p_open: float = finite_option(
        0.5, "--p-open", help="Probability that a target has the gripper open.", min=0.0, max=1.0
    ),
    home_every: int = typer.Option(
        0, "--home-every", help="Return home after this many moves (0 = never).", min=0, max=1000000
    ),
    task: str = typer.Option(None, "--task", help="Sim only: the scene's task."),
    image_size: int = typer.Option(
        128, "--image-size", help="Sim only: rendered image size.", min=96, max=336
    ),
    box_low: str = BOX_LOW_OPTION,
    box_high: str = BOX_HIGH_OPTION,
    max_tilt: float = MAX_TILT_OPTION,
    max_speed: float = MAX_SPEED_OPTION,
    camera_serial: str = CAMERA_SERIAL_OPTION,
    resize: str = RESIZE_OPTION,
) -> None:
    """Automated robot-state collection on a robot (paper Sec. 3.1): random safe targets, capped speed,
    a camera frame after settling, the measured state as label. Same dataset format as the sim states."""
    from rosa.data.store import write_dataset
    from rosa.progress import progress_bar
    from rosa.robots import RobotStatesConfig, collect_robot_states, plan_robot_states

    try:
        box = safety_box_from_options(robot, box_low, box_high, max_tilt, for_states=True)
        cfg = RobotStatesConfig(num_samples=num_samples, seed=seed, p_open=p_open, home_every=home_every)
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
        bot = robot_from_options(robot, box, task, seed, image_size, camera_serial, max_speed, resize)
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
