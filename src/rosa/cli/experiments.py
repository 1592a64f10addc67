"""CLI commands of the experiments stage: ``rosa experiment <name> --scale tiny|default``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import typer

from rosa.cli.app import example, experiment_app, fail
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options
from rosa.experiments.confirmatory import SCALES as CONFIRMATORY_SCALES
from rosa.experiments.confirmatory import ConfirmatoryConfig, study_status
from rosa.experiments.confirmatory import compare_presets as compare_presets_of
from rosa.experiments.confirmatory_pilot import power_table, run_pilot
from rosa.experiments.harness.concurrent import StageFailed
from rosa.experiments.mechanism import MECHANISM_SCALES, MechanismConfig
from rosa.experiments.metaworld import SCALES as METAWORLD_SCALES
from rosa.experiments.metaworld import MetaWorldStudyConfig
from rosa.experiments.metaworld.analysis import power_table as metaworld_power_table
from rosa.experiments.metaworld.run import study_status as metaworld_status
from rosa.experiments.registry import EXPERIMENTS, ExperimentEntry, StudyRun, TableRun, redraw, run_experiment


def _run(
    name: str,
    scale: str,
    results: Path,
    workers: int,
    progress: bool,
    redraw_only: bool = False,
    **options: object,
) -> None:
    try:
        if redraw_only:
            out = redraw(name, results, scale)
        else:
            out = run_experiment(name, scale, results, workers, progress, **options)
    except (ValueError, KeyError, FileNotFoundError, StageFailed) as e:
        fail(str(e))
        return
    typer.echo((out / "table.md").read_text())


def _table_command(name: str) -> Callable[..., None]:
    """The command of a paper table with only the common options."""

    @config_options(TableRun, param="run")
    def cmd(run: Fields) -> None:
        _run(name, **_table_args(run))

    return cmd


def _table_args(run: Fields) -> dict[str, object]:
    v = run.values
    return {"scale": v["scale"], "results": Path(v["results"]), "workers": v["workers"], "progress": v["progress"],
            "redraw_only": v["redraw"]}  # fmt: skip


@config_options(TableRun, param="run")
def data_scale_cmd(
    run: Fields,
    rungs: str = typer.Option(
        "",
        help="Comma-separated demos-per-task rungs to run (default: the scale's whole "
        "ladder). Other rungs already in results.json with the same run keys are kept, so "
        "a long study can be finished over several invocations.",
    ),
) -> None:
    try:
        chosen = tuple(int(x) for x in rungs.split(",") if x.strip()) or None
    except ValueError:
        fail(f"--rungs must be comma-separated integers (demos per task), e.g. '20,40'; got {rungs!r}")
        return
    _run("data-scale", **_table_args(run), rungs=chosen)


@config_options(TableRun, param="run", exclude=("redraw",))
def all_cmd(run: Fields) -> None:
    """Run every experiment at one scale (each resumes and reuses cached stages)."""
    v = run.values
    for entry in (e for e in EXPERIMENTS if e.in_all):
        try:
            out = run_experiment(entry.name, v["scale"], Path(v["results"]), v["workers"], v["progress"])
        except (ValueError, KeyError, FileNotFoundError) as e:
            fail(f"{entry.name}: {e}")
            return
        typer.echo((out / "table.md").read_text())


def _closed_loop(arms: tuple[str, ...]) -> tuple[str, ...]:
    return () if arms == ("none",) else arms


def _given(fields: Fields) -> dict[str, object]:
    """Only what the command line set: it overrides the scale's design (the tiny scale's defaults are its own)."""
    return {k: v for k, v in fields.values.items() if k in fields.given}


_LISTS = {"tasks": Flag(split=True, repeat=False), "arms": Flag(split=True, repeat=False)}


@dataclass(frozen=True)
class _Study:
    """A study command's own options (:class:`StudyRun`), as the run takes them."""

    scale: str
    results: Path
    workers: int
    progress: bool
    finished_only: bool
    power: bool
    runs: tuple[tuple[str, int], ...] | None  # None: every arm and seed
    status: bool

    @classmethod
    def of(cls, run: Fields) -> _Study:
        v = run.values
        return cls(v["scale"], Path(v["results"]), v["workers"], v["progress"], v["finished_only"],
                   v.get("power", False), _pairs(v.get("runs")), v.get("status", False))  # fmt: skip

    def design(self, scales: dict[str, Any], given: dict[str, Any]) -> Any:
        """The scale's config with what the command line set: every value checked before anything runs."""
        if self.scale not in scales:
            raise ValueError(f"--scale: expected one of {sorted(scales)}, got {self.scale!r}")
        return replace(scales[self.scale], **given)


