"""What an evaluation reports: per-task success rates as mean +- std over repeats, the failure reasons and the
average over tasks (:func:`summarize`, written as ``eval.json``), as Markdown (``eval.md``) and as a table on
the terminal."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from rosa.cycles import LOOP_STEPS, MAX_LOOP_PERIOD
from rosa.evaluate.config import EpisodeResult, EvalConfig
from rosa.provenance import provenance


def summarize(results: Sequence[EpisodeResult], cfg: EvalConfig) -> dict:
    per_task: dict[str, Any] = {}
    for task in cfg.tasks:
        rs = [r for r in results if r.task == task]
        rates = [100.0 * np.mean([r.success for r in rs if r.repeat == k]) for k in range(cfg.repeats)]
        per_task[task] = {
            "success_rate_mean": float(np.mean(rates)),
            "success_rate_std": float(np.std(rates)),
            "per_repeat": [float(x) for x in rates],
            "episodes": len(rs),
            "failure_reasons": dict(Counter(r.reason for r in rs if not r.success)),
            "mean_steps_success": float(np.mean([r.steps for r in rs if r.success]))
            if any(r.success for r in rs)
            else None,
            "videos": [r.video for r in rs if r.video],
        }
        if any(r.variant is not None for r in rs):
            # Held-out variants cycle within a task: the per-variant counts are what a generalisation table needs.
            per_task[task]["variants"] = {
                v: {"episodes": len(g), "successes": sum(r.success for r in g)}
                for v in dict.fromkeys(r.variant for r in rs)
                for g in [[r for r in rs if r.variant == v]]
            }
    per_repeat_avg = [
        float(np.mean([per_task[t]["per_repeat"][k] for t in cfg.tasks])) for k in range(cfg.repeats)
    ]
    return {
        "policy": cfg.policy,
        "split": cfg.split,
        "variant": cfg.variant,
        "episodes_per_task": cfg.episodes,
        "repeats": cfg.repeats,
        "max_steps": cfg.max_steps,
        "average": {
            "success_rate_mean": float(np.mean(per_repeat_avg)),
            "success_rate_std": float(np.std(per_repeat_avg)),
        },
        "tasks": per_task,
        "failure_reasons": dict(Counter(r.reason for r in results if not r.success)),
        "provenance": provenance(),
    }


def _rate(t: dict, repeats: int, pm: str) -> str:
    """A success rate with its spread over repeats; one repeat has none (its std of 0 was never measured)."""
    if repeats < 2:
        return f"{t['success_rate_mean']:.1f}"
    return f"{t['success_rate_mean']:.1f} {pm} {t['success_rate_std']:.1f}"


def _spread_note(repeats: int) -> str:
    return "mean +- std over repeats" if repeats > 1 else "one repeat, so no spread (n=1)"


def to_markdown(summary: dict) -> str:
    n = summary["repeats"]
    lines = [
        f"# Evaluation of `{summary['policy']}` (split: {summary['split']})",
        "",
        f"{summary['episodes_per_task']} episode(s) per task x {n} repeat{'s' if n != 1 else ''}, "
        f"at most {summary['max_steps']} keyframe steps each. Success rate in %, {_spread_note(n)}.",
        f"Failures that ran out their steps: `stalled` (the same action for the last {LOOP_STEPS}), `looping` (2 "
        f"to {MAX_LOOP_PERIOD} actions in turn), `max_steps` (still moving); any other reason is the env's.",
        "",
        "| task | success rate | failure reasons |",
        "|---|---|---|",
    ]
    for task, t in summary["tasks"].items():
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(t["failure_reasons"].items())) or "-"
        lines.append(f"| {task} | {_rate(t, n, '+-')} | {reasons} |")
    lines.append(f"| **average** | **{_rate(summary['average'], n, '+-')}** | |")
    return "\n".join(lines) + "\n"


def print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    n = summary["repeats"]
    table = Table(title=f"closed-loop success (%) — {summary['policy']} [{summary['split']}]")
    table.add_column("task")
    table.add_column("SR mean ± std" if n > 1 else "SR (n=1, no spread)", justify="right")
    table.add_column("failures")
    for task, t in summary["tasks"].items():
        reasons = ", ".join(f"{k}:{v}" for k, v in sorted(t["failure_reasons"].items())) or "-"
        table.add_row(task, _rate(t, n, "±"), reasons)
    table.add_row("average", _rate(summary["average"], n, "±"), "", style="bold")
    Console().print(table)
