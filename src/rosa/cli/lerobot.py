"""CLI commands: ``rosa data import-lerobot`` and ``rosa data export-lerobot``.

Their options are generated from :class:`rosa.data.lerobot.LeRobotMapping` (with its
:class:`~rosa.data.lerobot.KinematicsMapping` for joint-space recordings) and
:class:`rosa.data.lerobot.ExportConfig`.
"""

from __future__ import annotations

import dataclasses
import json
import operator
from pathlib import Path

import typer

from rosa.cli.app import check_out_dir, data_app, example, fail, parse_floats
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options, flag_name
from rosa.data.lerobot import (
    SIM_START_STATE,
    ExportConfig,
    KinematicsMapping,
    LeRobotMapping,
    export_lerobot,
    import_lerobot,
)

_MAPPING_FIELDS = tuple(f.name for f in dataclasses.fields(LeRobotMapping))
_KINEMATICS_AT = _MAPPING_FIELDS.index("kinematics")
# kinematics: given by KinematicsMapping's own options, listed where the field stands; merge_duplicates and
# settle_gripper: fixed as for the sim demos, so that imported and simulated demos are cut alike.
MAPPING_FIELDS_NOT_IN_CLI = ("kinematics", "merge_duplicates", "settle_gripper")
_MAPPING_FLAGS = {
    "camera_key": Flag(decls=("--camera",)),
    "gripper_open_high": Flag(
        decls=("--gripper-open-low",),
        default=False,
        help="Smaller raw values mean open.",
        convert=operator.not_,
    ),
    # Raw readings and angles of any sign: the generated pair option takes numbers >= 0 only.
    "gripper_range": Flag(parse=lambda text: parse_floats(text, 2, "--gripper-range")),
    "home_rpy": Flag(parse=lambda text: parse_floats(text, 3, "--home-rpy")),
}
# gop: lerobot's own keyframe interval, so that an export decodes as lerobot's datasets do.
EXPORT_FIELDS_NOT_IN_CLI = ("gop",)
# The joint-space options: each only with --robot-model.
_WITH_ROBOT_MODEL = ("ee_site", "ee_body", "joints", "joint_indices")


def _kinematics(joint_space: Fields, pose: Fields) -> KinematicsMapping | None:
    """The joint-space options come together: each only with --robot-model, which needs exactly one end-effector
    frame and the gripper's index. None without --robot-model (the recording holds the pose itself)."""
    v = joint_space.values
    if v["robot_model"] is None:
        given = [flag_name(n) for n in _WITH_ROBOT_MODEL if n in joint_space.given]
        if given:
            fail(f"{', '.join(given)}: only with --robot-model (the robot model to compute the pose with)")
        return None
    if (v["ee_site"] is None) == (v["ee_body"] is None):
        fail("--ee-site/--ee-body: expected exactly one with --robot-model (the end-effector frame)")
    if pose.values["gripper_index"] is None and pose.values["gripper_key"] is None:
        fail("--gripper-index: required with --robot-model (the gripper's index in --pose-key)")
    return KinematicsMapping(**v)


def _start_state(text: str) -> tuple[float, ...] | None:
    """``--start-state``: home (the simulator's start pose), unknown (None), or the pose's numbers."""
    if text == "home":
        return SIM_START_STATE
    if text == "unknown":
        return None
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        fail(f"--start-state: expected home, unknown or 7 comma-separated numbers, got {text!r}")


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
@config_options(LeRobotMapping, param="pose", only=_MAPPING_FIELDS[:_KINEMATICS_AT], flags=_MAPPING_FLAGS)
@config_options(
    KinematicsMapping,
    param="joint_space",
    flags={"robot_model": Flag(default=None), "joints": Flag(split=True, repeat=False)},
)
@config_options(
    LeRobotMapping,
    param="rest",
    only=tuple(n for n in _MAPPING_FIELDS[_KINEMATICS_AT:] if n not in MAPPING_FIELDS_NOT_IN_CLI),
    flags=_MAPPING_FLAGS,
)
def import_lerobot_cmd(
    path: Path = typer.Argument(..., help="A LeRobotDataset v3 directory."),
    out: Path = typer.Option(..., "--out", help="rosa dataset directory to write.", callback=check_out_dir),
    pose: Fields = None,  # type: ignore[assignment]  # the LeRobotMapping options before its kinematics
    joint_space: Fields = None,  # type: ignore[assignment]  # the KinematicsMapping options
    rest: Fields = None,  # type: ignore[assignment]  # the LeRobotMapping options after its kinematics
) -> None:
    """Import a LeRobot v3 recording: keyframes cut like the sim demos -> action samples. A joint-space
    recording (SO-100/101, ALOHA, Koch) needs --robot-model, --ee-site or --ee-body, and --gripper-index."""
    from rosa.data.store import read_meta  # datasets: not at `rosa --help`

    try:
        kinematics = _kinematics(joint_space, pose)
        mapping = LeRobotMapping(**pose.values, **rest.values, kinematics=kinematics)
        result = import_lerobot(path, out, mapping)
    except (ValueError, KeyError) as e:
        fail(str(e))
    c = read_meta(result)["counts"]
    typer.echo(f"wrote {result}: {c['num_samples']} samples {c['by_kind']}")


@data_app.command(
    "export-lerobot", epilog=example("rosa data export-lerobot data/demos --out exports/lerobot --fps 10")
)
@cleans_up("out")
@config_options(
    ExportConfig,
    exclude=EXPORT_FIELDS_NOT_IN_CLI,
    flags={
        "start_state": Flag(
            default="home",
            help="The robot's pose at each episode's step 0, for observation.state: home (rosa's simulator), "
            "unknown, or 7 comma-separated numbers x,y,z,roll,pitch,yaw,gripper.",
            parse=_start_state,
        )
    },
)
def export_lerobot_cmd(
    dataset: Path = typer.Argument(..., help="A rosa dataset directory."),
    out: Path = typer.Option(
        ..., "--out", help="LeRobotDataset v3 directory to write.", callback=check_out_dir
    ),
    fields: Fields = None,  # type: ignore[assignment]  # the ExportConfig options
) -> None:
    """Export a rosa dataset as a LeRobotDataset v3 (one frame per sample; `import-lerobot` reads it back)."""
    try:
        result = export_lerobot(dataset, out, ExportConfig(**fields.values))
    except (ValueError, KeyError) as e:
        fail(str(e))
    info = json.loads((result / "meta" / "info.json").read_text())
    typer.echo(f"wrote {result}: {info['total_frames']} frames in {info['total_episodes']} episodes")