@config_options(StudyRun, param="run", exclude=("power", "runs", "status"))
@config_options(
    MechanismConfig, flags={**_LISTS, "closed_loop": Flag(split=True, repeat=False, convert=_closed_loop)}
)
def mechanism_cmd(run: Fields, fields: Fields) -> None:
    given = _given(fields)
    try:
        study = _Study.of(run)
        study.design(MECHANISM_SCALES, given)
    except ValueError as e:
        fail(str(e))
        return
    _run("mechanism", study.scale, study.results, study.workers, study.progress, finished_only=study.finished_only,
         **given)  # fmt: skip


@config_options(StudyRun, param="run")
@config_options(ConfirmatoryConfig, flags=_LISTS)
def confirmatory_cmd(
    run: Fields,
    fields: Fields,
    pilot: str = typer.Option(
        None,
        help="Only the pilot: ROSA seed 0 at these comma-separated step counts, held-out state error only.",
    ),
    require_pilot: bool = typer.Option(
        True,
        help="Refuse to train the study until a recorded pilot passed the manipulation check at --steps.",
    ),
    power_baseline: float = typer.Option(
        28.0,
        min=1.0,
        max=99.0,
        help="With --power: the baseline's success (%) the power is computed at (the protocol's 28; its results "
        "note recomputes it at the observed rate when that falls outside 10-60).",
    ),
    compare_presets: str = typer.Option(
        None,
        help="Train nothing: report this design's study for two comma-separated presets (e.g. 'xs,xs-vit') from "
        "their finished runs, and test the architecture hypothesis (the first preset the reference).",
    ),
) -> None:
    given = _given(fields)
    try:
        study = _Study.of(run)
        cfg = study.design(CONFIRMATORY_SCALES, given)
        if study.power:
            _print_power(power_table(cfg, p0=power_baseline / 100))
            return
        if study.status:
            _print_status(study_status(study.scale, study.results, **given))
            return
        if compare_presets:
            presets = tuple(p.strip() for p in compare_presets.split(",") if p.strip())
            out = compare_presets_of(presets, study.scale, study.results, **given)
            typer.echo((out / "table.md").read_text())
            return
        common = (study.scale, study.results, study.workers, study.progress)
        if pilot:
            out = run_pilot(_ints(pilot, "--pilot"), *common, study.finished_only, **given)
            typer.echo(out.with_suffix(".md").read_text())
            return
        gate = require_pilot and study.scale == "default"
        out = run_experiment(
            "confirmatory",
            *common,
            finished_only=study.finished_only,
            only=study.runs,
            require_pilot=gate,
            **given,
        )
    except (ValueError, KeyError, FileNotFoundError, StageFailed) as e:
        fail(str(e))
        return
    typer.echo((out / "table.md").read_text())


def _print_status(rows: list[dict]) -> None:
    typer.echo("| arm | seed | run | status |\n|---|---|---|---|")
    for r in rows:
        typer.echo(f"| {r['arm']} | {r['seed']} | {r['run']} | {r['status']} |")
    done = sum(r["status"] == "finished" for r in rows)
    typer.echo(f"\n{done} of {len(rows)} runs finished.")


def _seed_tuple(values: tuple[str, ...]) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in values)
    except ValueError:
        raise typer.BadParameter(
            f"--seeds: expected comma-separated integers, got {','.join(values)!r}"
        ) from None


@config_options(StudyRun, param="run")
@config_options(
    MetaWorldStudyConfig,
    exclude=("bounds_seeds",),  # a design constant: a pilot's runs stay the study's
    flags={
        **_LISTS,
        "held_out_tasks": Flag(split=True, repeat=False),
        "seeds": Flag(
            split=True,
            repeat=False,
            default=",".join(map(str, MetaWorldStudyConfig().seeds)),
            convert=_seed_tuple,
        ),
    },
)
def metaworld_cmd(run: Fields, fields: Fields) -> None:
    given = _given(fields)
    try:
        study = _Study.of(run)
        cfg = study.design(METAWORLD_SCALES, given)
    except ValueError as e:
        fail(str(e))
        return
    if study.power:
        _print_metaworld_power(metaworld_power_table(cfg))
        return
    if study.status:
        try:
            _print_status(metaworld_status(study.scale, study.results, **given))
        except ValueError as e:
            fail(str(e))
        return
    _run("metaworld", study.scale, study.results, study.workers, study.progress, finished_only=study.finished_only,
         only=study.runs, **given)  # fmt: skip


