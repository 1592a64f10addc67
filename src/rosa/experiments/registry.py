"""The paper's experiments by name: ``run_experiment`` runs one, ``redraw`` rewrites its table from results.json."""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from rosa.experiments.data_scale import _data_scale_report, data_scale
from rosa.experiments.one_shot import _one_shot_report, one_shot
from rosa.experiments.probe import _probe_report, probe
from rosa.experiments.ratio import _ratio_report, ratio
from rosa.experiments.scenes import _scenes_report, scenes
from rosa.experiments.study import EXPERIMENTS, Experiment, Scale, get_scale, sources_text
from rosa.experiments.unseen import _unseen_report, unseen

__all__ = ["EXPERIMENTS", "RUNNERS", "REPORTS", "redraw", "run_experiment"]

RUNNERS = {
    "data-scale": data_scale,
    "one-shot": one_shot,
    "ratio": ratio,
    "scenes": scenes,
    "probe": probe,
    "unseen": unseen,
}


REPORTS = {
    "data-scale": _data_scale_report,
    "one-shot": _one_shot_report,
    "ratio": _ratio_report,
    "scenes": _scenes_report,
    "probe": _probe_report,
    "unseen": _unseen_report,
}


def redraw(name: str, results_root: str | Path = "results", scale: str = "default") -> Path:
    """Rewrite an experiment's table and plots from its ``results.json``, training and evaluating nothing.

    For a study whose runs are gone (or took hours) when only the presentation changed. ``results.json``
    itself is left as measured; the report uses the scale recorded in it, not the current code's.
    """
    if name not in REPORTS:
        raise ValueError(f"unknown experiment {name!r}; valid: {sorted(REPORTS)}")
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
    known = {f.name for f in fields(Scale)}
    recorded = {
        k: tuple(v) if isinstance(v, list) else v for k, v in results.get("scale", {}).items() if k in known
    }
    exp.scale = replace(base, **recorded)
    try:
        report = REPORTS[name](exp, results)
    except (KeyError, IndexError, TypeError) as e:
        raise ValueError(
            f"{path} lacks what the {name} table needs ({type(e).__name__}: {e}); it may come from an "
            "older rosa: rerun the experiment instead"
        ) from e
    if results.get("sources"):
        report.text(sources_text(results))
    report.write(exp.out, stem="table")
    return exp.out


def run_experiment(
    name: str,
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    **options: Any,
) -> Path:
    """Run one experiment; ``options`` are that experiment's own (data-scale: ``rungs``)."""
    if name not in RUNNERS:
        raise ValueError(f"unknown experiment {name!r}; valid: {sorted(RUNNERS)}")
    return RUNNERS[name](Experiment(name, get_scale(scale), results_root, workers, progress), **options)
