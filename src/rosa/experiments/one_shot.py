"""One-shot (paper Tab. 2): one expert demo per task, with and without robot states."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from rosa.experiments.harness.report import Report, bar_chart, fmt_ms
from rosa.experiments.harness.study import PAPER, Experiment, p_cell, p_note, sr_cell


def one_shot(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(1, sc.one_shot_tasks)
    ev = replace(exp.ev, tasks=sc.one_shot_tasks)
    # Every demo trains: with one per task, the held-out validation episodes are whole tasks' only demos.
    kw = {"epochs": sc.one_shot_epochs or sc.epochs, "val_fraction": 0.0}
    base = exp.over_seeds(lambda s: exp.arm("baseline", d, s, **kw), ev)
    rosa = exp.over_seeds(lambda s: exp.arm("rosa", d, s, ratio=0.25, **kw), ev)
    # With one demo, 1:4 is only one or two state samples per task; the paper does not say which amount
    # its one-shot run used, so we also report the largest ratio the mixing admits (1:1).
    rosa_1 = exp.over_seeds(lambda s: exp.arm("rosa-r1", d, s, ratio=1.0, **kw), ev)
    res = {"baseline": base, "rosa": rosa, "rosa_ratio_1": rosa_1}
    return exp.write({**res, "paper": PAPER["one-shot"]}, one_shot_report(exp, res))


def one_shot_report(exp: Experiment, res: dict[str, Any]) -> Report:
    sc = exp.scale
    n = exp.episodes_per_seed(sc.one_shot_tasks)
    arms = (("baseline", res["baseline"]), ("ROSA 1:4", res["rosa"]), ("ROSA 1:1", res["rosa_ratio_1"]))
    rep = Report(f"One-shot (paper Tab. 2), scale '{sc.name}'")
    rep.text(
        f"One expert demo per task, {sc.one_shot_epochs or sc.epochs} epochs; every demo trains (no validation "
        "split). ROSA rows: robot-state samples at the paper's 1:4, and at 1:1."
    )
    tasks = list(sc.one_shot_tasks)
    rep.table(
        ["method", *tasks, "average", "p vs baseline"],
        [
            [
                name,
                *[fmt_ms(r["per_task"][t]["mean"], r["per_task"][t]["std"]) for t in tasks],
                sr_cell(r),
                "-" if name == "baseline" else p_cell(r, res["baseline"], n),
            ]
            for name, r in arms
        ],
    )
    rep.text(p_note())
    p = PAPER["one-shot"]
    rep.heading("Paper (RLBench)")
    rep.table(["method", *p["tasks"]], [["baseline", *p["baseline"]], ["ROSA", *p["rosa"]]])
    png = bar_chart(
        [*tasks, "average"],
        {
            name: (
                [r["per_task"][t]["mean"] for t in tasks] + [r["sr_mean"]],
                [r["per_task"][t]["std"] for t in tasks] + [r["sr_std"]],
            )
            for name, r in arms
        },
        exp.out / "sr_per_task.png",
        title="one-shot: success per task (mean ± sample std over seeds)",
    )
    rep.image(png, "One-shot success rate per task")
    return rep
