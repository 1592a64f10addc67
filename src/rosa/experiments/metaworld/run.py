"""``rosa experiment metaworld``: is ROSA's gain larger on tasks that no demo showed, on a benchmark nobody here wrote?

The paper's strongest figure is on unseen tasks (43 -> 85 %, Tab. 4). Meta-World's ML10 split holds tasks out by
design: the study trains on its training tasks (those whose keyframe replay reaches 95 %, results/metaworld/replay.md)
and evaluates every run on them and on the held-out tasks. Three arms per training seed, as in the confirmatory
study (:mod:`rosa.experiments.confirmatory`), differing only in what their names say:

* ``baseline``: expert keyframes of the training tasks only;
* ``rosa``: + robot states at 1:4 from the training tasks' scenes (the feasible space of the seed's demos);
* ``rosa-shuffled``: the same state images with their targets permuted among themselves.

Matched (tested): one-hot next-token CE, the tower trained, one set of Bounds for every arm and seed, the same
number of optimizer steps, the same starting VLM, and the same evaluation layouts for every arm and seed. The
primary endpoint is the interaction: per seed, ROSA's gain over the baseline on the held-out tasks minus its gain on
the training tasks, each paired by layout, tested over seeds. The protocol, its power calculation and its decision
rule are in ``docs/research/2026-12-24-metaworld-protocol.md`` (committed before any result).
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from rosa.experiments.harness import offline
from rosa.experiments.harness.paired import (
    cached_record,
    episodes_of,
    episodes_recorded,
    run_bounds,
    study_statuses,
)
from rosa.experiments.harness.study import Experiment, paired_study_scale
from rosa.experiments.metaworld.analysis import analyse, report
from rosa.experiments.metaworld.config import (
    SCALES,
    MetaWorldStudyConfig,
    arms,
    eval_specs,
    heldout_states_spec,
    pretrain_spec,
    reproduce_command,
    state_spec,
)


def experiment_for(
    cfg: MetaWorldStudyConfig, scale: str, results_root: str | Path, workers: int, progress: bool
):
    sc = paired_study_scale(scale, cfg)
    exp = Experiment("metaworld", sc, results_root, workers, progress)
    exp.pre = pretrain_spec(cfg)
    return exp


def study_status(
    scale: str = "default", results_root: str | Path = "results", **overrides: Any
) -> list[dict]:
    """Every arm and seed with where its run stands (:func:`rosa.experiments.harness.paired.run_status`: finished
    on both task sets, training at step N, not started), reading no outcome."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; valid: {sorted(SCALES)}")
    cfg = replace(SCALES[scale], **overrides)
    from rosa.sim import metaworld  # registers its tasks, which name the runs' demos

    if not metaworld.available():
        raise ValueError("rosa experiment metaworld: needs the metaworld package (make setup installs it)")
    exp = experiment_for(cfg, scale, results_root, 1, False)
    evs = list(eval_specs(cfg, 1).values())
    return study_statuses(exp, cfg.seeds, lambda seed: arms(cfg, seed), evs)


def run_metaworld_study(
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    finished_only: bool = False,
    only: tuple[tuple[str, int], ...] | None = None,
    **overrides: Any,
) -> Path:
    """Train, evaluate on both task sets, analyse and report every arm and seed (cached and resumable); returns the
    output dir. ``finished_only`` and ``only`` as in :func:`rosa.experiments.confirmatory.run_confirmatory`."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; valid: {sorted(SCALES)}")
    cfg = replace(SCALES[scale], **overrides)
    # Here, not at the top: the optional extra registers its tasks (and loads MuJoCo) on import.
    from rosa.sim import metaworld

    if not metaworld.available():
        raise ValueError("rosa experiment metaworld: needs the metaworld package (make setup installs it)")
    unknown = [f"{a}:{s}" for a, s in only or () if a not in cfg.arms or s not in cfg.seeds]
    if unknown:
        raise ValueError(
            f"--runs: {unknown} are not arm:seed pairs of this study ({list(cfg.arms)}, {list(cfg.seeds)})"
        )
    exp = experiment_for(cfg, scale, results_root, workers, progress)
    evs = eval_specs(cfg, workers)
    # A report of finished runs collects nothing: the constant answer's error (a figure of two datasets) is
    # recorded under the pool's name, so the records alone rebuild the table on a fresh clone.
    held_states = exp.ws.states(heldout_states_spec(cfg), make=not finished_only)
    pool = exp.ws.states(state_spec(cfg, cfg.seeds[0]), make=not finished_only)
    prior = cached_record(
        exp, pool.name, f"prior-{held_states.name}", lambda: offline.prior_state_error(pool, held_states)
    )
    per_arm: dict[str, dict[str, Any]] = {name: {"seeds": {}} for name in cfg.arms}
    missing: list[str] = []
    for seed in cfg.seeds:
        for name, arm in arms(cfg, seed).items():
            run = exp.ws.run_dir(arm, exp.pre).name
            done = episodes_recorded(exp, run, list(evs.values()))
            if (finished_only or (only is not None and (name, seed) not in only)) and not done:
                missing.append(f"{name} seed {seed}")
                continue
            rec: dict[str, Any] = {"run": run, "steps": exp.steps_of(arm)}
            for part, ev in evs.items():
                exp.evaluate(arm, ev)
                rec[part] = cached_record(
                    exp, run, f"episodes-{exp.ws.eval_name(ev)}", lambda a=arm, e=ev: episodes_of(exp, a, e)
                )
            rec["state"] = cached_record(
                exp, run, f"states-{held_states.name}", lambda a=arm: offline.state_error(exp.ws.train(a, exp.pre), held_states)
            )  # fmt: skip
            rec["objective"] = {"bin_sigma": arm.bin_sigma, "token_noise": arm.token_noise}
            rec["bounds"] = cached_record(
                exp, run, "bounds", lambda a=arm: run_bounds(exp.ws.train(a, exp.pre))
            )
            per_arm[name]["seeds"][str(seed)] = rec
    results = {
        "config": asdict(cfg),
        "start": asdict(exp.pre),
        "arms": per_arm,
        "prior_state": prior,
        "analysis": analyse(cfg, per_arm, prior["pos_err_m"]),
        "data": {"heldout_states": held_states.name},
        "command": reproduce_command(scale, cfg),
        "missing": missing,
    }
    return exp.write(results, report(cfg, results, exp.out))
