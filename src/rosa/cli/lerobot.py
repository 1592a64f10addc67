"""CLI commands: ``rosa data import-lerobot`` and ``rosa data export-lerobot``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from rosa.cli.app import check_out_dir, data_app, example, fail, parse_floats
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import finite_option

if TYPE_CHECKING:
    from rosa.data.lerobot import KinematicsMapping


def _ints(text: str, flag: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        fail(f"{flag}: expected comma-separated integers, got {text!r}")


# import-lerobot's options for the gripper and for joint-space recordings, named as its parameters: typer reads
# each as its parameter's default, so the command's signature lists them in one line each.
_GRIPPER_OPTIONS = {
    "gripper_key": typer.Option(
        None, "--gripper-key", help="Column with the gripper (default: in the pose)."
    ),
    "gripper_index": typer.Option(
        None,
        "--gripper-index",
        help="Index of the gripper in --gripper-key (default 0), or with --robot-model in --pose-key.",
        min=0,
        max=4096,
    ),
    "gripper_threshold": finite_option(
        0.5,
        "--gripper-threshold",
        help="Raw value at/above which = open.",
        min=-1000000000.0,
        max=1000000000.0,
    ),
    "gripper_open_low": typer.Option(False, "--gripper-open-low", help="Smaller raw values mean open."),
    "gripper_range": typer.Option(
        None,
        "--gripper-range",
        help="Raw gripper readings 'open,closed' (replaces --gripper-threshold: open above halfway).",
    ),
}
_KINEMATICS_OPTIONS = {
    "robot_model": typer.Option(
        None,
        "--robot-model",
        help="Joint-space data: an MJCF or URDF robot model; the end-effector pose is its forward kinematics "
        "of the joint values in --pose-key.",
    ),
    "ee_site": typer.Option(None, "--ee-site", help="With --robot-model: the end-effector site."),
    "ee_body": typer.Option(None, "--ee-body", help="With --robot-model: the end-effector body."),
    "joints": typer.Option(
        None,
        "--joints",
        help="With --robot-model: model joints 'a,b,c' of the joint values, in column order "
        "(default: the model's hinge/slide joints).",
    ),
    "joint_indices": typer.Option(
        None,
        "--joint-indices",
        help="With --robot-model: indices of the joint values in --pose-key (default: all but the gripper's).",
    ),
    "joint_units": typer.Option("rad", "--joint-units", help="With --robot-model: rad or deg (hinges)."),
}


def _check_kinematics_flags(
    robot_model: Path | None,
    ee_site: str | None,
    ee_body: str | None,
    joints: str | None,
    joint_indices: str | None,
    gripper_index: int | None,
    gripper_key: str | None,
) -> None:
    """The joint-space options come together: each only with --robot-model, which needs exactly one end-effector
    frame and the gripper's index."""
    fk_flags = {
        "--ee-site": ee_site,
        "--ee-body": ee_body,
        "--joints": joints,
        "--joint-indices": joint_indices,
    }
    if robot_model is None and any(v is not None for v in fk_flags.values()):
        given = [k for k, v in fk_flags.items() if v is not None]
        fail(f"{', '.join(given)}: only with --robot-model (the robot model to compute the pose with)")
    if robot_model is not None and (ee_site is None) == (ee_body is None):
        fail("--ee-site/--ee-body: expected exactly one with --robot-model (the end-effector frame)")
    if robot_model is not None and gripper_index is None and gripper_key is None:
        fail("--gripper-index: required with --robot-model (the gripper's index in --pose-key)")


def _kinematics(
    robot_model: Path,
    ee_site: str | None,
    ee_body: str | None,
    joints: str | None,
    joint_indices: str | None,
    joint_units: str,
) -> KinematicsMapping:
    """The :class:`rosa.data.lerobot.KinematicsMapping` of the joint-space options."""
    # Here, not at the top: rosa.data.lerobot brings datasets, which `rosa --help` must not load.
    from rosa.data.lerobot import KinematicsMapping

    return KinematicsMapping(
        robot_model=str(robot_model),
        ee_site=ee_site,
        ee_body=ee_body,
        joints=tuple(j.strip() for j in joints.split(",")) if joints else (),
        joint_indices=_ints(joint_indices, "--joint-indices") if joint_indices else (),
        joint_units=joint_units,
    )


