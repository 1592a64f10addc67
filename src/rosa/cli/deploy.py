"""CLI commands: ``rosa serve``, ``rosa run``, ``rosa collect robot-states`` and
``rosa data import-lerobot|export-lerobot``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import typer

from rosa.cli.app import app, check_out_dir, collect_app, data_app, fail, finite_option
from rosa.robots.widowx import MAX_TOOL_SPEED

ROBOT_HELP = "Robot: 'sim' (the MuJoCo env) or 'widowx' (WidowX 250s + RealSense D435i)."


# --------------------------------------------------------------------------- shared helpers
def _floats(text: str | None, n: int, what: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        fail(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    if len(vals) != n:
        fail(f"{what}: expected {n} comma-separated numbers, got {len(vals)} in {text!r}")
    if not all(np.isfinite(vals)):
        fail(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals


def _checkpoint_info(path: str) -> dict[str, Any]:
    """What ``/health`` reports about a checkpoint: its resolved directory and model config."""
    from rosa.policy import resolve_checkpoint

    ckpt = resolve_checkpoint(path)
    info: dict[str, Any] = {"checkpoint": str(ckpt)}
    proc = ckpt / "rosa_processor.json"
    if proc.is_file():
        d = json.loads(proc.read_text())
        for k in ("model_config", "bins", "image", "provenance"):
            if k in d:
                info[k] = d[k]
    return info


def load_policy_spec(spec: str, device: str = "cpu"):
    """A run/checkpoint directory -> local policy; an ``http(s)://`` URL -> :class:`rosa.client.PolicyClient`."""
    if spec.startswith(("http://", "https://")):
        from rosa.client import PolicyClient

        client = PolicyClient(spec)
        client.health()  # fail now, not on the first step of a robot run
        return client
    from rosa.policy import load_policy

    if not Path(spec).exists():
        raise FileNotFoundError(
            f"policy: {spec} does not exist (expected a run or checkpoint directory, or a URL)"
        )
    return load_policy(spec, device=device)


def _safety_box(
    robot: str, low: str | None, high: str | None, max_tilt: float | None, for_states: bool = False
):
    """The box from the options, defaulting per robot. Sim: the controller's workspace for ``run``, and for
    state collection the data stage's :class:`rosa.data.states.WorkspaceConfig` (as ``rosa collect states``)."""
    from rosa.robots import SafetyBox

    lo, hi = _floats(low, 3, "--box-low"), _floats(high, 3, "--box-high")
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


