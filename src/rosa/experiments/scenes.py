"""Scene type and quantity of the robot-state data (paper Tab. 6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rosa.experiments.harness.report import Report, bar_chart
from rosa.experiments.harness.study import PAPER, Experiment, Scale, p_cell, p_note, sr_cell


def _scene_configs(sc: Scale) -> list[tuple[str, int, int | None]]:
    """(scene type, our scene count, the paper's count in the same row) for every configuration."""
    paper_counts = (50, 100, 200)
    configs = [("relevant", n, paper_counts[i] if i < 3 else None) for i, n in enumerate(sc.scene_ladder)]
    return [*configs, ("irrelevant", sc.state_scenes, 100)]


def scenes(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(sc.base_demos)
    # The same demos without state data (the other studies' baseline runs): what every configuration must beat.
    base = exp.over_seeds(lambda s: exp.arm("baseline", d, s))
    res: dict[str, Any] = {}
    configs = _scene_configs(sc)
    per_scene = exp.samples_per_scene()
    for kind, n, _ in configs:
        st = exp.states(kind, n, tasks=d.tasks, workspace_from=d)
        # The default relevant count is the other studies' "rosa" arm: the same name reuses its runs.
        name = "rosa" if (kind, n) == ("relevant", sc.state_scenes) else f"rosa-{kind}{n}"
        res[f"{kind}-{n}"] = exp.over_seeds(
            lambda s, st=st, name=name: exp.arm(name, d, s, ratio=0.25, states=st)
        )
        # Written after every configuration, like data-scale: a long study is readable while it runs.
        complete = len(res) == len(configs)
        out = {"complete": complete, "baseline": base, "configs": res, "samples_per_scene": per_scene}
        result = exp.write({**out, "paper": PAPER["scenes"]}, scenes_report(exp, out))
    return result


def scenes_report(exp: Experiment, results: dict[str, Any]) -> Report:
    sc, res, base = exp.scale, results["configs"], results.get("baseline")
    paper = {(t, n): v for t, n, v in PAPER["scenes"]["rows"]}
    configs = _scene_configs(sc)
    n_seed = exp.episodes_per_seed()
    rows = [
        [
            kind,
            n,
            sr_cell(res[f"{kind}-{n}"]),
            p_cell(res[f"{kind}-{n}"], base, n_seed) if base else "-",
            f"{paper.get((kind, pn), '-')} ({pn} scenes)" if pn else "-",
        ]
        for kind, n, pn in configs
        if f"{kind}-{n}" in res
    ]
    done = len(rows)
    if base:  # results written before the baseline row existed have none
        rows.insert(
            0, ["none (baseline)", 0, sr_cell(base), "", f"{PAPER['ratio']['sr'][0]} (Tab. 5, ratio 0)"]
        )
    rep = Report(f"Scene type and quantity (paper Tab. 6), scale '{sc.name}'")
    if done < len(configs):
        rep.text(
            f"**Partial**: {done} of {len(configs)} configurations are done; rerun the command to "
            "finish (it resumes)."
        )
    per_scene = results.get("samples_per_scene", sc.samples_per_scene)
    rep.text(f"{sc.base_demos} demos per task; {per_scene} state samples per scene; ratio 1:4.")
    rep.table(["scene type", "# scenes", "our SR", "p vs baseline", "paper SR"], rows)
    rel, irr = res.get(f"relevant-{sc.state_scenes}"), res.get(f"irrelevant-{sc.state_scenes}")
    if rel and irr:
        rep.text(
            f"Relevant against irrelevant scenes at {sc.state_scenes} scenes: p {p_cell(rel, irr, n_seed)} "
            "(the paper: equal, 63.7 and 63.7 %)."
        )
    rep.text(p_note())
    bars = ([("baseline", base)] if base else []) + [
        (f"{kind} {n}", res[f"{kind}-{n}"]) for kind, n, _ in configs if f"{kind}-{n}" in res
    ]
    png = bar_chart(
        [name for name, _ in bars],
        {"ours": ([r["sr_mean"] for _, r in bars], [r["sr_std"] for _, r in bars])},
        exp.out / "sr_vs_scenes.png",
        title="success against the state data's scenes (mean ± sample std over seeds)",
    )
    rep.image(png, "SR against the scene type and count of the state data (paper Tab. 6)")
    return rep
