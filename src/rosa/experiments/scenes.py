"""Scene type and quantity of the robot-state data (paper Tab. 6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rosa.experiments.report import Report, bar_chart
from rosa.experiments.study import PAPER, Experiment, Scale, sr_cell


def _scene_configs(sc: Scale) -> list[tuple[str, int, int | None]]:
    """(scene type, our scene count, the paper's count in the same row) for every configuration."""
    paper_counts = (50, 100, 200)
    configs = [("relevant", n, paper_counts[i] if i < 3 else None) for i, n in enumerate(sc.scene_ladder)]
    return [*configs, ("irrelevant", sc.state_scenes, 100)]


def scenes(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(sc.base_demos)
    res: dict[str, Any] = {}
    configs = _scene_configs(sc)
    for kind, n, _ in configs:
        st = exp.states(kind, n, tasks=d.tasks, workspace_from=d)
        # The default relevant count is the other studies' "rosa" arm: the same name reuses its runs.
        name = "rosa" if (kind, n) == ("relevant", sc.state_scenes) else f"rosa-{kind}{n}"
        res[f"{kind}-{n}"] = exp.over_seeds(
            lambda s, st=st, name=name: exp.arm(name, d, s, ratio=0.25, states=st)
        )
        # Written after every configuration, like data-scale: a long study is readable while it runs.
        complete = len(res) == len(configs)
        result = exp.write(
            {"complete": complete, "configs": res, "paper": PAPER["scenes"]},
            _scenes_report(exp, {"configs": res}),
        )
    return result


def _scenes_report(exp: Experiment, results: dict[str, Any]) -> Report:
    sc, res = exp.scale, results["configs"]
    paper = {(t, n): v for t, n, v in PAPER["scenes"]["rows"]}
    configs = _scene_configs(sc)
    rows = [
        [kind, n, sr_cell(res[f"{kind}-{n}"]), f"{paper.get((kind, pn), '-')} ({pn} scenes)" if pn else "-"]
        for kind, n, pn in configs
        if f"{kind}-{n}" in res
    ]
    rep = Report(f"Scene type and quantity (paper Tab. 6), scale '{sc.name}'")
    if len(rows) < len(configs):
        rep.text(
            f"**Partial**: {len(rows)} of {len(configs)} configurations are done; rerun the command to "
            "finish (it resumes)."
        )
    rep.text(f"{sc.base_demos} demos per task; {sc.samples_per_scene} state samples per scene; ratio 1:4.")
    rep.table(["scene type", "# scenes", "our SR", "paper SR"], rows)
    png = bar_chart(
        [f"{kind} {n}" for kind, n, *_ in rows],
        {
            "ours": (
                [res[f"{kind}-{n}"]["sr_mean"] for kind, n, *_ in rows],
                [res[f"{kind}-{n}"]["sr_std"] for kind, n, *_ in rows],
            )
        },
        exp.out / "sr_vs_scenes.png",
        title="success against the state data's scenes (mean ± std over seeds)",
    )
    rep.image(png, "SR against the scene type and count of the state data (paper Tab. 6)")
    return rep
