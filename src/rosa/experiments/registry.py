"""The experiments of ``rosa experiment``, in one table: what each is called, what configures it, how it runs, how
its table is redrawn, and its help text.

The CLI (``rosa experiment <name>`` and ``rosa experiment --help``), ``rosa experiment all`` and the docs' list of
experiments all read :data:`EXPERIMENTS`; an experiment added here appears in each of them. The modules beside this
one are the experiments' definitions; the plumbing they share lives in :mod:`rosa.experiments.harness`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rosa.experiments import confirmatory, data_scale, mechanism, one_shot, probe, ratio, scenes, unseen
from rosa.experiments.harness.report import Report
from rosa.experiments.harness.study import Experiment, Scale, get_scale, recorded_fields, sources_text
from rosa.experiments.metaworld import MetaWorldStudyConfig, run_metaworld_study

__all__ = [
    "EXPERIMENTS",
    "ExperimentEntry",
    "StudyRun",
    "TableRun",
    "commands_table",
    "get_experiment",
    "redraw",
    "run_experiment",
]


@dataclass(frozen=True)
class ExperimentEntry:
    """One experiment: ``run(scale, results_root, workers, progress, **options)`` returns its output directory;
    ``report(exp, results)`` rebuilds its table from its results.json (None: only a run writes it)."""

    name: str
    config: type  # the frozen dataclass its scales are made of
    run: Callable[..., Path]
    report: Callable[[Experiment, dict[str, Any]], Report] | None
    help: str
    # Whether `rosa experiment all` runs it: the paper's tables. The mechanism and confirmatory studies are run
    # on their own, with their own options (and the confirmatory study only after its pilot passed).
    in_all: bool = True


@dataclass(frozen=True)
class _Run:
    """The options every ``rosa experiment`` command has."""

    scale: str = "default"
    """The scale to run."""
    results: str = field(default="results", metadata={"path": True})
    """Results root: writes RESULTS/<experiment>[-scale]/, caches every stage in RESULTS/work[-scale]/ and records
    finished runs' outcomes in RESULTS/run-records[-scale].json (commit it to continue a study elsewhere)."""
    workers: int = field(default=2, metadata={"range": (1, 256)})
    """Worker processes for collection and evaluation."""
    progress: bool = True
    """Show progress bars."""


@dataclass(frozen=True)
class TableRun(_Run):
    """How ``rosa experiment <table>`` runs one of the paper's tables (its command's options)."""

    scale: str = "default"
    """'tiny' (minutes, used by tests), 'default' (hours on 2 cores) or 'wide-vlm' (the default from a VLM that also
    knows the held-out variants' objects)."""
    redraw: bool = False
    """Only rewrite the table and plots from the existing results.json; train and evaluate nothing."""


@dataclass(frozen=True)
class StudyRun(_Run):
    """How ``rosa experiment <study>`` runs a study with a design of its own (mechanism, confirmatory, metaworld):
    the command's options beside the study config's fields."""

    scale: str = "default"
    """'default' (the study's design; a pre-registered study's is its protocol's) or 'tiny' (minutes, tests)."""
    finished_only: bool = False
    """Train and evaluate nothing: report the finished runs and name what is missing."""
    power: bool = False
    """Only print the design's power calculation (simulated; no training)."""
    runs: str | None = None
    """Only train and evaluate these comma-separated arm:seed pairs, e.g. 'baseline:0,rosa:0' (one process or machine
    each), in the study's order (seed by seed, arms in order), not the list's; the report covers every finished pair."""
    status: bool = False
    """Only list every arm:seed run and where it stands (finished, training at step N, not started), showing no
    outcome: a running pre-registered study followed without being looked at."""


def _paper_table(
    name: str,
    study: Callable[..., Path],
    report: Callable[..., Report],
    help: str,
) -> ExperimentEntry:
    """An entry for a paper table: ``study(exp, **options)`` on the named :class:`Scale`."""

    def run(
        scale: str = "default",
        results_root: str | Path = "results",
        workers: int = 2,
        progress: bool = True,
        **options: Any,
    ) -> Path:
        return study(Experiment(name, get_scale(scale), results_root, workers, progress), **options)

    return ExperimentEntry(name, Scale, run, report, help)


