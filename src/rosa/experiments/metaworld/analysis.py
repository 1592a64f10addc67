"""The Meta-World study's analysis, decision rule, power calculation and report (the protocol's, word for word)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.harness.paired import success_matrix
from rosa.experiments.harness.report import Report, bar_chart
from rosa.experiments.harness.stats import seed_differences_test, seed_level_test
from rosa.experiments.metaworld.config import (
    DECIDING_SEEDS,
    FLOOR,
    STATE_GOAL_CM,
    STATE_GOAL_OF_PRIOR,
    MetaWorldStudyConfig,
)


def interaction_test(gain_held: np.ndarray, gain_train: np.ndarray, level: float = 0.95) -> dict[str, float]:
    """The primary test: ``I_s`` = seed s's held-out gain minus its training-task gain (each a layout-paired mean
    difference), one-sided that the mean ``I`` exceeds 0: the exact sign-flip test over seeds and the interval
    that inverts it, with the t-test p beside it."""
    return seed_differences_test(
        np.asarray(gain_held, dtype=np.float64) - np.asarray(gain_train, dtype=np.float64), level
    )


def analyse(cfg: MetaWorldStudyConfig, per_arm: dict, prior_cm_m: float) -> dict[str, Any]:
    """The protocol's analysis over the seeds every arm has finished."""
    done = [str(s) for s in cfg.seeds if all(str(s) in per_arm[a]["seeds"] for a in cfg.arms)]
    out: dict[str, Any] = {"seeds_complete": done, "seeds_planned": len(cfg.seeds)}
    if len(done) < 2:
        out["verdict"] = f"incomplete: {len(done)} of {len(cfg.seeds)} seeds"
        return out
    mats = {
        part: {a: success_matrix(per_arm, a, done, part)[0] for a in cfg.arms}
        for part in ("train", "held_out")
    }
    per: dict[str, Any] = {}
    for a in cfg.arms:
        per[a] = {part: _rates(mats[part][a]) for part in ("train", "held_out")}
        per[a]["state_cm_mean"] = float(
            np.mean([100 * per_arm[a]["seeds"][s]["state"]["pos_err_m"] for s in done])
        )
        per[a]["steps"] = sorted({int(per_arm[a]["seeds"][s]["steps"]) for s in done})
    gains = {
        part: (mats[part]["rosa"] - mats[part]["baseline"]).mean(axis=1) for part in ("train", "held_out")
    }
    tests: dict[str, Any] = {"interaction": interaction_test(gains["held_out"], gains["train"])}
    for other in [a for a in ("baseline", "rosa-shuffled") if a in cfg.arms]:
        for part in ("held_out", "train"):
            tests[f"rosa_vs_{other}_{part}"] = seed_level_test(mats[part]["rosa"], mats[part][other])
    out |= {"arms": per, "tests": tests}
    bounds = {str(per_arm[a]["seeds"][s]["bounds"]) for a in cfg.arms for s in done}
    steps = {st for a in cfg.arms for st in per[a]["steps"]}
    goal = min(STATE_GOAL_CM, STATE_GOAL_OF_PRIOR * 100 * prior_cm_m)
    out["checks"] = {
        "identical_bounds": len(bounds) == 1,
        "identical_steps": len(steps) == 1,
        "one_hot_ce": all(
            per_arm[a]["seeds"][s]["objective"] == {"bin_sigma": 0.0, "token_noise": 0.0}
            for a in cfg.arms
            for s in done
        ),
        "state_goal_cm": goal,
        "prior_state_cm": 100 * prior_cm_m,
        "manipulation": per["rosa"]["state_cm_mean"] <= goal,
        "floor": all(per[a]["held_out"]["pooled"] < FLOOR for a in cfg.arms),
    }
    out["verdict"] = verdict(cfg, out)
    return out


def _rates(m: np.ndarray) -> dict[str, Any]:
    sr = 100 * m.mean(axis=1)
    return {"sr_per_seed": sr.tolist(), "sr_mean": float(sr.mean()), "sr_std": float(sr.std(ddof=1)),
            "successes": int(m.sum()), "episodes": int(m.size), "pooled": float(m.mean())}  # fmt: skip


