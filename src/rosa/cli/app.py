"""The ``rosa`` command tree. Each stage's commands live in their own module and attach here."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer
from typer.core import TyperGroup

# The order `rosa --help` lists the commands in: the order a newcomer runs them, not the modules' import order.
PIPELINE = (
    "tasks",
    "sim",
    "collect",
    "data",
    "pretrain",
    "train",
    "plot",
    "eval",
    "demo",
    "experiment",
    "serve",
    "run",
)
# Help text wraps at the terminal's width up to this; the option column stays narrow (click's layout), so that
# the help of a command with long flag names does not wrap at a few dozen characters.
HELP_WIDTH = 120
DISK_FULL = 1  # the exit status of a command stopped by a full disk (2 is a refused command's)


def example(*lines: str) -> str:
    """A command's ``--help`` epilog: "Example:" and command lines, kept as written (click's ``\\b``)."""
    return ("Examples:" if len(lines) > 1 else "Example:") + "\n\n\b\n" + "\n".join(f"  {ln}" for ln in lines)


class _PipelineGroup(TyperGroup):
    def list_commands(self, ctx: typer.Context) -> list[str]:
        rank = {name: i for i, name in enumerate(PIPELINE)}
        return sorted(super().list_commands(ctx), key=lambda name: rank.get(name, len(rank)))

    def invoke(self, ctx: typer.Context):
        # A full disk, in any command: one line naming the path, no traceback, and exit 1, not 2 -- it is no
        # refusal, so the command's outputs (finished and resumable work) are kept (rosa.cli.cleanup).
        from rosa.atomic import find_disk_full

        try:
            return super().invoke(ctx)
        except Exception as e:
            full = find_disk_full(e)
            if full is None or getattr(e, "exit_code", None) == 0:
                raise
            typer.secho(f"error: {full}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=DISK_FULL) from e


app = typer.Typer(
    name="rosa",
    cls=_PipelineGroup,
    help="ROSA: collect robot-state and expert data, train LLaVA-style VLAs, evaluate closed-loop, deploy.",
    epilog=example(
        "rosa tasks",
        "rosa collect demos --tasks pick_place --episodes-per-task 20 --out data/demos",
        "rosa train --data data/demos --out runs/baseline",
        "rosa eval --policy runs/baseline --tasks pick_place",
        "rosa demo    # all of it, baseline vs ROSA, in one command",
    ),
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    # Click's plain layout: flags show no metavar, and the option column is capped (see HELP_WIDTH).
    rich_markup_mode=None,
    context_settings={"max_content_width": HELP_WIDTH},
)
sim_app = typer.Typer(
    help="Render scenes and run scripted experts.",
    epilog=example("rosa sim render --task pick_place --out scene.png", "rosa sim expert --task close_jar"),
    no_args_is_help=True,
)
collect_app = typer.Typer(
    help="Collect expert demos and robot-state data.",
    epilog=example(
        "rosa collect demos --tasks pick_place --out data/demos",
        "rosa collect states --workspace-from data/demos --out data/states",
    ),
    no_args_is_help=True,
)
data_app = typer.Typer(
    help="Inspect, mix, import and export datasets.",
    epilog=example(
        "rosa data show data/demos",
        "rosa data mix --actions data/demos --states data/states --out data/mixed",
    ),
    no_args_is_help=True,
)
experiment_app = typer.Typer(
    help="Reproduce the paper's tables on our benchmark.",
    epilog=example("rosa experiment ratio --scale tiny"),
    no_args_is_help=True,
)


def _print_version(value: bool) -> None:
    if value:
        from rosa import __version__

        typer.echo(f"rosa {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_print_version, help="Print rosa's version and exit."
    ),
) -> None:
    """ROSA: collect robot-state and expert data, train LLaVA-style VLAs, evaluate closed-loop, deploy."""
    # Our stages draw their own progress bars; the libraries' per-save/per-load bars only add noise.
    # Read when the libraries are imported; a command that needs neither (rosa tasks) then never pays the
    # seconds that importing transformers costs.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")  # transformers' bars follow the hub's
    if "datasets" in sys.modules:
        sys.modules["datasets"].disable_progress_bars()
    if "transformers" in sys.modules:
        sys.modules["transformers"].utils.logging.disable_progress_bar()
    elif "huggingface_hub" in sys.modules:
        from huggingface_hub.utils import disable_progress_bars

        disable_progress_bars()
    from rosa.provenance import git_commit

    git_commit()  # cached now, so artefacts of a long job name the commit it started from, not a later one


app.add_typer(sim_app, name="sim")
app.add_typer(collect_app, name="collect")
app.add_typer(data_app, name="data")
app.add_typer(experiment_app, name="experiment")


def fail(message: str) -> None:
    """Print a clear error (no traceback) and exit with status 2.

    Called while handling a full disk, it re-raises that instead: a full disk is no refusal (see DISK_FULL)."""
    from rosa.atomic import find_disk_full

    full = find_disk_full(sys.exc_info()[1])
    if full is not None:
        raise full
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def check_out_dir(value: Path | None) -> Path | None:
    """Callback for an ``--out`` that names a directory: refused at parse time (exit 2, naming the flag) when it
    is a file, sits under a file, or its nearest existing parent is not writable, so nothing is written."""
    if value is None:
        return value
    p = Path(value)
    if p.exists() and not p.is_dir():
        raise typer.BadParameter(f"{p} is a file; expected a directory")
    parent = next((a for a in [p, *p.absolute().parents] if a.exists()), Path("/"))
    if not parent.is_dir():
        raise typer.BadParameter(f"{parent} is a file, so {p} cannot be created; expected a directory path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise typer.BadParameter(f"{parent} is not writable; expected a directory this user can write")
    return value


def parse_floats(text: str | None, n: int, what: str) -> tuple[float, ...] | None:
    """``"a,b,..."`` -> ``n`` finite floats (None stays None); anything else exits 2 naming ``what``."""
    import math

    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        fail(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    if len(vals) != n:
        fail(f"{what}: expected {n} comma-separated numbers, got {len(vals)} in {text!r}")
    if not all(math.isfinite(v) for v in vals):
        fail(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals
