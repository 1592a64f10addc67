"""Before ``rosa experiment confirmatory`` trains anything: the design's power calculation and the pilot that fixes
its training length (the protocol: docs/research/2026-12-24-confirmatory-protocol.md)."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from rosa.atomic import atomic_write_json, atomic_write_text
from rosa.experiments.confirmatory import (
    EFFECT,
    SCALES,
    STATE_GOAL_CM,
    ConfirmatoryConfig,
    arms,
    config_of,
    experiment_for,
    heldout_states_spec,
    pilot_stem,
    state_spec,
)
from rosa.experiments.harness.offline import prior_state_error, state_error
from rosa.experiments.harness.paired import cached_record
from rosa.experiments.harness.report import Report
from rosa.experiments.harness.stats import PowerModel, calibrate_sigma_run, simulate_power
from rosa.plot import series_colour
from rosa.provenance import provenance

# --------------------------------------------------------------------------- power
# The recorded studies' per-seed spread of one arm's success (points, sample std; 51 fixed layouts, one data draw,
# 3 seeds): 3.7, pooled over every 50-150-demo arm of results/{data-scale,scenes,ratio} at 2026-12-22. Each seed of
# this study draws its own data, so the pessimistic row assumes 1.5 x that.
SEED_SPREADS = (3.7, 5.5)
LAYOUT_SPREADS = (1.0, 2.0, 3.0)  # logit-scale std of a layout's difficulty; unknown, so a range


def power_table(cfg: ConfirmatoryConfig, sims: int = 1000, p0: float = 0.28) -> list[dict[str, float]]:
    """The protocol's power calculation: for each assumed layout spread and per-seed spread, the chance that the
    primary test detects +7 points (``reject``) and that a true null yields an interval excluding +7
    (``exclude_under_null``), at ``cfg``'s seeds and layouts; plus the layout sign-flip test's false-positive rate."""

    layouts = cfg.eval_episodes * len(cfg.tasks)
    rows = []
    for sl in LAYOUT_SPREADS:
        for sd in SEED_SPREADS:
            base = PowerModel(p0=p0, delta=EFFECT, seeds=len(cfg.seeds), layouts=layouts, sigma_layout=sl)
            sr = calibrate_sigma_run(base, sd)
            m = replace(base, sigma_run=sr)
            power = simulate_power(m, sims=sims, flips=500)
            null = simulate_power(replace(m, delta=0.0), sims=sims, flips=500)
            rows.append({"sigma_layout": sl, "seed_sd": sd, "sigma_run": round(sr, 3), "reject": power["reject"],
                         "exclude_under_null": power["exclude_under_null"], "false_positive": null["reject"],
                         "layout_flip_false_positive": null["layout_flip_reject"]})  # fmt: skip
    return rows


# --------------------------------------------------------------------------- pilot
def run_pilot(
    lengths: tuple[int, ...],
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    finished_only: bool = False,
    **overrides: Any,
) -> Path:
    """The protocol's pilot: ROSA seed 0 trained for each of ``lengths`` optimizer steps, scored on the held-out
    states only (never a closed-loop layout). Each run is the study's own ROSA seed-0 run at that length (same
    config, same run key). Writes ``pilot.json`` and ``pilot.md`` beside the study's results (``pilot-<N>-scenes.*``
    for another pool size, so each pool keeps its own table); returns their path without the suffix; the rule that picks
    L from them is the protocol's and is applied by :func:`pilot_choice`."""

    if not lengths or any(n < 1 for n in lengths):
        raise ValueError(f"--pilot: expected one or more step counts >= 1, got {list(lengths)}")
    cfg = replace(config_of(scale), **overrides)
    exp = experiment_for(cfg, scale, results_root, workers, progress)
    # A report of finished runs names its data without collecting it: a fresh clone rebuilds it from the records.
    held_states = exp.ws.states(heldout_states_spec(cfg), make=not finished_only)
    seed = cfg.seeds[0]
    pool = exp.ws.states(state_spec(cfg, seed), make=not finished_only)
    rows: list[dict[str, Any]] = []
    for n in sorted(set(lengths)):
        arm = arms(replace(cfg, steps=n), seed)["rosa"]
        run = exp.ws.run_dir(arm, exp.pre)
        key = f"states-{held_states.name}"
        if finished_only and exp.records.get(run.name, key) is None and not (run / "final").exists():
            rows.append({"steps": n, "run": run.name, "state": None})
            continue
        err = cached_record(
            exp, run.name, key, lambda a=arm: state_error(exp.ws.train(a, exp.pre), held_states)
        )
        curve = cached_record(exp, run.name, "val-curve", lambda r=run: _val_curve(r))
        rows.append(
            {
                "steps": n,
                "run": run.name,
                "state": err,
                "val_curve": curve,
                "train_s": cached_record(exp, run.name, "train-seconds", lambda r=run: _train_seconds(r)),
            }
        )
    prior = cached_record(
        exp, "prior", f"states-{held_states.name}-{pool.name}", lambda: prior_state_error(pool, held_states)
    )
    res = {"lengths": rows, "prior": prior, "choice": pilot_choice(rows, cfg.state_scenes > SCALES[scale].state_scenes), "seed": seed,
           "config": asdict(cfg), "provenance": provenance()}  # fmt: skip
    exp.out.mkdir(parents=True, exist_ok=True)
    stem = pilot_stem(cfg, scale)
    atomic_write_json(exp.out / f"{stem}.json", res)
    atomic_write_text(exp.out / f"{stem}.md", _pilot_report(cfg, res, exp.out, stem).to_markdown(exp.out))
    return exp.out / stem


