"""CLI commands: ``rosa serve`` and ``rosa run``."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import typer

from rosa.cli.app import app, example, fail, parse_floats
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options
from rosa.cli.robots import ROBOT_HELP, RobotOptions, robot_from_options, safety_box_from_options


# --------------------------------------------------------------------------- shared helpers
def _checkpoint_info(path: str) -> dict[str, Any]:
    """What ``/health`` reports about a checkpoint: its resolved directory and model config."""
    from rosa.model.checkpoint import resolve_checkpoint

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


# --------------------------------------------------------------------------- rosa serve
@dataclass(frozen=True)
class ServeOptions:
    """The options of ``rosa serve``, in the units an operator types (MiB, millions of pixels): the command turns
    them into :class:`rosa.serve.server.ServerConfig` and its :class:`rosa.serve.schema.Limits`, whose own checks
    run then. Defined here, not read off those, so that ``rosa --help`` does not need the serve extra."""

    host: str = "127.0.0.1"
    """Interface to bind (127.0.0.1 = this machine only)."""
    port: int = field(default=8000, metadata={"range": (1, 65535)})
    """TCP port."""
    device: str = "cpu"
    """Torch device for the policy, e.g. cpu or cuda."""
    max_batch: int = field(default=1, metadata={"range": (1, 256)})
    """Group up to this many concurrent requests per call."""
    batch_wait_ms: float = field(default=2.0, metadata={"range": (0.0, 1000.0)})
    """How long to wait to fill a batch."""
    max_request_mb: float = field(default=16.0, metadata={"range": (0.01, 1024.0)})
    """Largest accepted request body (MiB)."""
    max_queue: int = field(default=64, metadata={"range": (1, 100_000)})
    """Requests held at once; more are answered 503."""
    max_image_pixels: int = field(default=2048 * 2048, metadata={"range": (64, 64 * 2**20)})
    """Largest decoded image (pixels)."""
    max_pending_mpixels: float = field(default=64.0, metadata={"range": (0.01, 16384.0)})
    """Decoded pixels (millions) held over all requests at once; more are answered 503."""
    header_timeout_s: int = field(default=10, metadata={"range": (1, 3600)})
    """Seconds a connection has to send its request headers; then it is answered 408 and closed."""
    body_timeout_s: int = field(default=30, metadata={"range": (1, 3600)})
    """Seconds a request has to send its body; then 408."""
    max_connections_per_address: int = field(default=32, metadata={"range": (1, 100_000)})
    """Connections one client address may hold open; more are answered 503 and closed."""
    verbose_health: bool = False
    """/health also reports paths, git commit, machine and model details."""


@app.command(
    "serve",
    epilog=example(
        "rosa serve --policy runs/rosa --port 8000",
        "curl http://127.0.0.1:8000/health    # then POST /act; the API is at http://127.0.0.1:8000/docs",
    ),
)
@config_options(ServeOptions, param="options", flags={"verbose_health": Flag(decls=("--verbose-health",))})
def serve_cmd(
    policy: str = typer.Option(..., "--policy", help="Run or checkpoint directory to serve."),
    options: Fields = None,  # type: ignore[assignment]  # the ServeOptions
    api_key: str = typer.Option(
        None,
        "--api-key",
        envvar="ROSA_API_KEY",
        help="Require 'Authorization: Bearer <key>' on every request (or set ROSA_API_KEY).",
    ),
) -> None:
    """Serve a policy over HTTP: POST /act (image + instruction -> 7-DoF action), GET /health, /docs."""
    from rosa.serve.config import ServerConfig, exposure_warning
    from rosa.serve.introspection import policy_warnings
    from rosa.serve.schema import Limits
    from rosa.serve.server import serve

    o = ServeOptions(**options.values)
    host, port = o.host, o.port
    try:
        request_bytes = int(o.max_request_mb * 1024 * 1024)
        pending = max(int(o.max_pending_mpixels * 1e6), o.max_image_pixels)
        limits = Limits(
            max_request_bytes=request_bytes,
            max_image_bytes=min(Limits.max_image_bytes, request_bytes),
            max_image_pixels=o.max_image_pixels,
            max_pending_pixels=pending,
            max_queue=o.max_queue,
            max_pending_bytes=max(Limits.max_pending_bytes, request_bytes),
            header_timeout_s=o.header_timeout_s,
            body_timeout_s=o.body_timeout_s,
            max_connections_per_address=o.max_connections_per_address,
        )
        cfg = ServerConfig(
            host=host,
            port=port,
            max_batch=o.max_batch,
            batch_wait_ms=o.batch_wait_ms,
            limits=limits,
            api_key=api_key,
            verbose_health=o.verbose_health,
        )
        # Config first: a bad flag is refused before a (slow) checkpoint load.
        pol = load_policy_spec(policy, o.device)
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
@app.command(
    "run",
    epilog=example(
        "rosa run --robot sim --policy runs/rosa --task pick_place --log run.json",
        "rosa run --robot widowx --policy http://gpu-box:8000 --instruction 'put the banana in the bowl' --dry-run",
    ),
)
@cleans_up("log")
@config_options(RobotOptions, param="hardware")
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
    hardware: Fields = None,  # type: ignore[assignment]  # the RobotOptions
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

    hw = RobotOptions(**hardware.values)
    try:
        box = safety_box_from_options(robot, hw.box_low, hw.box_high, hw.max_tilt)
        if robot == "widowx":
            from rosa.robots.widowx import WidowXConfig

            WidowXConfig(max_speed=hw.max_speed, safety_box=box)  # the arm's own checks, before connecting
        pol = load_policy_spec(policy, device)
        if dry_run:
            _dry_run(
                robot,
                pol,
                box,
                instruction,
                task,
                seed,
                image_size,
                hw.camera_serial,
                hw.resize,
                hw.max_speed,
            )
            return
        bot = robot_from_options(
            robot, box, task, seed, image_size, hw.camera_serial, hw.max_speed, hw.resize
        )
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
        bot = robot_from_options(robot, box, task, seed, image_size, None, max_speed, None)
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
        size = parse_floats(resize, 2, "--resize")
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