def _print_metaworld_power(rows: list[dict]) -> None:
    typer.echo("| baseline train / held out (%) | ROSA gain train / held out (points) | seeds | power |")
    typer.echo("|---|---|---|---|")
    for r in rows:
        p_tr, p_held, g_tr, g_held = r["scenario"]
        typer.echo(
            f"| {100 * p_tr:g} / {100 * p_held:g} | {100 * g_tr:+g} / {100 * g_held:+g} | {r['seeds']} | "
            f"{r['power']:.2f} |"
        )
    r = rows[0]
    typer.echo(
        f"\nPer seed {r['layouts_train']} training-task and {r['layouts_held']} held-out layouts; a layout's difficulty "
        f"{r['sigma_layout']:g} logit sd, a run's {r['sigma_run']:g}; {r['sims']} simulated studies per row; "
        "one-sided exact sign-flip test, p < 0.05."
    )


def _pairs(text: str | None) -> tuple[tuple[str, int], ...] | None:
    """``arm:seed,arm:seed`` as pairs (None: every pair)."""
    if not text:
        return None
    out = []
    for item in (x.strip() for x in text.split(",") if x.strip()):
        arm, _, seed = item.rpartition(":")
        if not arm or not seed.isdigit():
            raise ValueError(f"--runs: expected arm:seed pairs such as 'baseline:0', got {item!r}")
        out.append((arm, int(seed)))
    return tuple(out)


def _print_power(rows: list[dict]) -> None:
    typer.echo(
        "| layout spread (logit sd) | per-seed spread (points) | sigma_run | power at +7 | null excluded | "
        "false positive | layout sign-flip false positive |"
    )
    typer.echo("|---|---|---|---|---|---|---|")
    for r in rows:
        typer.echo(
            f"| {r['sigma_layout']:g} | {r['seed_sd']:g} | {r['sigma_run']:.3f} | {r['reject']:.2f} | "
            f"{r['exclude_under_null']:.2f} | {r['false_positive']:.3f} | {r['layout_flip_false_positive']:.3f} |"
        )


def _ints(text: str, flag: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        fail(f"{flag}: expected comma-separated integers, got {text!r}")
        raise


# The experiments with options of their own; every other entry of the table gets the paper tables' command.
_OWN_COMMANDS = {
    "data-scale": (
        data_scale_cmd,
        example("rosa experiment data-scale --scale tiny", "rosa experiment data-scale --rungs 20,40"),
    ),
    "mechanism": (
        mechanism_cmd,
        example(
            "rosa experiment mechanism --scale tiny",
            "rosa experiment mechanism --arms baseline,rosa --seeds 0",
        ),
    ),
    "confirmatory": (
        confirmatory_cmd,
        example(
            "rosa experiment confirmatory --power",
            "rosa experiment confirmatory --pilot 3000",
            "rosa experiment confirmatory --steps 6000 --state-scenes 2000 --start arm-text --runs baseline:0,rosa:0",
        ),
    ),
    "metaworld": (
        metaworld_cmd,
        example(
            "rosa experiment metaworld --power",
            "rosa experiment metaworld --seeds 0,1,2 --runs baseline:0,rosa:0,rosa-shuffled:0",
            "rosa experiment metaworld --scale tiny",
        ),
    ),
}


def _register(entry: ExperimentEntry) -> None:
    cmd, epilog = _OWN_COMMANDS.get(entry.name) or (
        _table_command(entry.name),
        example(f"rosa experiment {entry.name} --scale tiny", f"rosa experiment {entry.name} --redraw"),
    )
    experiment_app.command(entry.name, help=entry.help, epilog=epilog)(cleans_up("results")(cmd))


# The table's order, `all` after the tables it runs.
for _entry in EXPERIMENTS:
    if _entry.in_all:
        _register(_entry)
experiment_app.command("all", epilog=example("rosa experiment all --scale tiny --workers 2"))(
    cleans_up("results")(all_cmd)
)
for _entry in EXPERIMENTS:
    if not _entry.in_all:
        _register(_entry)
