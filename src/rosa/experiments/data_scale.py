"""Data scale (paper Tab. 1 / Fig. 5): baseline, ROSA, compute-matched ROSA and Image-BC along a ladder of
demos per task."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from rosa.experiments.harness import offline as offline_errors
from rosa.experiments.harness.offline import keyframe_error_m
from rosa.experiments.harness.report import Report, line_chart
from rosa.experiments.harness.study import PAPER, Experiment, p_cell, p_note, sr_cell
from rosa.provenance import provenance

_RANDOM_INIT = ("baseline_random_init", "rosa_random_init")


def data_scale(exp: Experiment, rungs: tuple[int, ...] | None = None) -> Path:
    """Run the ladder's rungs, or only ``rungs``; rungs already in results.json with the same run keys are kept.

    The top rungs take hours, so a study can be finished over several invocations (or machines):
    ``--rungs 40`` adds one rung to the table without retraining the others.
    """

    sc = exp.scale
    todo = tuple(rungs) if rungs else sc.ladder
    bad = [n for n in todo if not isinstance(n, int) or n < 1]
    if bad or len(set(todo)) != len(todo):
        raise ValueError(
            f"data-scale rungs must be distinct positive demos-per-task counts; got {list(todo)}"
        )
    kept = _earlier_rungs(exp, exclude=todo)
    for r in kept:
        # Rungs written before they carried their sources get them from the run records; the table's footer
        # then counts every evaluation it shows, not only this invocation's.
        if "sources" not in r:
            r["sources"] = _rung_sources(exp, r)
        for x in r["sources"]:
            src = (x["git_commit"], x["cpu"])
            exp.sources[src] = exp.sources.get(src, 0) + x["evaluations"]
    held = exp.ws.demos(exp.heldout_demos())
    new: list[dict[str, Any]] = []
    out = exp.out
    for n in todo:
        d = exp.demos(n)
        first = sc.seeds[0]
        # Offline errors (seed 0) are taken as soon as each arm is trained: a study continued on another
        # machine from the run records would otherwise retrain a run just to measure it.
        base = exp.over_seeds(lambda s, d=d: exp.arm("baseline", d, s))
        offline = {"baseline": exp.offline_error(exp.arm("baseline", d, first), held)}
        rosa = exp.over_seeds(lambda s, d=d: exp.arm("rosa", d, s, ratio=0.25))
        offline["rosa"] = exp.offline_error(exp.arm("rosa", d, first, ratio=0.25), held)
        row: dict[str, Any] = {"demos_per_task": n, "baseline": base, "rosa": rosa}
        if sc.matched_rungs is None or n in sc.matched_rungs:
            row["rosa_compute_matched"] = exp.over_seeds(
                lambda s, d=d: replace(
                    exp.arm("rosa-matched", d, s, ratio=0.25),
                    max_steps=exp.steps_of(exp.arm("baseline", d, s)),
                )
            )
        if n in sc.random_init_rungs:
            row["baseline_random_init"] = exp.over_seeds(
                lambda s, d=d: exp.arm("baseline-rand", d, s, init="random")
            )
            row["rosa_random_init"] = exp.over_seeds(
                lambda s, d=d: exp.arm("rosa-rand", d, s, ratio=0.25, init="random")
            )
        if sc.imagebc:
            row["imagebc"] = exp.over_seeds(lambda s, d=d: exp.arm("imagebc", d, s, model="imagebc"))
        # Through the module: the run-key replay replaces it, as a fresh checkout has no demos to compute it from.
        row["per_task_keyframe_prior"] = offline_errors.per_task_keyframe_prior_error(exp.ws.demos(d), held)
        row["offline_error"] = offline
        row["provenance"] = provenance()  # per rung: a merged table may hold rungs from several commits
        row["sources"] = _rung_sources(exp, row)
        new.append(row)
        # Written after every rung: the top rungs take hours, and a partial table is worth reading meanwhile.
        out = _write_data_scale(exp, sorted([*kept, *new], key=lambda r: r["demos_per_task"]), kept=kept)
    return out


def _prior(rung: dict[str, Any]) -> dict[str, Any]:
    """A rung's per-task-keyframe-mean prior; rungs written before the name was made distinct call it
    ``prior_error``."""
    return rung["per_task_keyframe_prior"] if "per_task_keyframe_prior" in rung else rung["prior_error"]


def _rung_sources(exp: Experiment, rung: dict[str, Any]) -> list[dict[str, Any]]:
    """Commit and CPU of every closed-loop evaluation behind ``rung``, as the run records hold them."""
    key = exp.ws.eval_name(exp.ev)
    counts: dict[tuple[str, str], int] = {}
    for arm in rung.values():
        if not (isinstance(arm, dict) and isinstance(arm.get("runs"), list)):
            continue
        for run in arm["runs"]:
            prov = (exp.records.get(Path(run).name, key) or {}).get("provenance", {})
            src = (str(prov.get("git_commit", "unknown"))[:10], str(prov.get("cpu", "unknown")))
            counts[src] = counts.get(src, 0) + 1
    return [{"git_commit": c, "cpu": cpu, "evaluations": n} for (c, cpu), n in sorted(counts.items())]


def _earlier_rungs(exp: Experiment, exclude: tuple[int, ...]) -> list[dict[str, Any]]:
    """Rungs of an earlier results.json that this invocation does not rerun, if their runs are this config's.

    A rung is kept only when its recorded baseline and ROSA run directories are exactly the ones the
    current code and scale would train (the names are hashes of the full training config), so a changed
    recipe never mixes stale numbers into the table.
    """
    path = exp.out / "results.json"
    if not path.exists():
        return []
    try:
        earlier = json.loads(path.read_text()).get("rungs", [])
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}); move it away to start the study afresh") from e
    kept = []
    for r in earlier:
        n = r.get("demos_per_task")
        if n in exclude or not isinstance(n, int):
            continue
        d = exp.demos(n)
        want = {
            name: [exp.ws.run_dir(exp.arm(name, d, s, ratio=ratio), exp.pre).name for s in exp.scale.seeds]
            for name, ratio in (("baseline", 0.0), ("rosa", 0.25))
        }
        got = {name: [Path(p).name for p in r.get(name, {}).get("runs", [])] for name in want}
        if got == want:
            kept.append(r)
        else:
            exp.console.print(
                f"[yellow]{exp.name}: dropping rung {n} of {path}: its runs were trained with "
                "another config; rerun it with --rungs.[/]",
                highlight=False,
            )
    return kept


def _write_data_scale(
    exp: Experiment, rungs: list[dict[str, Any]], kept: list[dict[str, Any]] | None = None
) -> Path:
    complete = set(exp.scale.ladder) <= {r["demos_per_task"] for r in rungs}
    rep = data_scale_report(exp, {"rungs": rungs}, kept)
    return exp.write({"complete": complete, "rungs": rungs, "paper": PAPER["data-scale"]}, rep)


def _where_rungs_ran(rungs: list[dict[str, Any]]) -> str:
    """Where each rung's evaluations ran ("" if one invocation wrote them all and none says)."""
    where = [
        f"{r['demos_per_task']} demos/task: "
        + ", ".join(f"{x['evaluations']} at commit {x['git_commit']} on {x['cpu']}" for x in r["sources"])
        for r in rungs
        if r.get("sources")
    ]
    if where:  # a ladder may be finished over several invocations or machines: say where each rung ran
        return "Where each rung's evaluations ran: " + "; ".join(where) + "."
    # Rungs written before they carried their sources: the commit of the invocation that wrote each.
    by_commit: dict[str, list[int]] = {}
    for r in rungs:
        commit = str(r.get("provenance", {}).get("git_commit", "unknown"))[:10]
        by_commit.setdefault(commit, []).append(r["demos_per_task"])
    if len(by_commit) <= 1:
        return ""
    return (
        "The rungs were written by several invocations of this command with the same run keys: "
        + "; ".join(f"rungs {v} at commit {k}" for k, v in by_commit.items())
        + " (each rung's provenance in results.json names its machine)."
    )


