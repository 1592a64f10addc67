"""CLI commands of the data group: ``rosa data mix|export-llava|show`` (``import-lerobot`` and ``export-lerobot``
live in rosa.cli.lerobot)."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import check_out_dir, data_app, example, fail
from rosa.cli.cleanup import cleans_up, removed_if_refused
from rosa.cli.options import Fields, Flag, config_options, finite_option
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
# The Bounds options are `rosa train`'s, TrainConfig's fields, so that a run given the same decodes these tokens
# (both call rosa.data.bounds.training_bounds).
@config_options(
    TrainConfig,
    param="bounds_options",
    only=("states", "bounds", "bounds_margin", "bounds_from"),
    flags={
        "states": Flag(
            help="The robot-state dataset(s) the run mixes in on the fly (they fix the Bounds only)."
        )
    },
)
def export_llava_cmd(
    dataset: Path = typer.Argument(..., help="A rosa dataset directory."),
    out: Path = typer.Option(
        ..., "--out", help="Export directory (llava.json + images/).", callback=check_out_dir
    ),
    bins: int = typer.Option(256, help="Number of bins per dimension.", min=2, max=4096),
    bounds_options: Fields = None,  # type: ignore[assignment]  # TrainConfig's Bounds options
) -> None:
    """Export as LLaVA conversation JSON, with action tokens from the Bounds rosa train would use."""
    from rosa.data.export import BOUNDS_FILE, export_llava

    try:
        # its bar is a plain line now and then in a log file (rosa.progress)
        path = export_llava(dataset, out, bins=bins, **bounds_options.values)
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
