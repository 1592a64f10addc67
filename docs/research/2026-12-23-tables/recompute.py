"""Recompute the committed tables' spreads, names and offline errors from what results/ already holds.

Run once from the repository root (``.venv/bin/python docs/research/2026-12-23-tables/recompute.py``), then
``rosa experiment <name> --redraw`` for each closed-loop table. The trained runs (results/work) are gone, so nothing is
retrained or re-evaluated; every number comes from results/*/results.json and results/run-records*.json:

* every "± std" over seeds becomes the sample std (ddof=1) of the per-seed values stored beside it (per-task spreads:
  of each seed's per-task success in that seed's recorded evaluation; None where there is one value);
* the data-scale rungs' held-out keyframe errors are re-read through ``recorded_keyframe_error`` (one record per run,
  the ``keyframes-`` one where a run has both) and the per-task-keyframe-mean prior gets its own key;
* the mechanism summary is recomputed by ``summarise`` from the per-arm records in its results.json, its global-mean
  prior gets its own key, and its scale block says the objective, Image-BC and samples per scene its arms ran with;
* the probe's prior row is named the global-mean prior, and rows of one value carry no spread.

Each rewritten results.json gets a ``corrections`` entry saying so.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

from rosa.atomic import atomic_write_json
from rosa.experiments import mechanism, unseen
from rosa.experiments.harness import offline
from rosa.experiments.harness.records import RunRecords
from rosa.experiments.harness.report import sample_std
from rosa.experiments.harness.runner import EvalSpec, Workspace
from rosa.experiments.harness.study import get_scale, sources_text

ROOT = Path("results")
NOTE = "docs/research/2026-12-23-offline-error-and-bookkeeping.md"


def correct(res: dict[str, Any], what: str) -> None:
    res.setdefault("corrections", []).append({"date": "2026-12-23", "what": what, "note": NOTE})


def eval_key(scale_name: str, tasks: tuple[str, ...]) -> str:
    sc = get_scale(scale_name)
    return Workspace.eval_name(EvalSpec(tasks, sc.eval_episodes, sc.eval_repeats, sc.eval_max_steps))


def fix_over_seeds(r: dict[str, Any], records: RunRecords, key: str) -> None:
    """An ``Experiment.over_seeds`` entry: sample std of its per-seed rates, and per task from the records."""
    r["sr_std"] = sample_std(r["per_seed"])
    evals = [records.get(Path(run).name, key) for run in r["runs"]]
    assert all(e is not None for e in evals), f"missing {key} of {r['runs']}"
    for e, sr in zip(
        evals, r["per_seed"], strict=True
    ):  # the records are the evaluations this entry averaged
        assert abs(e["average"]["success_rate_mean"] - sr) < 1e-9, (e["average"], sr)
    for t, cell in r["per_task"].items():
        vals = [e["tasks"][t]["success_rate_mean"] for e in evals]
        assert abs(sum(vals) / len(vals) - cell["mean"]) < 1e-9
        cell["std"] = sample_std(vals)


def over_seeds_entries(x: Any):
    if isinstance(x, dict):
        if "sr_std" in x and "runs" in x:
            yield x
        for v in x.values():
            yield from over_seeds_entries(v)
    elif isinstance(x, list):
        for v in x:
            yield from over_seeds_entries(v)


def closed_loop_table(name: str, records: RunRecords) -> None:
    path = ROOT / name / "results.json"
    res = json.loads(path.read_text())
    sc = res["scale"]
    tasks = tuple(sc["one_shot_tasks"] if name == "one-shot" else sc["tasks"])
    key = eval_key(sc["name"], tasks)
    for r in over_seeds_entries(res):
        fix_over_seeds(r, records, key)
    what = "sr_std and per-task std: sample std (ddof=1) over seeds, recomputed from per_seed and the run records"
    if name == "data-scale":
        for rung in res["rungs"]:
            if "prior_error" in rung:
                rung["per_task_keyframe_prior"] = rung.pop("prior_error")
            held = "demos-2667b14042"  # the scale's held-out demos (Experiment.heldout_demos), as recorded
            for arm in ("baseline", "rosa"):
                run0 = Path(rung[arm]["runs"][0]).name
                got = offline.recorded_keyframe_error(records, run0, held)
                assert got is not None, run0
                rung["offline_error"][arm] = got
        what += (
            "; prior_error renamed per_task_keyframe_prior; offline_error re-read as the one keyframes- record per run "
            "(rung 50: the mechanism study's 8.25 / 7.96 cm, not the later offline- records' 8.12 / 7.75 cm)"
        )
    correct(res, what)
    atomic_write_json(path, res)


def unseen_table(name: str) -> None:
    path = ROOT / name / "results.json"
    res = json.loads(path.read_text())
    for arm in res["arms"].values():
        arm["summary"] = unseen._summary(arm["seeds"], res["variants"])
    correct(
        res,
        "summary std: sample std (ddof=1) over seeds, recomputed by unseen._summary from the stored seeds",
    )
    atomic_write_json(path, res)


def probe_table() -> None:
    from rosa.experiments.probe import LEGACY_PRIOR, METRICS, PRIOR

    path = ROOT / "probe" / "results.json"
    res = json.loads(path.read_text())
    probe = {}
    for n, row in res["probe"].items():
        if n == LEGACY_PRIOR:
            probe[PRIOR] = {k: [v[0], None] if k in METRICS else v for k, v in row.items()}
            continue
        outs = res["per_seed"][n]
        for k in METRICS:
            assert abs(sum(o[k] for o in outs) / len(outs) - row[k][0]) < 1e-9
            row[k] = [row[k][0], sample_std([o[k] for o in outs])]
        probe[n] = row
    res["probe"] = probe
    correct(
        res,
        "std: sample std (ddof=1) over seeds, None for one value; the prior row named 'global-mean prior'",
    )
    atomic_write_json(path, res)


def mechanism_table() -> None:
    out = ROOT / "mechanism"
    path = out / "results.json"
    res = json.loads(path.read_text())
    known = {f.name for f in fields(mechanism.MechanismConfig)}
    cfg = mechanism.MechanismConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in res["config"].items() if k in known}
    )
    res["summary"] = mechanism.summarise(cfg, res["arms"])
    if "prior" in res:
        res["global_mean_prior"] = res.pop("prior")
    res["scale"].update(
        bin_sigma=cfg.bin_sigma,
        token_noise=cfg.token_noise,
        imagebc=False,
        samples_per_scene=res["samples_per_scene"],
    )
    correct(
        res,
        "summary std: sample std (ddof=1), recomputed by summarise from the stored arms; 'prior' renamed "
        "global_mean_prior; scale block: bin_sigma 16, token_noise 8 (the arms' objective), imagebc false, "
        "samples_per_scene as drawn",
    )
    atomic_write_json(path, res)
    rep = mechanism.report(cfg, res, out)
    if res.get("sources"):
        rep.text(sources_text(res))
    rep.write(out, stem="table")


def main() -> None:
    records = RunRecords(ROOT / "run-records.json")
    for name in ("data-scale", "one-shot", "ratio", "scenes"):
        closed_loop_table(name, records)
    unseen_table("unseen")
    unseen_table("unseen-wide-vlm")
    probe_table()
    mechanism_table()


if __name__ == "__main__":
    main()