# In the order `rosa experiment all` runs them: later tables reuse the earlier ones' runs.
EXPERIMENTS: tuple[ExperimentEntry, ...] = (
    _paper_table(
        "data-scale",
        data_scale.data_scale,
        data_scale.data_scale_report,
        "Baseline vs ROSA at several demos-per-task counts (paper Tab. 1 / Fig. 5).",
    ),
    _paper_table(
        "one-shot",
        one_shot.one_shot,
        one_shot.one_shot_report,
        "One expert demo per task, with and without state data (paper Tab. 2).",
    ),
    _paper_table(
        "ratio", ratio.ratio, ratio.ratio_report, "State:action ratios 0, 1/8, 1/4, 1/2 (paper Tab. 5)."
    ),
    _paper_table(
        "scenes",
        scenes.scenes,
        scenes.scenes_report,
        "Relevant scenes at several counts vs irrelevant scenes (paper Tab. 6).",
    ),
    _paper_table(
        "probe",
        probe.probe,
        probe.probe_report,
        "Linear probe of 3D understanding: prior, untrained, VLM, baseline, ROSA, shuffled control (paper Tab. 7).",
    ),
    _paper_table(
        "unseen",
        unseen.unseen,
        unseen.unseen_report,
        "Trained on the training variants, evaluated on every held-out variant (paper Tab. 4).",
    ),
    ExperimentEntry(
        "mechanism",
        mechanism.MechanismConfig,
        mechanism.run_mechanism,
        mechanism.redraw_report,
        "Baseline, ROSA 1:4 and 1:1, shuffled-label and compute-matched controls on the same demos and bounds.",
        in_all=False,
    ),
    ExperimentEntry(
        "confirmatory",
        confirmatory.ConfirmatoryConfig,
        confirmatory.run_confirmatory,
        None,
        "Baseline vs ROSA 1:4 vs shuffled-label ROSA: the pre-registered, powered test of the central claim.\n\n"
        "Start with the power calculation, then the pilot (the examples below, in that order).",
        in_all=False,
    ),
    ExperimentEntry(
        "metaworld",
        MetaWorldStudyConfig,
        run_metaworld_study,
        None,
        "Baseline vs ROSA 1:4 vs shuffled-label ROSA on Meta-World: is ROSA's gain larger on the held-out tasks?\n\n"
        "Needs the metaworld package. Start with the power calculation, then a 3-seed pilot.",
        in_all=False,
    ),
)

_BY_NAME = {e.name: e for e in EXPERIMENTS}


def get_experiment(name: str) -> ExperimentEntry:
    """The table's entry ``name``."""
    if name not in _BY_NAME:
        raise ValueError(f"unknown experiment {name!r}; valid: {sorted(_BY_NAME)}")
    return _BY_NAME[name]


def commands_table() -> str:
    """The Markdown table of ``rosa experiment``'s commands, in the CLI's order, as docs/experiments.md shows it
    (a test keeps the page's copy current)."""
    tables = [e for e in EXPERIMENTS if e.in_all]
    rows = [f"| `rosa experiment {e.name}` | {e.help.split(chr(10))[0]} |" for e in tables]
    rows.append("| `rosa experiment all` | Every table above, one after another, at one scale. |")
    rows += [
        f"| `rosa experiment {e.name}` | {e.help.split(chr(10))[0]} |" for e in EXPERIMENTS if not e.in_all
    ]
    return "\n".join(["| command | what it runs |", "|---|---|", *rows])


def run_experiment(
    name: str,
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    **options: Any,
) -> Path:
    """Run one experiment; ``options`` are that experiment's own (data-scale: ``rungs``)."""
    return get_experiment(name).run(scale, results_root, workers, progress, **options)


def redraw(name: str, results_root: str | Path = "results", scale: str = "default") -> Path:
    """Rewrite an experiment's table and plots from its ``results.json``, training and evaluating nothing.

    For a study whose runs are gone (or took hours) when only the presentation changed. ``results.json``
    itself is left as measured; the report uses the scale recorded in it, not the current code's.
    """
    entry = get_experiment(name)
    if entry.report is None:
        raise ValueError(f"experiment {name!r} cannot be redrawn: only a run writes its table")
    base = get_scale(scale)
    exp = Experiment(name, base, results_root, workers=1, progress=False)
    path = exp.out / "results.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: run `rosa experiment {name} --scale {scale}` first")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e})") from e
    if not isinstance(results, dict) or results.get("experiment") != name:
        raise ValueError(f"{path} is not a results.json of the {name!r} experiment")
    exp.scale = replace(base, **recorded_fields(Scale, results.get("scale", {})))
    try:
        report = entry.report(exp, results)
    except (KeyError, IndexError, TypeError) as e:
        raise ValueError(
            f"{path} lacks what the {name} table needs ({type(e).__name__}: {e}); it may come from an "
            "older rosa: rerun the experiment instead"
        ) from e
    if results.get("sources"):
        report.text(sources_text(results))
    report.write(exp.out, stem="table")
    return exp.out