# --------------------------------------------------------------------------- rosa data import/export-lerobot
@data_app.command(
    "import-lerobot",
    epilog=example(
        "rosa data import-lerobot recordings/pick --camera observation.images.front --out data/real",
        "rosa data import-lerobot recordings/so101 --robot-model so101.xml --ee-site gripper --gripper-index 5 "
        "--out data/so101",
    ),
)
@cleans_up("out")
def import_lerobot_cmd(
    path: Path = typer.Argument(..., help="A LeRobotDataset v3 directory."),
    out: Path = typer.Option(..., "--out", help="rosa dataset directory to write.", callback=check_out_dir),
    camera: str = typer.Option(None, "--camera", help="Camera key, e.g. observation.images.front."),
    pose_key: str = typer.Option(
        "observation.state", "--pose-key", help="Column with the end-effector pose."
    ),
    pose_indices: str = typer.Option(
        "0,1,2,3,4,5,6", "--pose-indices", help="Indices of x,y,z,roll,pitch,yaw[,gripper] in --pose-key."
    ),
    gripper_key: str = _GRIPPER_OPTIONS["gripper_key"],
    gripper_index: int = _GRIPPER_OPTIONS["gripper_index"],
    gripper_threshold: float = _GRIPPER_OPTIONS["gripper_threshold"],
    gripper_open_low: bool = _GRIPPER_OPTIONS["gripper_open_low"],
    gripper_range: str = _GRIPPER_OPTIONS["gripper_range"],
    robot_model: Path = _KINEMATICS_OPTIONS["robot_model"],
    ee_site: str = _KINEMATICS_OPTIONS["ee_site"],
    ee_body: str = _KINEMATICS_OPTIONS["ee_body"],
    joints: str = _KINEMATICS_OPTIONS["joints"],
    joint_indices: str = _KINEMATICS_OPTIONS["joint_indices"],
    joint_units: str = _KINEMATICS_OPTIONS["joint_units"],
    orientation: str = typer.Option(
        "rosa", help="rosa (relative to pointing-down home) or ee (raw ee Euler)."
    ),
    home_rpy: str = typer.Option(
        None, "--home-rpy", help="With --orientation ee: ee roll,pitch,yaw at home."
    ),
    layout: str = typer.Option("auto", help="auto, dense (cut keyframes) or samples (frames are samples)."),
    task: str = typer.Option("", "--task", help="Task name for the samples (default: the directory name)."),
    eps: float = finite_option(
        None, "--eps", help="Keyframe stillness threshold (m, default as for sim).", min=1e-09, max=1.0
    ),
    fold_gripper: bool = typer.Option(
        True,
        "--fold-gripper/--no-fold-gripper",
        help="Fold gripper-only keyframes into the move before them, as for sim demos (the robot moves, then grips).",
    ),
) -> None:
    """Import a LeRobot v3 recording: keyframes cut like the sim demos -> action samples. A joint-space
    recording (SO-100/101, ALOHA, Koch) needs --robot-model, --ee-site or --ee-body, and --gripper-index."""
    from rosa.data.lerobot import LeRobotMapping, import_lerobot  # datasets: not at `rosa --help`
    from rosa.data.store import read_meta

    idx = _ints(pose_indices, "--pose-indices")
    _check_kinematics_flags(robot_model, ee_site, ee_body, joints, joint_indices, gripper_index, gripper_key)
    try:
        kwargs: dict[str, Any] = {}
        if home_rpy is not None:
            kwargs["home_rpy"] = parse_floats(home_rpy, 3, "--home-rpy")
        if gripper_range is not None:
            kwargs["gripper_range"] = parse_floats(gripper_range, 2, "--gripper-range")
        if robot_model is not None:
            kwargs["kinematics"] = _kinematics(
                robot_model, ee_site, ee_body, joints, joint_indices, joint_units
            )
        mapping = LeRobotMapping(
            camera_key=camera,
            pose_key=pose_key,
            pose_indices=idx,
            gripper_key=gripper_key,
            gripper_index=gripper_index,
            gripper_threshold=gripper_threshold,
            gripper_open_high=not gripper_open_low,
            orientation=orientation,
            layout=layout,
            task=task,
            eps=eps,
            fold_gripper=fold_gripper,
            **kwargs,
        )
        result = import_lerobot(path, out, mapping)
    except (ValueError, KeyError) as e:
        fail(str(e))
    c = read_meta(result)["counts"]
    typer.echo(f"wrote {result}: {c['num_samples']} samples {c['by_kind']}")


@data_app.command(
    "export-lerobot", epilog=example("rosa data export-lerobot data/demos --out exports/lerobot --fps 10")
)
@cleans_up("out")
def export_lerobot_cmd(
    dataset: Path = typer.Argument(..., help="A rosa dataset directory."),
    out: Path = typer.Option(
        ..., "--out", help="LeRobotDataset v3 directory to write.", callback=check_out_dir
    ),
    fps: int = typer.Option(10, help="Frame rate written to the dataset and video.", min=1, max=1000),
    camera_key: str = typer.Option("observation.images.front", "--camera-key"),
    codec: str = typer.Option("libx264", help="Video encoder: libx264, hevc or libsvtav1."),
    crf: int = typer.Option(18, help="Video quality (lower = better).", min=0, max=63),
    robot_type: str = typer.Option("", "--robot-type", help="robot_type in info.json."),
    start_state: str = typer.Option(
        "home",
        "--start-state",
        help="The robot's pose at each episode's step 0, for observation.state: home (rosa's simulator), "
        "unknown, or 7 comma-separated numbers x,y,z,roll,pitch,yaw,gripper.",
    ),
) -> None:
    """Export a rosa dataset as a LeRobotDataset v3 (one frame per sample; `import-lerobot` reads it back)."""
    from rosa.data.lerobot import SIM_START_STATE, ExportConfig, export_lerobot

    try:
        if start_state == "home":
            start: tuple[float, ...] | None = SIM_START_STATE
        elif start_state == "unknown":
            start = None
        else:
            try:
                start = tuple(float(x) for x in start_state.split(","))
            except ValueError:
                raise ValueError(
                    f"--start-state: expected home, unknown or 7 comma-separated numbers, got {start_state!r}"
                ) from None
        cfg = ExportConfig(
            fps=fps, camera_key=camera_key, codec=codec, crf=crf, robot_type=robot_type, start_state=start
        )
        result = export_lerobot(dataset, out, cfg)
    except (ValueError, KeyError) as e:
        fail(str(e))
    info = json.loads((result / "meta" / "info.json").read_text())
    typer.echo(f"wrote {result}: {info['total_frames']} frames in {info['total_episodes']} episodes")
