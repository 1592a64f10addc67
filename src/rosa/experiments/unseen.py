"""Generalisation to held-out variants (the paper's unseen tasks, Tab. 4): ``rosa experiment unseen``.

The arms train on the training variants only (the base rung's demos) and are evaluated closed loop on every
held-out variant of the scale's tasks (``split="unseen"``: for pick_place an unseen object, an unseen container,
both, and distractors; for slide_block distractors and a novel block), ``Scale.unseen_episodes_per_variant``
episodes per variant and seed. Beside it, each arm's success on the same tasks' training variants (the other
tables' evaluation), so the table says whether ROSA's gain is larger on unseen variants than on seen ones.

Arms: the baseline, ROSA with relevant scenes (the other tables' ROSA run) and ROSA with irrelevant scenes (the
scene table's irrelevant run): the paper's claim is that state data teaches the arm, whatever the scene.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.harness.report import Report, bar_chart, fmt_ms, sample_std
from rosa.experiments.harness.runner import EvalSpec
from rosa.experiments.harness.stats import fisher_greater, paired_t_greater
from rosa.experiments.harness.study import PAPER, Experiment

ARMS = ("baseline", "rosa", "rosa-irrelevant")
LABELS = {
    "baseline": "baseline",
    "rosa": "ROSA (relevant scenes)",
    "rosa-irrelevant": "ROSA (irrelevant scenes)",
}


def heldout_variants(tasks: tuple[str, ...]) -> dict[str, list[str]]:
    """Each task's held-out variants (tasks without any are left out)."""
    from rosa.sim import list_variants

    return {t: list(v) for t, v in list_variants().items() if t in tasks and v}