def verdict(cfg: MetaWorldStudyConfig, a: dict[str, Any]) -> str:
    """The protocol's decision rule, in its order (docs/research/2026-12-24-metaworld-protocol.md)."""
    n = len(a["seeds_complete"])
    if n < len(cfg.seeds):
        return f"incomplete: {n} of {len(cfg.seeds)} seeds; no verdict before all have run"
    c = a["checks"]
    if not (c["identical_bounds"] and c["identical_steps"] and c["one_hot_ce"]):
        return "invalid: the arms differ in bounds or optimizer steps, or an arm is not on one-hot CE"
    if not c["manipulation"]:
        return "inconclusive: the manipulation check failed (ROSA did not learn the state), so the mechanism was not tested"
    if c["floor"]:
        return f"floor: no arm reaches {100 * FLOOR:g} % on the held-out tasks, so the held-out question cannot be answered here"
    t = a["tests"]
    inter, held = t["interaction"], t["rosa_vs_baseline_held_out"]
    shuf = t.get("rosa_vs_rosa-shuffled_held_out")
    if n < DECIDING_SEEDS:
        return (
            f"pilot ({n} seeds; the exact test needs {DECIDING_SEEDS} to reach p < 0.05): interaction "
            f"{100 * inter['mean']:+.1f} points (t p {inter['t_p']:.3f}); no verdict"
        )
    if inter["p"] < 0.05 and held["p"] < 0.05 and shuf is not None and shuf["p"] < 0.05:
        return "ROSA generalises: its gain is larger on held-out tasks, where it beats the baseline and the shuffled control"
    if inter["p"] < 0.05:
        return "ROSA's gain is larger on held-out tasks than on training tasks, but it does not beat both controls there"
    return (
        f"no larger gain on held-out tasks detected: interaction {100 * inter['mean']:+.1f} points, 95 % interval "
        f"[{100 * inter['low']:+.1f}, {100 * inter['high']:+.1f}]"
    )


# --------------------------------------------------------------------------- report
def report(cfg: MetaWorldStudyConfig, res: dict[str, Any], out: Path) -> Report:
    a = res["analysis"]
    rep = Report("Meta-World: ROSA on held-out tasks")
    rep.text(
        f"{cfg.demos_per_task} demos on each of {len(cfg.tasks)} training tasks ({', '.join(cfg.tasks)}); held out: "
        f"{', '.join(cfg.held_out_tasks)}. Each seed its own demos and state pool ({cfg.state_scenes} scenes x "
        f"{cfg.samples_per_scene}); {cfg.steps} optimizer steps for every arm; one-hot CE; tower trained; start: the "
        f"`{cfg.start}` VLM. {cfg.eval_episodes} layouts per task, the same for every arm and seed. Seeds complete: "
        f"{len(a['seeds_complete'])} of {a['seeds_planned']}."
    )
    rep.text(f"**Verdict: {a['verdict']}.**")
    if "arms" in a:
        _tables(rep, a, out)
    if res.get("missing"):
        rep.text("Missing (not finished when this was written): " + "; ".join(res["missing"]) + ".")
    rep.heading("Reproduce").code(res["command"])
    return rep


def _tables(rep: Report, a: dict[str, Any], out: Path) -> None:
    def cell(r: dict) -> str:
        return f"{r['sr_mean']:.1f} ± {r['sr_std']:.1f} ({r['successes']}/{r['episodes']})"

    rows = [[n, cell(r["train"]), cell(r["held_out"]), f"{r['state_cm_mean']:.2f}", ",".join(map(str, r["steps"]))]
            for n, r in a["arms"].items()]  # fmt: skip
    rep.table(
        ["arm", "training tasks, success %", "held-out tasks, success %", "state pos err (cm)", "steps"], rows
    )
    trows = []
    for k, t in a["tests"].items():
        trows.append([k.replace("_", " "), f"{100 * t['mean']:+.1f}", f"{t['p']:.3f}", f"{t['t_p']:.3f}",
                      f"[{100 * t['low']:+.1f}, {100 * t['high']:+.1f}]"])  # fmt: skip
    rep.heading("Tests (one-sided; over seeds, each seed paired by layout)")
    rep.table(["comparison", "difference (points)", "sign-flip p", "t p", "95 % interval"], trows)
    c = a["checks"]
    rep.text(
        f"Primary: the interaction (held-out gain minus training-task gain). Checks: identical bounds "
        f"{c['identical_bounds']}; identical steps {c['identical_steps']}; one-hot CE {c['one_hot_ce']}; manipulation "
        f"check (ROSA's held-out state error <= {c['state_goal_cm']:.2f} cm; a constant answer: "
        f"{c['prior_state_cm']:.2f} cm) {'passed' if c['manipulation'] else 'failed'}; floor {c['floor']}."
    )
    chart = bar_chart(
        ["training tasks", "held-out tasks"],
        {
            n: (
                [r["train"]["sr_mean"], r["held_out"]["sr_mean"]],
                [r["train"]["sr_std"], r["held_out"]["sr_std"]],
            )
            for n, r in a["arms"].items()
        },  # fmt: skip
        out / "success.png",
        title="closed-loop success, mean ± sample std over seeds",
    )
    rep.image(chart, "closed-loop success per arm and task set")


