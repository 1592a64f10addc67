"""State:action ratio (paper Tab. 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rosa.experiments.harness.report import Report, bar_chart
from rosa.experiments.harness.study import PAPER, Experiment, p_cell, p_note, sr_cell


def ratio(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(sc.base_demos)
    res: dict[str, Any] = {}
    for r in PAPER["ratio"]["ratio"]:
        # 0 and the paper's 1:4 are the probe's and data-scale's own arms: same names, so their runs are reused.
        name = "baseline" if r == 0 else "rosa" if r == 0.25 else f"rosa-r{r:g}"
        out = exp.over_seeds(lambda s, r=r, name=name: exp.arm(name, d, s, ratio=r))
        res[f"{r:g}"] = out
    return exp.write({"ratios": res, "paper": PAPER["ratio"]}, ratio_report(exp, {"ratios": res}))


def ratio_report(exp: Experiment, results: dict[str, Any]) -> Report:
    sc, res = exp.scale, results["ratios"]
    n = exp.episodes_per_seed()
    paper = {f"{r:g}": v for r, v in zip(PAPER["ratio"]["ratio"], PAPER["ratio"]["sr"], strict=True)}
    rows = [
        [k, sr_cell(out), "-" if k == "0" else p_cell(out, res["0"], n), paper.get(k, "-")]
        for k, out in res.items()
    ]
    rep = Report(f"State:action ratio (paper Tab. 5), scale '{sc.name}'")
    rep.text(f"{sc.base_demos} demos per task (paper: 100), tasks {', '.join(sc.tasks)}.")
    rep.table(["state/action ratio", "our SR", "p vs ratio 0", "paper SR"], rows)
    rep.text(p_note("ratio 0 (the baseline)"))
    png = bar_chart(
        [f"{k}" for k in res],
        {"ours": ([r["sr_mean"] for r in res.values()], [r["sr_std"] for r in res.values()])},
        exp.out / "sr_vs_ratio.png",
        title="success against the state:action ratio (mean ± sample std over seeds)",
    )
    rep.image(png, "SR against the state:action ratio (paper Tab. 5)")
    return rep
