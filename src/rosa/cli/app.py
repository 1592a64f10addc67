"""The ``rosa`` command tree. Each stage's commands live in their own module and attach here."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

app = typer.Typer(
    name="rosa",
    help="ROSA: collect robot-state and expert data, train LLaVA-style VLAs, evaluate closed-loop, deploy.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)
sim_app = typer.Typer(help="Render scenes and run scripted experts.", no_args_is_help=True)
collect_app = typer.Typer(help="Collect expert demos and robot-state data.", no_args_is_help=True)
data_app = typer.Typer(help="Inspect, mix, import and export datasets.", no_args_is_help=True)
experiment_app = typer.Typer(help="Reproduce the paper's tables on our benchmark.", no_args_is_help=True)


@app.callback()
def _root() -> None:
    """ROSA: collect robot-state and expert data, train LLaVA-style VLAs, evaluate closed-loop, deploy."""
    # Our stages draw their own progress bars; the libraries' per-save/per-load bars only add noise.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")  # read when datasets is imported
    if "datasets" in sys.modules:
        sys.modules["datasets"].disable_progress_bars()
    import transformers  # already imported by `import rosa` (the vision tower registers with it)

    transformers.utils.logging.disable_progress_bar()
    from rosa.provenance import git_commit

    git_commit()  # cached now, so artefacts of a long job name the commit it started from, not a later one


app.add_typer(sim_app, name="sim")
app.add_typer(collect_app, name="collect")
app.add_typer(data_app, name="data")
app.add_typer(experiment_app, name="experiment")


def fail(message: str) -> None:
    """Print a clear error (no traceback) and exit with status 2."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def parse_pair(text: str, flag: str) -> tuple[float, float]:
    """``"a,b"`` -> two floats >= 0, or a ValueError naming ``flag``."""
    try:
        parts = tuple(float(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 2 or not all(p >= 0 for p in parts):
        raise ValueError(f"{flag}: expected two numbers >= 0 as 'metres,radians', got {text!r}")
    return parts  # type: ignore[return-value]


def finite_option(
    default: float | None, *flags: str, min: float | None = None, max: float | None = None, **kwargs
):
    """A float ``typer.Option`` range-checked at parse time that also refuses nan and inf (click's range
    check lets nan through, since every comparison with nan is false). A bad value exits 2 naming the flag."""
    import math

    lo, hi = min, max

    def check(value: float | None) -> float | None:
        if value is None:
            return value
        if not math.isfinite(value):
            raise typer.BadParameter(f"expected a finite number, got {value}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            want = (
                f"in [{lo:g}, {hi:g}]"
                if lo is not None and hi is not None
                else (f">= {lo:g}" if lo is not None else f"<= {hi:g}")
            )
            raise typer.BadParameter(f"expected a number {want}, got {value:g}")
        return value

    return typer.Option(default, *flags, callback=check, **kwargs)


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