def _pilot_report(cfg: ConfirmatoryConfig, res: dict[str, Any], out: Path, stem: str) -> Report:
    """The pilot's table: the prior and every length's held-out state error, the rule's choice, the curves."""
    seed, prior = res["seed"], res["prior"]
    rep = Report("Pilot: how long must ROSA train to read the state?")
    rep.text(
        f"ROSA 1:{round(1 / cfg.ratio)} on seed {seed}'s demos and state pool, from the `{cfg.start}` VLM; held-out "
        f"states: {prior['n']} from {cfg.heldout_state_scenes} scenes no training pool uses. Goal: <= {STATE_GOAL_CM:g} "
        "cm (the protocol's rule), <= 3 cm (its aim)."
    )
    table = [["prior (the pool's mean pose)", "-", f"{100 * prior['pos_err_m']:.2f}", f"{prior['yaw_err_deg']:.1f}",
              f"{prior['gripper_acc']:.2f}", "-"]]  # fmt: skip
    for r in res["lengths"]:
        s = r["state"]
        if s is None:
            table.append([r["run"], str(r["steps"]), "not finished", "-", "-", "-"])
            continue
        t = r.get("train_s")
        table.append([r["run"], str(r["steps"]), f"{100 * s['pos_err_m']:.2f}", f"{s['yaw_err_deg']:.1f}",
                      f"{s['gripper_acc']:.2f}", f"{t / 60:.1f}" if t else "-"])  # fmt: skip
    rep.table(["run", "steps", "state pos err (cm)", "yaw err (°)", "gripper acc", "train min (wall)"], table)
    rep.text(f"**The rule's choice: {res['choice']}.**")
    curves = {f"{r['steps']} steps": r["val_curve"] for r in res["lengths"] if r.get("val_curve")}
    if curves:
        rep.image(_curve_chart(curves, out / f"{stem}_curves.png"), "validation error during training")
        rep.text(
            "Validation: the held-out share of the run's own pool (other scenes of the same draw) and of its demos, "
            "as the trainer scores them; the table's figures are on the 30 held-out scenes."
        )
    return rep


def pilot_choice(rows: list[dict[str, Any]], larger_pool: bool = False) -> str:
    """The protocol's rule (as amended): the shortest length whose held-out state position error is <= 5 cm.
    ``larger_pool``: the amendment's pilot (a larger state pool), after which no further length is tried."""
    passed = [r["steps"] for r in rows if r["state"] and 100 * r["state"]["pos_err_m"] <= STATE_GOAL_CM]
    if passed:
        return f"L = {min(passed)}"
    if any(r["state"] is None for r in rows):
        return "none yet (a length has not finished)"
    if max(r["steps"] for r in rows) < 12000 and not larger_pool:
        return "no length passed: the next pilot runs L = 12000"
    # The protocol's amendment withdrew its 1:2 fallback: a study whose check fails could only say "not tested".
    return "no length passed: the study does not start without a passing check (the amended protocol)"


def _val_curve(run: Path) -> list[list[float]]:
    """``[step, state pos err (m), action pos err (m)]`` at each of a run's validations (its metrics log)."""
    path = run / "metrics.jsonl"
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.is_file() else []
    return [[int(r["step"]), float(r["state/pos_err_m"]), float(r["action/pos_err_m"])]
            for r in rows if r.get("event") == "val" and "state/pos_err_m" in r and "action/pos_err_m" in r]  # fmt: skip


def _curve_chart(curves: dict[str, list[list[float]]], path: Path) -> Path:
    """Validation state (solid) and action (dashed) position error against the step, one colour per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    for k, (name, pts) in enumerate(curves.items()):
        a = np.asarray(pts, dtype=np.float64)
        ax.plot(a[:, 0], 100 * a[:, 1], color=series_colour(k), label=f"{name}: state")
        ax.plot(a[:, 0], 100 * a[:, 2], color=series_colour(k), ls="--", label=f"{name}: action")
    ax.axhline(STATE_GOAL_CM, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("validation position error (cm)")
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _train_seconds(run: Path) -> float | None:
    """Wall seconds from a run's start (its config written) to its final checkpoint, or None (a resumed run's
    figure includes the time it lay killed)."""
    start, final = run / "train_config.json", run / "final"
    if not (start.is_file() and final.is_dir()):
        return None
    return float(final.stat().st_mtime - start.stat().st_mtime)
