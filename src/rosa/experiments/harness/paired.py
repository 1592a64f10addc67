"""The records of a paired closed-loop design: every arm and seed plays the same layouts, each run's outcomes are
recorded once (in the committed run records), and the analysis reads them as (seeds x layouts) success matrices."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.harness.runner import ArmSpec, EvalSpec


def cached_record(exp: Any, run: str, key: str, fn: Callable[[], Any]) -> Any:
    """A run's recorded outcome ``key``, measured by ``fn`` and recorded first if it is missing."""
    got = exp.records.get(run, key)
    if got is None:
        got = fn()
        if got is not None:  # nothing measured (e.g. no run on this machine): nothing to record
            exp.records.put(run, key, got)
    return got


def episodes_of(exp: Any, arm: ArmSpec, ev: EvalSpec) -> list[list[Any]]:
    """``[task, episode index, layout seed, success]`` of every closed-loop episode, in a fixed order: the pairing."""
    run = exp.ws.run_dir(arm, exp.pre)
    path = run / exp.ws.eval_name(ev) / "episodes.jsonl"
    rows = {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            rows[(r["task"], int(r["repeat"]), int(r["index"]))] = [r["task"], int(r["index"]), int(r["seed"]),
                                                                     bool(r["success"])]  # fmt: skip
    return [rows[k] for k in sorted(rows)]


def episodes_recorded(exp: Any, run: str, evs: Sequence[EvalSpec]) -> bool:
    """Whether run ``run``'s episodes are recorded for every evaluation of ``evs``: the run is finished, wherever its
    checkpoint is."""
    return all(exp.records.get(run, f"episodes-{exp.ws.eval_name(ev)}") is not None for ev in evs)


def run_status(exp: Any, arm: ArmSpec, evs: Sequence[EvalSpec]) -> str:
    """Where one arm's run stands, without naming any outcome (a pre-registered study is read only when complete):
    ``finished`` (its episodes recorded on every evaluation of ``evs``), ``trained``, ``training: step N of M`` or
    ``not started``."""
    run = exp.ws.run_dir(arm, exp.pre)
    if episodes_recorded(exp, run.name, evs):
        return "finished"
    if (run / "final").is_dir():
        return "trained (evaluation not recorded yet)"
    step = None
    metrics = run / "metrics.jsonl"
    if metrics.is_file():
        for line in metrics.read_text().splitlines():
            try:  # the trainer may be writing the last line
                step = int(json.loads(line).get("step", step or 0))
            except (ValueError, TypeError, AttributeError):
                continue
    if step is None:
        return "not started"
    return f"training: step {step} of {arm.max_steps}" if arm.max_steps else f"training: step {step}"


def study_statuses(
    exp: Any, seeds: Sequence[int], arms_of: Callable[[int], dict[str, ArmSpec]], evs: Sequence[EvalSpec]
) -> list[dict[str, Any]]:
    """:func:`run_status` of every arm (``arms_of(seed)``) and seed, in the study's order."""
    return [
        {
            "arm": name,
            "seed": seed,
            "run": exp.ws.run_dir(arm, exp.pre).name,
            "status": run_status(exp, arm, evs),
        }
        for seed in seeds
        for name, arm in arms_of(seed).items()
    ]


def run_bounds(run: Path) -> list[list[float]]:
    # Here, not at the top: the trainer's package loads torch, which `rosa --help` must not.
    from rosa.train.run_dir import DATA_FILE

    b = json.loads((run / DATA_FILE).read_text())["bounds"]
    return [list(b["low"]), list(b["high"])]


def success_matrix(
    per_arm: dict, name: str, seeds: list[str], key: str = "episodes"
) -> tuple[np.ndarray, list[tuple[str, int]]]:
    """(seeds x layouts) 0/1 successes of one arm and the layouts' (task, layout seed), the same order for every arm;
    ``key``: which of a seed's episode records (a study that evaluates on two task sets records each)."""
    rows, layouts = [], None
    for s in seeds:
        eps = per_arm[name]["seeds"][s][key]
        keys = [(str(e[0]), int(e[2])) for e in eps]
        if layouts is None:
            layouts = keys
        elif keys != layouts:
            raise ValueError(
                f"{name} seed {s}: played other layouts than the first seed; the pairing is broken"
            )
        rows.append([float(e[3]) for e in eps])
    return np.asarray(rows), layouts or []