def _make_robot(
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

    size = _floats(resize, 2, "--resize")
    cfg = WidowXConfig(max_speed=max_speed, safety_box=box)
    camera = RealSenseCamera(
        serial=camera_serial, output_size=None if size is None else (int(size[0]), int(size[1]))
    )
    try:
        return make_robot("widowx", config=cfg, camera=camera)
    except BaseException:
        camera.close()  # release the camera when the arm cannot be reached
        raise


# --------------------------------------------------------------------------- rosa serve
@app.command("serve")
def serve_cmd(
    policy: str = typer.Option(..., "--policy", help="Run or checkpoint directory to serve."),
    host: str = typer.Option("127.0.0.1", help="Interface to bind (127.0.0.1 = this machine only)."),
    port: int = typer.Option(8000, min=1, max=65535, help="TCP port."),
    device: str = typer.Option("cpu", help="Torch device for the policy, e.g. cpu or cuda."),
    max_batch: int = typer.Option(
        1, "--max-batch", min=1, max=256, help="Group up to this many concurrent requests per call."
    ),
    batch_wait_ms: float = finite_option(
        2.0, "--batch-wait-ms", min=0.0, max=1000.0, help="How long to wait to fill a batch."
    ),
    max_request_mb: float = finite_option(
        16.0, "--max-request-mb", min=0.01, max=1024.0, help="Largest accepted request body (MiB)."
    ),
    max_queue: int = typer.Option(
        64, "--max-queue", min=1, max=100_000, help="Requests held at once; more are answered 503."
    ),
    max_image_pixels: int = typer.Option(
        2048 * 2048, "--max-image-pixels", min=64, max=64 * 2**20, help="Largest decoded image (pixels)."
    ),
    max_pending_mpixels: float = finite_option(
        64.0,
        "--max-pending-mpixels",
        min=0.01,
        max=16384.0,
        help="Decoded pixels (millions) held over all requests at once; more are answered 503.",
    ),
    api_key: str = typer.Option(
        None,
        "--api-key",
        envvar="ROSA_API_KEY",
        help="Require 'Authorization: Bearer <key>' on every request (or set ROSA_API_KEY).",
    ),
    verbose_health: bool = typer.Option(
        False, "--verbose-health", help="/health also reports paths, git commit, machine and model details."
    ),
) -> None:
    """Serve a policy over HTTP: POST /act (image + instruction -> 7-DoF action), GET /health, /docs."""
    from rosa.serve.schema import Limits
    from rosa.serve.server import ServerConfig, exposure_warning, policy_warnings, serve

    try:
        request_bytes = int(max_request_mb * 1024 * 1024)
        pending = max(int(max_pending_mpixels * 1e6), max_image_pixels)
        limits = Limits(
            max_request_bytes=request_bytes,
            max_image_bytes=min(Limits.max_image_bytes, request_bytes),
            max_image_pixels=max_image_pixels,
            max_pending_pixels=pending,
            max_queue=max_queue,
            max_pending_bytes=max(Limits.max_pending_bytes, request_bytes),
        )
        cfg = ServerConfig(
            host=host,
            port=port,
            max_batch=max_batch,
            batch_wait_ms=batch_wait_ms,
            limits=limits,
            api_key=api_key,
            verbose_health=verbose_health,
        )
        # Config first: a bad flag is refused before a (slow) checkpoint load.
        pol = load_policy_spec(policy, device)
        info = _checkpoint_info(policy) if not policy.startswith("http") else {}
    except (ValueError, KeyError, FileNotFoundError) as e:
        fail(str(e))
    for w in filter(None, [exposure_warning(cfg), *policy_warnings(pol)]):
        typer.secho(f"warning: {w}", fg=typer.colors.YELLOW, err=True)
    auth = "; bearer key required" if api_key else ""
    typer.echo(f"serving {policy} on http://{host}:{port} (POST /act, GET /health, docs at /docs{auth})")
    try:
        serve(pol, cfg, source=str(policy), info=info, warn=False)
    except OSError as e:  # the port is taken or the address cannot be bound
        fail(f"--host/--port: cannot listen on {host}:{port} ({e.strerror or e})")


# --------------------------------------------------------------------------- rosa run
@app.command("run")
def run_cmd(
    robot: str = typer.Option(..., "--robot", help=ROBOT_HELP),
    policy: str = typer.Option(..., "--policy", help="Run/checkpoint directory, or the URL of `rosa serve`."),
    instruction: str = typer.Option(
        None, "--instruction", help="Language instruction (sim: default = the task's)."
    ),
    max_steps: int = typer.Option(
        25, "--max-steps", help="Keyframe steps before stopping.", min=1, max=10000
    ),
    task: str = typer.Option(None, "--task", help="Sim only: the task (default: the first benchmark task)."),
    seed: int = typer.Option(0, help="Sim only: scene seed.", min=0, max=2147483647),
    image_size: int = typer.Option(
        128, "--image-size", help="Sim only: rendered image size.", min=96, max=336
    ),
    device: str = typer.Option("cpu", help="Torch device for a local policy."),
    box_low: str = typer.Option(None, "--box-low", help="Safety box lower corner 'x,y,z' (m)."),
    box_high: str = typer.Option(None, "--box-high", help="Safety box upper corner 'x,y,z' (m)."),
    max_tilt: float = finite_option(
        None,
        "--max-tilt",
        help="Largest |roll|, |pitch| from pointing down (rad).",
        min=0.0,
        max=1.5708,
    ),
    max_speed: float = finite_option(
        0.10,
        "--max-speed",
        min=0.005,
        max=MAX_TOOL_SPEED,
        help=f"WidowX: tool speed cap (m/s, at most the hardware ceiling {MAX_TOOL_SPEED}).",
    ),
    camera_serial: str = typer.Option(None, "--camera-serial", help="WidowX: RealSense serial number."),
    resize: str = typer.Option(None, "--resize", help="WidowX: resize camera frames to 'W,H'."),
    log: Path = typer.Option(
        None, "--log", help="Write the run (states, actions, stop reason) as JSON here."
    ),
    stop_on_cycle: bool = typer.Option(
        False,
        "--stop-on-cycle",
        help="Stop once the last 6 actions repeat one action or a cycle of 2-3 (a greedy "
        "policy will not leave it).",
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Check the flags, load the policy, plan the first step and print it; never opens the arm.",
    ),
) -> None:
    """Closed-loop keyframe control; an out-of-box prediction stops the run (safety stop)."""
    from rosa.atomic import atomic_write_json
    from rosa.robots import run_policy

    try:
        box = _safety_box(robot, box_low, box_high, max_tilt)
        if robot == "widowx":
            from rosa.robots.widowx import WidowXConfig

            WidowXConfig(max_speed=max_speed, safety_box=box)  # the arm's own checks, before connecting
        pol = load_policy_spec(policy, device)
        if dry_run:
            _dry_run(robot, pol, box, instruction, task, seed, image_size, camera_serial, resize, max_speed)
            return
        bot = _make_robot(robot, box, task, seed, image_size, camera_serial, max_speed, resize)
    except (ValueError, KeyError, FileNotFoundError, ImportError, ConnectionError) as e:
        fail(str(e))
    try:
        text = instruction or getattr(bot, "instruction", None)
        if not text:
            fail("--instruction: required for this robot")
        typer.echo(f"instruction: {text!r}; safety box {box.to_dict()}")

        def show(rec) -> None:
            a = " ".join(f"{v:+.3f}" for v in rec.action)
            typer.echo(f"step {rec.step:2d}: action [{a}] {'ok' if rec.ok else 'STOP: ' + rec.reason}")

        result = run_policy(bot, pol, text, max_steps=max_steps, on_step=show, stop_on_cycle=stop_on_cycle)
    finally:
        bot.close()
    typer.echo(f"{result.stop}: {result.message}")
    if log is not None:
        atomic_write_json(log, {"robot": robot, "policy": policy, "instruction": text, "result": result})
    if result.stop in ("safety_stop", "move_failed"):
        raise typer.Exit(code=1)


def _dry_run(
    robot: str,
    pol: Any,
    box: Any,
    instruction: str | None,
    task: str | None,
    seed: int,
    image_size: int,
    camera_serial: str | None,
    resize: str | None,
    max_speed: float,
) -> None:
    """Plan the first step of ``rosa run`` and print it. Sim: the scene's first image. WidowX: one camera frame
    when the camera opens (the arm is never connected), else only the checked settings."""
    speed = f", tool speed cap {max_speed} m/s" if robot == "widowx" else ""
    typer.echo(f"dry run: safety box {box.to_dict()}{speed}; nothing moves")
    if robot == "sim":
        bot = _make_robot(robot, box, task, seed, image_size, None, max_speed, None)
        try:
            text = instruction or bot.instruction
            image, _ = bot.observe()
        finally:
            bot.close()
    else:
        from rosa.robots.widowx import RealSenseCamera

        if not instruction:
            fail("--instruction: required for this robot")
        text = instruction
        size = _floats(resize, 2, "--resize")
        try:
            camera = RealSenseCamera(
                serial=camera_serial, output_size=None if size is None else (int(size[0]), int(size[1]))
            )
        except (ImportError, RuntimeError, ConnectionError) as e:
            typer.echo(f"no camera ({str(e).splitlines()[0][:120]}): the policy was loaded but not queried")
            return
        try:
            image = camera.read()
        finally:
            camera.close()
    action = np.asarray(pol.predict(image, text), dtype=np.float32).reshape(-1)
    check = box.check(action)
    a = " ".join(f"{v:+.3f}" for v in action)
    typer.echo(f"instruction: {text!r}")
    typer.echo(
        f"planned step 0: action [{a}] {'inside the safety box' if check.ok else 'STOP: ' + check.reason}"
    )


# --------------------------------------------------------------------------- rosa collect robot-states
@collect_app.command("robot-states")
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
    box_low: str = typer.Option(None, "--box-low", help="Safety box lower corner 'x,y,z' (m)."),
    box_high: str = typer.Option(None, "--box-high", help="Safety box upper corner 'x,y,z' (m)."),
    max_tilt: float = finite_option(
        None,
        "--max-tilt",
        help="Largest |roll|, |pitch| from pointing down (rad).",
        min=0.0,
        max=1.5708,
    ),
    max_speed: float = finite_option(
        0.10,
        "--max-speed",
        min=0.005,
        max=MAX_TOOL_SPEED,
        help=f"WidowX: tool speed cap (m/s, at most the hardware ceiling {MAX_TOOL_SPEED}).",
    ),
    camera_serial: str = typer.Option(None, "--camera-serial", help="WidowX: RealSense serial number."),
    resize: str = typer.Option(None, "--resize", help="WidowX: resize camera frames to 'W,H'."),
) -> None:
    """Automated robot-state collection on a robot (paper Sec. 3.1): random safe targets, capped speed,
    a camera frame after settling, the measured state as label. Same dataset format as the sim states."""
    from tqdm import tqdm

    from rosa.data.store import write_dataset
    from rosa.robots import RobotStatesConfig, collect_robot_states, plan_robot_states

    try:
        box = _safety_box(robot, box_low, box_high, max_tilt, for_states=True)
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
        bot = _make_robot(robot, box, task, seed, image_size, camera_serial, max_speed, resize)
    except (ValueError, KeyError, ImportError) as e:
        fail(str(e))
    try:
        scene_name = scene or (f"{robot}/{getattr(bot, 'task', '')}/seed{seed}" if robot == "sim" else robot)
        bot.home()
        samples = tqdm(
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


# --------------------------------------------------------------------------- rosa data import/export-lerobot
@data_app.command("import-lerobot")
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
    gripper_key: str = typer.Option(
        None, "--gripper-key", help="Column with the gripper (default: in the pose)."
    ),
    gripper_index: int = typer.Option(
        0, "--gripper-index", help="Index of the gripper in --gripper-key.", min=0, max=4096
    ),
    gripper_threshold: float = finite_option(
        0.5,
        "--gripper-threshold",
        help="Raw value at/above which = open.",
        min=-1000000000.0,
        max=1000000000.0,
    ),
    gripper_open_low: bool = typer.Option(False, "--gripper-open-low", help="Smaller raw values mean open."),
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
    """Import a LeRobot v3 recording: keyframes cut like the sim demos -> action samples."""
    from rosa.data.lerobot import LeRobotMapping, import_lerobot
    from rosa.data.store import read_meta

    try:
        idx = tuple(int(v) for v in pose_indices.split(","))
    except ValueError:
        fail(f"--pose-indices: expected comma-separated integers, got {pose_indices!r}")
    try:
        kwargs: dict[str, Any] = {}
        if home_rpy is not None:
            kwargs["home_rpy"] = _floats(home_rpy, 3, "--home-rpy")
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


@data_app.command("export-lerobot")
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
        result = export_lerobot(
            dataset,
            out,
            ExportConfig(
                fps=fps, camera_key=camera_key, codec=codec, crf=crf, robot_type=robot_type, start_state=start
            ),
        )
    except (ValueError, KeyError) as e:
        fail(str(e))
    info = json.loads((result / "meta" / "info.json").read_text())
    typer.echo(f"wrote {result}: {info['total_frames']} frames in {info['total_episodes']} episodes")