def unseen(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(sc.base_demos)
    variants = heldout_variants(sc.tasks)
    if not variants:
        raise ValueError(f"scale {sc.name!r}: none of its tasks {list(sc.tasks)} has held-out variants")
    irrelevant = exp.states("irrelevant", sc.state_scenes, tasks=d.tasks, workspace_from=d)
    make = {
        "baseline": lambda s: exp.arm("baseline", d, s),
        "rosa": lambda s: exp.arm("rosa", d, s, ratio=0.25),
        # The scene table's name for the same arm, so the two tables share its runs.
        "rosa-irrelevant": lambda s: exp.arm(f"rosa-irrelevant{sc.state_scenes}", d, s, ratio=0.25, states=irrelevant),
    }  # fmt: skip
    # Seed-major, and written after every arm and seed: the evaluation takes hours, and a partial table (every arm
    # of the first seed) is worth reading meanwhile; a rerun resumes from the records.
    seeds: dict[str, dict[str, Any]] = {name: {} for name in ARMS}
    out = exp.out
    for s in sc.seeds:
        for name in ARMS:
            arm = make[name](s)
            seen = exp.evaluate(arm)
            rec: dict[str, Any] = {
                "run": exp.ws.run_dir(arm, exp.pre).name,
                "seen": {t: _count(seen["tasks"][t]) for t in variants},
                "unseen": {},
            }
            for task, vs in variants.items():
                ev = EvalSpec((task,), sc.unseen_episodes_per_variant * len(vs), 1, sc.eval_max_steps, "unseen",
                              workers=exp.ev.workers)  # fmt: skip
                res = exp.evaluate(arm, ev)
                rec["unseen"][task] = res["tasks"][task]["variants"]
            seeds[name][str(s)] = rec
            out = _write(exp, variants, seeds)
    return out


def _write(exp: Experiment, variants: dict[str, list[str]], seeds: dict[str, dict[str, Any]]) -> Path:
    per_arm = {n: {"seeds": v, "summary": _summary(v, variants)} for n, v in seeds.items() if v}
    complete = all(len(seeds[n]) == len(exp.scale.seeds) for n in ARMS)
    results = {
        "complete": complete,
        "variants": variants,
        "arms": per_arm,
        "tests": _tests(per_arm),
        "paper": PAPER["unseen"],
    }
    return exp.write(results, unseen_report(exp, results))


def _count(task_result: dict) -> dict[str, int]:
    """Episodes and successes of one task's summary (every repeat): exact counts, not a rate times episodes."""
    n = int(task_result["episodes"])
    return {"episodes": n, "successes": n - sum(int(v) for v in task_result["failure_reasons"].values())}


def _rate(c: dict[str, int]) -> float:
    return 100.0 * c["successes"] / max(1, c["episodes"])


def _cells(rec: dict[str, Any], variants: dict[str, list[str]]) -> dict[str, dict[str, int]]:
    """One seed's counts per column: seen, every task/variant, and the unseen total."""
    out = {"seen": {"episodes": 0, "successes": 0}, "unseen": {"episodes": 0, "successes": 0}}
    for t in variants:
        for k in ("episodes", "successes"):
            out["seen"][k] += rec["seen"][t][k]
    for t, vs in variants.items():
        for v in vs:
            c = rec["unseen"][t][v]
            out[f"{t}/{v}"] = dict(c)
            for k in ("episodes", "successes"):
                out["unseen"][k] += c[k]
    return out


def _summary(seeds: dict[str, Any], variants: dict[str, list[str]]) -> dict[str, Any]:
    cells = [_cells(r, variants) for r in seeds.values()]
    out = {}
    for col in cells[0]:
        rates = [_rate(c[col]) for c in cells]
        out[col] = {
            "mean": float(np.mean(rates)),
            "std": sample_std(rates),
            "per_seed": rates,
            "successes": sum(c[col]["successes"] for c in cells),
            "episodes": sum(c[col]["episodes"] for c in cells),
        }
    return out


def _tests(per_arm: dict[str, Any]) -> dict[str, Any]:
    """ROSA arms against the baseline on seen and unseen variants, on the seeds both have: pooled Fisher, paired t
    by seed, and the gain."""
    if "baseline" not in per_arm:
        return {}
    out = {}
    for name in ARMS[1:]:
        if name not in per_arm:
            continue
        common = sorted(set(per_arm[name]["seeds"]) & set(per_arm["baseline"]["seeds"]))
        if not common:
            continue
        variants = {t: list(v) for t, v in per_arm[name]["seeds"][common[0]]["unseen"].items()}
        a = _summary({k: per_arm[name]["seeds"][k] for k in common}, variants)
        b = _summary({k: per_arm["baseline"]["seeds"][k] for k in common}, variants)
        row: dict[str, Any] = {"seeds": common}
        for col in ("seen", "unseen"):
            x, y = a[col], b[col]
            row[col] = {
                "gain": x["mean"] - y["mean"],
                "fisher_p": fisher_greater(x["successes"], x["episodes"], y["successes"], y["episodes"]),
                "paired_t_p": paired_t_greater(x["per_seed"], y["per_seed"]) if len(common) >= 2 else None,
            }
        # Is the gain larger on unseen variants? Paired by seed: (unseen gain) - (seen gain).
        gu = [p - q for p, q in zip(a["unseen"]["per_seed"], b["unseen"]["per_seed"], strict=True)]
        gs = [p - q for p, q in zip(a["seen"]["per_seed"], b["seen"]["per_seed"], strict=True)]
        row["unseen_gain_exceeds_seen_p"] = paired_t_greater(gu, gs) if len(common) >= 2 else None
        out[name] = row
    return out


def unseen_report(exp: Experiment, results: dict[str, Any]) -> Report:
    sc, variants, arms = exp.scale, results["variants"], results["arms"]
    cols = [f"{t}/{v}" for t, vs in variants.items() for v in vs]
    rep = Report(f"Generalisation to held-out variants (paper Tab. 4), scale '{sc.name}'")
    if not results.get("complete", True):
        done = ", ".join(f"{LABELS[n]}: seeds {sorted(a['seeds'])}" for n, a in arms.items())
        rep.text(
            f"**Partial**: {done} of {list(sc.seeds)}; rerun the command to finish (it resumes from the run records)."
        )
    seeds = len(sc.seeds)
    rep.text(
        f"{sc.base_demos} demos per task on the training variants of {', '.join(sc.tasks)}; evaluated on every "
        f"held-out variant of {', '.join(variants)}: {sc.unseen_episodes_per_variant} episodes per variant and "
        f"seed, {seeds} training seeds planned. 'seen': the same tasks' training variants ({sc.eval_episodes} episodes "
        "per task and seed). Success in %, mean ± sample std over seeds (n=1: one seed, no spread); episodes "
        "pooled in brackets."
    )

    def cell(c: dict) -> str:
        return f"{fmt_ms(c['mean'], c['std'])} ({c['successes']}/{c['episodes']})"

    rep.table(
        ["arm", "seen", *cols, "unseen (all)"],
        [[LABELS[n], *[cell(arms[n]["summary"][c]) for c in ["seen", *cols, "unseen"]]] for n in arms],
    )
    rows = []
    for name, t in results["tests"].items():

        def fmt(p: float | None) -> str:
            return "-" if p is None else f"{p:.3f}"

        rows.append(
            [f"{LABELS[name]} (seeds {', '.join(t['seeds'])})", f"{t['seen']['gain']:+.1f}", fmt(t["seen"]["fisher_p"]), fmt(t["seen"]["paired_t_p"]),
             f"{t['unseen']['gain']:+.1f}", fmt(t["unseen"]["fisher_p"]), fmt(t["unseen"]["paired_t_p"]),
             fmt(t["unseen_gain_exceeds_seen_p"])]
        )  # fmt: skip
    rep.heading("Against the baseline")
    rep.table(
        ["arm", "seen gain (pts)", "Fisher p", "paired t p", "unseen gain (pts)", "Fisher p", "paired t p",
         "p unseen gain > seen gain"],
        rows,
    )  # fmt: skip
    rep.text(
        "One-sided: that the arm beats the baseline (Fisher on episodes pooled over seeds; paired t by training "
        "seed), and that its gain over the baseline is larger on unseen variants than on seen ones (paired t)."
    )
    p = PAPER["unseen"]
    rep.heading("Paper (real WidowX robot, 10 trials per task)")
    rep.table(
        ["method", *p["names"], "average"],
        [["baseline", *p["baseline"], p["average"]["baseline"]], ["ROSA", *p["rosa"], p["average"]["rosa"]]],
    )
    png = bar_chart(
        ["seen", *cols, "unseen"],
        {
            LABELS[n]: (
                [arms[n]["summary"][c]["mean"] for c in ["seen", *cols, "unseen"]],
                [arms[n]["summary"][c]["std"] for c in ["seen", *cols, "unseen"]],
            )
            for n in arms
        },
        exp.out / "sr_per_variant.png",
        title="success on seen and held-out variants (mean ± sample std over seeds)",
    )
    rep.image(png, "Success per held-out variant, beside the training variants")
    return rep