# --------------------------------------------------------------------------- power
# Assumed success of the baseline (fractions) and ROSA's gains, per task set: the training tasks' from the
# confirmatory design (+7 points at ~28 %), the held-out tasks' from a floor-near baseline up to the paper's unseen-task
# gain (43 -> 85 %, Tab. 4). Unknown, so a range; the pilot measures them.
POWER_SCENARIOS = (
    # (baseline train, baseline held out, gain train, gain held out)
    (0.28, 0.05, 0.07, 0.07),  # no interaction: the false-positive rate
    (0.28, 0.05, 0.07, 0.17),
    (0.28, 0.15, 0.07, 0.27),
    (0.28, 0.43, 0.07, 0.42),  # the paper's unseen-task gain
)


# The confirmatory design's middle layout spread, and a run spread above its calibrated one (each seed of this study
# draws its own demos and state pool, over more tasks).
SIGMA_LAYOUT, SIGMA_RUN = 1.5, 0.3


def _arm_successes(
    rng: np.random.Generator, eta: np.ndarray, seeds: int, sigma_run: float, shift: float
) -> np.ndarray:
    run = sigma_run * rng.normal(size=(seeds, 1))
    return (rng.random((seeds, eta.size)) < 1 / (1 + np.exp(-(eta + run + shift)))).astype(float)


def _shift(eta: np.ndarray, gain: float) -> float:
    """The logit shift that raises the mean success over layouts ``eta`` by ``gain`` (bisection)."""
    base, lo, hi = float(np.mean(1 / (1 + np.exp(-eta)))), -6.0, 6.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if np.mean(1 / (1 + np.exp(-(eta + mid)))) - base < gain else (lo, mid)
    return (lo + hi) / 2


def simulate_interaction_power(
    cfg: MetaWorldStudyConfig,
    scenario: tuple[float, float, float, float],
    seeds: int,
    sigma_layout: float = SIGMA_LAYOUT,
    sigma_run: float = SIGMA_RUN,
    sims: int = 400,
    seed: int = 0,
) -> float:
    """The chance that the primary test (:func:`interaction_test`) gives p < 0.05 under ``scenario`` with ``seeds``
    seeds and the study's layouts: layouts' difficulty shared by every arm and seed (the pairing), each run its own
    offset, each episode a Bernoulli draw."""
    rng = np.random.default_rng(seed)
    p_train, p_held, g_train, g_held = scenario
    n_train, n_held = cfg.eval_episodes * len(cfg.tasks), cfg.eval_episodes * len(cfg.held_out_tasks)
    logit = lambda p: np.log(p / (1 - p))  # noqa: E731
    big = sigma_layout * rng.normal(size=100_000)
    shifts = (_shift(logit(p_train) + big, g_train), _shift(logit(p_held) + big, g_held))
    hits = 0
    for _ in range(sims):
        gains = []
        for p0, n, shift in ((p_train, n_train, shifts[0]), (p_held, n_held, shifts[1])):
            eta = logit(p0) + sigma_layout * rng.normal(size=n)
            base = _arm_successes(rng, eta, seeds, sigma_run, 0.0)
            gains.append((_arm_successes(rng, eta, seeds, sigma_run, shift) - base).mean(axis=1))
        hits += interaction_test(gains[1], gains[0])["p"] < 0.05
    return hits / sims


def power_table(
    cfg: MetaWorldStudyConfig, seed_counts: tuple[int, ...] = (3, 5, 8), sims: int = 400
) -> list[dict]:
    """The protocol's power rows: each scenario at each seed count."""
    layouts = {
        "layouts_train": cfg.eval_episodes * len(cfg.tasks),
        "layouts_held": cfg.eval_episodes * len(cfg.held_out_tasks),
    }
    return [
        {
            "scenario": sc,
            "seeds": n,
            "power": simulate_interaction_power(cfg, sc, n, sims=sims),
            "sims": sims,
            "sigma_layout": SIGMA_LAYOUT,
            "sigma_run": SIGMA_RUN,
            **layouts,
        }
        for sc in POWER_SCENARIOS
        for n in seed_counts
    ]