def data_scale_report(
    exp: Experiment, res: dict[str, Any], kept: list[dict[str, Any]] | None = None
) -> Report:
    sc = exp.scale
    rungs = res["rungs"]
    done = [r["demos_per_task"] for r in rungs]
    complete = set(sc.ladder) <= set(done)
    rep = Report(f"Data scale (paper Tab. 1 / Fig. 5), scale '{sc.name}'")
    if not complete:
        missing = [n for n in sc.ladder if n not in done]
        rep.text(
            f"**Partial**: rungs {done} of {list(sc.ladder)} are done; rerun the command to finish (it resumes), "
            f"or add the rest with `--rungs {','.join(map(str, missing))}`."
        )
    if kept:
        rep.text(
            f"Rungs {[r['demos_per_task'] for r in kept]} come from an earlier invocation of this command with "
            "the same run keys."
        )
    where = _where_rungs_ran(rungs)
    if where:
        rep.text(where)
    rep.text(
        f"Tasks: {', '.join(sc.tasks)}; {len(sc.seeds)} training seed(s); {sc.eval_episodes} episodes per task of at most "
        f"{sc.eval_max_steps} keyframe steps; "
        f"{sc.epochs} epochs for every arm. Paper: 12 RLBench tasks, 7B model. Errors are held-out keyframe "
        "position errors (seed-0 run; one record per run, which the mechanism table reads too where its runs are "
        "these); the per-task-keyframe-mean prior predicts the training mean target at the same keyframe index of the "
        "same task."
    )
    extra = [k for k in (*_RANDOM_INIT, "imagebc") if any(k in r for r in rungs)]
    headers = ["demos/task", "baseline SR", "ROSA SR", "p ROSA > baseline", "ROSA (compute-matched)"]
    headers += [k.replace("_", " ") + " SR" for k in extra]
    headers += ["per-task-keyframe-mean prior err (cm)", "baseline err (cm)", "ROSA err (cm)"]
    rows = []
    for r in rungs:
        oe = r["offline_error"]
        rows.append(
            [
                r["demos_per_task"],
                sr_cell(r["baseline"]),
                sr_cell(r["rosa"]),
                p_cell(r["rosa"], r["baseline"]),
                sr_cell(r["rosa_compute_matched"]) if "rosa_compute_matched" in r else "-",
            ]
            + [sr_cell(r[k]) if k in r else "-" for k in extra]
            + [f"{100 * _prior(r)['mean_m']:.1f}"]
            + [f"{100 * keyframe_error_m(oe[k]):.1f}" if k in oe else "-" for k in ("baseline", "rosa")]
        )
    rep.table(headers, rows)
    rep.text(p_note())
    p = PAPER["data-scale"]
    rep.heading("Paper (RLBench, 12 tasks)")
    rep.table(
        ["demos/task", "baseline SR", "ROSA SR"],
        [[n, b, r] for n, b, r in zip(p["demos"], p["baseline"], p["rosa"], strict=True)],
    )
    png = line_chart(
        done,
        {
            "baseline": ([r["baseline"]["sr_mean"] for r in rungs], [r["baseline"]["sr_std"] for r in rungs]),
            "ROSA": ([r["rosa"]["sr_mean"] for r in rungs], [r["rosa"]["sr_std"] for r in rungs]),
        },
        exp.out / "sr_vs_demos.png",
        xlabel="expert demos per task",
        title="success vs data scale",
        logx=True,
    )
    rep.image(png, "SR against demos per task (like the paper's Fig. 5)")
    return rep
