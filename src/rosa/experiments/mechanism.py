"""``rosa experiment mechanism``: does robot-state data make the VLA learn more from the same demos, and why?

Arms, every one with each training seed, all on the same demos, bounds (``TrainConfig.bounds="actions"``: the
demos' range, so every arm has the same bins), trainable tower, objective and epochs:

* ``baseline``: expert actions only;
* ``rosa``: + robot states from the demos' feasible workspace at 1:4 (paper Sec. 3.3);
* ``rosa-1to1``: the same states at 1:1;
* ``rosa-shuffled``: the same state images at 1:4 with their targets permuted among themselves: extra images
  and an extra question, but nothing true to learn about the arm. ROSA beating the baseline *and* this arm is
  what says the labels teach;
* ``rosa-matched``: ``rosa`` stopped at the baseline's optimisation steps (fewer passes over the demos).

Measured per arm and seed: the offline position error of the decoded action on every keyframe of fixed held-out
demos (per keyframe index too; ``rosa.experiments.harness.offline.keyframe_error``, the same record the data-scale table
reads), the state error on held-out robot-state samples (the manipulation check: did the
arm learn to read the state at all), and for ``closed_loop`` arms the closed-loop success rate. p values: one-sided
Fisher on episodes pooled over seeds, and a one-sided paired t-test over seeds (offline error and success rate).
Spreads are sample standard deviations over seeds. The prior beside the arms is the global-mean prior (one
training-mean action for every keyframe), not the data-scale table's per-task-keyframe-mean prior.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.harness.offline import global_mean_prior_error, prior_state_error, state_error
from rosa.experiments.harness.paired import run_bounds
from rosa.experiments.harness.report import Report, bar_chart, fmt_ms, sample_std
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec
from rosa.experiments.harness.stats import fisher_greater, paired_t_greater, successes
from rosa.experiments.harness.study import Experiment, Scale, recorded_fields, samples_per_scene_for

ARMS = ("baseline", "rosa", "rosa-1to1", "rosa-shuffled", "rosa-matched")
# The paper's 50-demo rung of Tab. 1 (RLBench, 12 tasks): the margin the goal asks for.
PAPER_50 = {"baseline": 18.6, "rosa": 25.7}


@dataclass(frozen=True)
class MechanismConfig:
    """One mechanism study. The defaults are the demo's recipe at a rung where its baseline is off the floor."""

    tasks: tuple[str, ...] = ("pick_place", "slide_block", "open_drawer")
    """Tasks of every arm's demos, of the state pool's scenes and of the evaluation."""
    demos_per_task: int = field(default=50, metadata={"range": (1, None)})
    """Expert demos per task."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds."""
    epochs: int = field(default=12, metadata={"range": (1, None)})
    """Epochs of every arm (the compute-matched arm runs ROSA's data for the baseline's steps)."""
    state_scenes: int = field(default=50, metadata={"range": (2, None)})
    """Scenes of the state pool."""
    heldout_demos: int = field(default=10, metadata={"range": (1, None)})
    """Held-out demos per task, other seeds than any training demo."""
    heldout_state_scenes: int = field(default=12, metadata={"range": (2, None)})
    """Scenes of the held-out states (the state task's check)."""
    eval_episodes: int = field(default=25, metadata={"range": (1, None)})
    """Closed-loop episodes per task and seed."""
    eval_max_steps: int = field(default=25, metadata={"range": (1, None)})
    """Keyframe moves per episode."""
    arms: tuple[str, ...] = ARMS
    """Arms to train (a subset when compute is short; the report says which)."""
    closed_loop: tuple[str, ...] = ("baseline", "rosa", "rosa-shuffled")
    """Trained arms evaluated closed-loop ('none': no arm)."""
    # The demo's objective for every arm (rosa.experiments.demo.DemoConfig), not the paper's one-hot CE.
    bin_sigma: float = field(default=16.0, metadata={"range": (0.0, None)})
    """Soft bin targets' width in bins, every arm (0: one-hot)."""
    token_noise: float = field(default=8.0, metadata={"range": (0.0, None)})
    """Token noise in bins, every arm (0: none)."""
    image_size: int = field(default=96, metadata={"range": (16, None)})
    """Image side in pixels (the xs preset's)."""
    preset: str = "xs"
    """Model preset."""
    pretrain_scenes: int | None = None
    """Scenes of the starting VLM's pretraining (None: the bundled VLM's recipe)."""
    pretrain_epochs: int | None = None
    """Epochs of the starting VLM's pretraining (None: the recipe's)."""
    pretrain_tower_steps: int | None = None
    """Tower steps of the starting VLM's pretraining (None: the recipe's)."""

    def __post_init__(self) -> None:
        if len(self.seeds) < 1 or self.demos_per_task < 1 or self.epochs < 1 or self.state_scenes < 2:
            raise ValueError(
                "MechanismConfig: seeds must be non-empty, demos_per_task and epochs >= 1, state_scenes >= 2"
            )
        for name in ("arms", "closed_loop"):
            unknown = sorted(set(getattr(self, name)) - set(ARMS))
            if unknown:
                raise ValueError(f"MechanismConfig.{name}: unknown arm(s) {unknown}; valid: {list(ARMS)}")
        if "baseline" not in self.arms or "rosa" not in self.arms:
            raise ValueError(
                f"MechanismConfig.arms: must include 'baseline' and 'rosa', got {list(self.arms)}"
            )
        if not set(self.closed_loop) <= set(self.arms):
            raise ValueError(
                f"MechanismConfig.closed_loop: {sorted(set(self.closed_loop) - set(self.arms))} are not trained (arms)"
            )


MECHANISM_SCALES = {
    "default": MechanismConfig(),
    # Structure only (tests): one task, a few demos, one epoch.
    "tiny": MechanismConfig(
        tasks=("pick_place",), demos_per_task=3, seeds=(0, 1), epochs=1, state_scenes=3, heldout_demos=2,
        heldout_state_scenes=2, eval_episodes=1, eval_max_steps=4, closed_loop=("baseline", "rosa"),
        pretrain_scenes=8, pretrain_epochs=1, pretrain_tower_steps=20,
    ),
}  # fmt: skip


def demos_spec(cfg: MechanismConfig) -> DemoSpec:
    return DemoSpec(cfg.tasks, cfg.demos_per_task, seed=0, image_size=cfg.image_size)


def state_spec(cfg: MechanismConfig, samples_per_scene: int) -> StateSpec:
    d = demos_spec(cfg)
    return StateSpec(
        "relevant", cfg.state_scenes, samples_per_scene, tasks=cfg.tasks, seed=0, image_size=cfg.image_size,
        workspace_from=d,
    )  # fmt: skip


def arms(
    cfg: MechanismConfig, seed: int, samples_per_scene: int, matched_steps: int = 0
) -> dict[str, ArmSpec]:
    """Every arm of one seed. They differ only in the fields their names say (tested)."""
    common = dict(
        demos=demos_spec(cfg), preset=cfg.preset, epochs=cfg.epochs, seed=seed, bin_sigma=cfg.bin_sigma,
        token_noise=cfg.token_noise,
    )  # fmt: skip
    st = state_spec(cfg, samples_per_scene)
    out = {
        "baseline": ArmSpec("baseline", **common),
        "rosa": ArmSpec("rosa", states=st, ratio=0.25, **common),
        "rosa-1to1": ArmSpec("rosa-1to1", states=st, ratio=1.0, **common),
        "rosa-shuffled": ArmSpec("rosa-shuffled", states=st, ratio=0.25, shuffle_state_labels=True, **common),
    }
    if matched_steps:
        out["rosa-matched"] = ArmSpec(
            "rosa-matched", states=st, ratio=0.25, max_steps=matched_steps, **common
        )
    return out


def experiment_for(
    cfg: MechanismConfig, scale: str, results_root: str | Path, workers: int = 2, progress: bool = True
) -> Experiment:
    """The shared plumbing (workspace, run records, output dir) of the study ``cfg``, its starting VLM set."""
    exp = Experiment("mechanism", study_scale(scale, cfg), results_root, workers, progress)
    exp.pre = PretrainSpec(cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, 0, cfg.pretrain_tower_steps)
    return exp


def run_mechanism(
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    finished_only: bool = False,
    **overrides: Any,
) -> Path:
    """Train, measure and report every arm (cached and resumable like every experiment); returns the output dir.
    ``overrides``: MechanismConfig fields replacing the scale's (e.g. ``arms``, ``eval_episodes``).
    ``finished_only``: train and evaluate nothing; report the runs and evaluations that exist (the report lists
    what is missing), e.g. to read a study that several processes are filling."""
    from rosa.train.data import prepare_data

    if scale not in MECHANISM_SCALES:
        raise ValueError(f"unknown scale {scale!r}; valid: {sorted(MECHANISM_SCALES)}")
    cfg = replace(MECHANISM_SCALES[scale], **overrides)
    exp = experiment_for(cfg, scale, results_root, workers, progress)
    # The 1:1 arm draws as many states per epoch as there are training actions: size the pool for it.
    demos_dir = exp.ws.demos(demos_spec(cfg))
    plan = prepare_data((str(demos_dir),), (), 0.0, True, 0.1, 0)
    per_scene = samples_per_scene_for(len(plan.train_actions), 1.0, cfg.state_scenes, 0.1)
    exp.scale = replace(exp.scale, samples_per_scene=per_scene)
    held = exp.ws.demos(DemoSpec(cfg.tasks, cfg.heldout_demos, seed=999, image_size=cfg.image_size))
    held_states = exp.ws.states(
        StateSpec(
            "relevant", cfg.heldout_state_scenes, 10, tasks=cfg.tasks, seed=999, image_size=cfg.image_size,
            workspace_from=demos_spec(cfg),
        )
    )  # fmt: skip
    per_arm: dict[str, dict[str, Any]] = {name: {"seeds": {}} for name in cfg.arms}
    missing: list[str] = []
    for seed in cfg.seeds:
        _measure_seed(exp, cfg, seed, per_scene, (held, held_states), per_arm, missing, finished_only)
    bounds = [rec["bounds"] for a in per_arm.values() for rec in a["seeds"].values()]
    # Every arm and seed trains on the same demos, so one set of bounds must serve them all.
    same = len({json.dumps(b) for b in bounds}) == 1
    # Recorded under the "prior" pseudo-run, which holds only global-mean priors (this one and the states').
    prior = _cached(
        exp,
        "prior",
        f"keyframes-{held.name}-{demos_dir.name}",
        lambda: global_mean_prior_error(demos_dir, held),
    )
    pool = exp.ws.states(state_spec(cfg, per_scene))
    prior_state = _cached(
        exp, "prior", f"states-{held_states.name}-{pool.name}", lambda: prior_state_error(pool, held_states)
    )
    summary = summarise(cfg, per_arm)
    command = reproduce_command(scale, cfg)
    results = {
        "config": asdict(cfg), "samples_per_scene": per_scene, "identical_bounds": same, "arms": per_arm,
        "summary": summary, "global_mean_prior": prior, "prior_state": prior_state, "paper_50_demos": PAPER_50,
        "data": {"demos": demos_dir.name, "heldout_demos": held.name, "heldout_states": held_states.name},
        "command": command,
        "missing": missing,
    }  # fmt: skip
    return exp.write(results, report(cfg, results, exp.out))


def _measure_seed(
    exp: Experiment,
    cfg: MechanismConfig,
    seed: int,
    per_scene: int,
    heldout: tuple[Path, Path],
    per_arm: dict[str, dict[str, Any]],
    missing: list[str],
    finished_only: bool,
) -> None:
    """Train and measure every arm of one seed into ``per_arm``; with ``finished_only`` name what is not done in
    ``missing`` instead."""
    held, held_states = heldout
    ev = EvalSpec(cfg.tasks, cfg.eval_episodes, 1, cfg.eval_max_steps, workers=exp.ev.workers)
    base = arms(cfg, seed, per_scene)["baseline"]
    if finished_only and not (exp.ws.run_dir(base, exp.pre) / "final").exists():
        missing.append(f"seed {seed}: every arm (no finished baseline)")
        return
    for name, arm in arms(cfg, seed, per_scene, matched_steps=exp.steps_of(base)).items():
        if name not in cfg.arms:
            continue
        if finished_only and not (exp.ws.run_dir(arm, exp.pre) / "final").exists():
            missing.append(f"{name} seed {seed}")
            continue
        run = exp.ws.train(arm, exp.pre)
        rec: dict[str, Any] = {"run": run.name, "bounds": run_bounds(run)}
        rec["offline"] = exp.offline_error(arm, held)  # one record per run, shared with data-scale
        rec["state"] = _cached(
            exp, run.name, f"states-{held_states.name}", lambda r=run: state_error(r, held_states)
        )
        evaluated = (run / exp.ws.eval_name(ev) / "eval.json").exists()
        if name in cfg.closed_loop and finished_only and not evaluated:
            missing.append(f"{name} seed {seed} closed loop")
        elif name in cfg.closed_loop:
            res = exp.evaluate(arm, ev)
            k, n = successes(res)
            rec["closed_loop"] = {"sr": res["average"]["success_rate_mean"], "successes": k, "episodes": n,
                                  "per_task": {t: v["success_rate_mean"] for t, v in res["tasks"].items()}}  # fmt: skip
        rec["steps"] = exp.steps_of(arm)
        per_arm[name]["seeds"][str(seed)] = rec


def study_scale(scale: str, cfg: MechanismConfig, samples_per_scene: int = 0) -> Scale:
    """The study's ``Scale``, which results.json records as its ``scale`` block: what the arms ran with (their
    objective, no Image-BC arm, the samples per scene drawn; ``run_mechanism`` fills those in once sized). The arms
    themselves are built from ``cfg`` (:func:`arms`), so this block only describes them: it must say the same."""
    return Scale(
        scale, tasks=cfg.tasks, ladder=(cfg.demos_per_task,), base_demos=cfg.demos_per_task,
        one_shot_tasks=cfg.tasks, epochs=cfg.epochs, seeds=cfg.seeds, eval_episodes=cfg.eval_episodes,
        eval_repeats=1, state_scenes=cfg.state_scenes, scene_ladder=(), samples_per_scene=samples_per_scene,
        probe_scenes=0, probe_samples_per_scene=0, pretrain_scenes=cfg.pretrain_scenes,
        pretrain_epochs=cfg.pretrain_epochs, pretrain_tower_steps=cfg.pretrain_tower_steps, image_size=cfg.image_size,
        eval_max_steps=cfg.eval_max_steps, bin_sigma=cfg.bin_sigma, token_noise=cfg.token_noise, imagebc=False,
    )  # fmt: skip


def _cached(exp, run: str, key: str, fn) -> Any:
    got = exp.records.get(run, key)
    if got is None:
        got = fn()
        exp.records.put(run, key, got)
    return got


# --------------------------------------------------------------------------- summary and report
def _values(per_arm: dict, name: str, path: tuple[str, ...]) -> dict[str, float]:
    """``{seed: value}`` of one measurement of one arm, for the seeds that have it."""
    out = {}
    for seed, rec in per_arm[name]["seeds"].items():
        v: Any = rec
        for k in path:
            v = v.get(k) if isinstance(v, dict) else None
        if v is not None:
            out[seed] = float(v)
    return out


def _paired(a: dict[str, float], b: dict[str, float]) -> float | None:
    """One-sided paired t p that ``a`` exceeds ``b``, over the seeds both have (None under 2 pairs)."""
    common = sorted(set(a) & set(b))
    return paired_t_greater([a[k] for k in common], [b[k] for k in common]) if len(common) >= 2 else None


def summarise(cfg: MechanismConfig, per_arm: dict) -> dict[str, Any]:
    """Mean and sample std over seeds per arm (std None for one seed), and ROSA's p values against the baseline and
    the shuffled control."""
    s: dict[str, Any] = {}
    for name in per_arm:
        row: dict[str, Any] = {}
        for key, path in (
            ("offline_cm", ("offline", "pos_err_m")),
            ("state_cm", ("state", "pos_err_m")),
            ("state_yaw_deg", ("state", "yaw_err_deg")),
            ("state_gripper", ("state", "gripper_acc")),
            ("sr", ("closed_loop", "sr")),
        ):
            v = _values(per_arm, name, path)
            if key in ("offline_cm", "state_cm"):
                v = {k: 100 * x for k, x in v.items()}
            vals = list(v.values())
            row[key] = {"mean": float(np.mean(vals)), "std": sample_std(vals), "per_seed": v} if v else None
        k = sum(
            int(r["closed_loop"]["successes"]) for r in per_arm[name]["seeds"].values() if "closed_loop" in r
        )
        n = sum(
            int(r["closed_loop"]["episodes"]) for r in per_arm[name]["seeds"].values() if "closed_loop" in r
        )
        row["pooled"] = [k, n] if n else None
        s[name] = row
    tests: dict[str, Any] = {}
    for other in ("baseline", "rosa-shuffled"):
        if other not in s:
            continue
        t: dict[str, Any] = {}
        a, b = s["rosa"], s[other]
        if a["pooled"] and b["pooled"]:
            t["sr_fisher"] = fisher_greater(*a["pooled"], *b["pooled"])
        if a["sr"] and b["sr"]:
            t["sr_paired_t"] = _paired(a["sr"]["per_seed"], b["sr"]["per_seed"])
        if a["offline_cm"] and b["offline_cm"]:  # lower error is better: test other > rosa
            t["offline_paired_t"] = _paired(b["offline_cm"]["per_seed"], a["offline_cm"]["per_seed"])
        tests[f"rosa_vs_{other}"] = t
    s["tests"] = tests
    return s


def _ms(row: dict | None, digits: int = 1) -> str:
    if not row:
        return "-"
    return fmt_ms(row["mean"], row["std"], digits)


def _p(x: float | None) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}"


def _keyframe_rows(res: dict[str, Any], prior: dict[str, Any], trained: list[str]) -> list[list[Any]]:
    """Per task and keyframe index: the prior's and every trained arm's held-out error (cm, mean over seeds)."""
    rows = []
    for task, ks in prior["per_keyframe_m"].items():
        for k in ks:
            vals = [f"{100 * prior['per_keyframe_m'][task][k]:.1f}"]
            for name in trained:
                v = [
                    # A record from before the studies shared one key may lack the per-keyframe split.
                    r["offline"].get("per_keyframe_m", {}).get(task, {}).get(k)
                    for r in res["arms"][name]["seeds"].values()
                ]
                v = [x for x in v if x is not None]
                vals.append(f"{100 * np.mean(v):.1f}" if v else "-")
            rows.append([task, k, *vals])
    return rows


def report(cfg: MechanismConfig, res: dict[str, Any], out: Path) -> Report:
    s = res["summary"]
    rep = Report("ROSA's mechanism: baseline, ROSA and its controls on the same demos")
    rep.text(
        f"{cfg.demos_per_task} expert demos per task on {', '.join(cfg.tasks)}; {len(cfg.seeds)} training seeds; "
        f"{cfg.epochs} epochs from the bundled VLM, the tower trained, soft bin targets {cfg.bin_sigma:g} and "
        f"token noise {cfg.token_noise:g} for every arm. States: {cfg.state_scenes} relevant scenes x "
        f"{res['samples_per_scene']} samples in the demos' feasible workspace. Every arm tokenizes with the demos' "
        f"bounds: identical across arms: **{res['identical_bounds']}**. Closed loop: {cfg.eval_episodes} episodes "
        f"per task and seed (at most {cfg.eval_max_steps} keyframe steps)."
    )
    gm = global_mean_prior_of(res)
    prior = gm["pos_err_m"] * 100
    trained = [a for a in ARMS if a in res["arms"]]
    rows = []
    for name in trained:
        r = s[name]
        pooled = f"{r['pooled'][0]}/{r['pooled'][1]}" if r["pooled"] else "-"
        rows.append([name, _ms(r["sr"]), pooled, _ms(r["offline_cm"], 2), _ms(r["state_cm"], 2),
                     _ms(r["state_yaw_deg"]), _ms(r["state_gripper"], 2)])  # fmt: skip
    rep.table(
        ["arm", "success (%)", "episodes", "held-out keyframe pos err (cm)", "state pos err (cm)",
         "state yaw err (°)", "state gripper acc"],
        rows,
    )  # fmt: skip
    ps = res.get("prior_state")
    rep.text(
        f"Global-mean priors (one training-mean answer for every sample): {prior:.2f} cm on the held-out keyframes "
        "(the training keyframes' mean action, not the data-scale table's per-task-keyframe-mean prior)"
        + (
            f"; on the held-out states {100 * ps['pos_err_m']:.2f} cm, yaw {ps['yaw_err_deg']:.1f}°, gripper "
            f"{ps['gripper_acc']:.2f} (the state pool's mean pose, circular mean yaw, majority gripper)."
            if ps
            else "."
        )
    )
    rep.heading("Does ROSA beat the baseline and the shuffled-label control?")
    t = s["tests"]
    rep.table(
        ["comparison", "success: Fisher p (pooled)", "success: paired t p (seeds)", "keyframe error: paired t p"],
        [[k.replace("_", " "), _p(v.get("sr_fisher")), _p(v.get("sr_paired_t")), _p(v.get("offline_paired_t"))]
         for k, v in t.items()],
    )  # fmt: skip
    rep.text(
        "One-sided: that ROSA succeeds more often, or has the lower keyframe error. Fisher treats the trained "
        "policies as fixed (episode luck only); the paired t-test pairs the arms by training seed."
    )
    rep.heading("The paper at its 50-demo rung (RLBench, 12 tasks)")
    rep.table(["arm", "success (%)"], [["baseline", PAPER_50["baseline"]], ["ROSA", PAPER_50["rosa"]]])
    rep.heading("Held-out keyframe error per keyframe index (cm, mean over seeds)")
    rep.table(["task", "keyframe", "global-mean prior", *trained], _keyframe_rows(res, gm, trained))
    sr_arms = [a for a in trained if s[a]["sr"]]
    if sr_arms:
        chart = bar_chart(
            ["success (%)"], {a: ([s[a]["sr"]["mean"]], [s[a]["sr"]["std"]]) for a in sr_arms},
            out / "success.png", title="closed-loop success, mean ± sample std over seeds",
        )  # fmt: skip
        rep.image(chart, "closed-loop success per arm")
    chart = bar_chart(
        ["held-out keyframe pos err", "state pos err"],
        {a: ([s[a]["offline_cm"]["mean"], s[a]["state_cm"]["mean"]], [s[a]["offline_cm"]["std"], s[a]["state_cm"]["std"]])
         for a in trained if s[a]["offline_cm"] and s[a]["state_cm"]},
        out / "errors.png", ylabel="cm", title="offline errors, mean ± sample std over seeds",
    )  # fmt: skip
    rep.image(chart, "offline errors per arm")
    untrained = [a for a in ARMS if a not in res["arms"]]
    if untrained:
        rep.text(f"Not trained in this run: {', '.join(untrained)} (`--arms`).")
    if res.get("missing"):
        rep.text(
            "Missing from this report (not finished when it was written): " + "; ".join(res["missing"]) + "."
        )
    rep.heading("Reproduce")
    rep.code(res["command"])
    return rep


def recorded_config(results: dict[str, Any]) -> MechanismConfig:
    """The study's config as its results.json records it (lists back to tuples; fields it lacks keep their
    defaults, fields this version no longer has are dropped)."""
    return MechanismConfig(**recorded_fields(MechanismConfig, results["config"]))


def redraw_report(exp: Experiment, results: dict[str, Any]) -> Report:
    """:func:`report` of a results.json, for ``rosa.experiments.registry.redraw``."""
    return report(recorded_config(results), results, exp.out)


def global_mean_prior_of(res: dict[str, Any]) -> dict[str, Any]:
    """The study's global-mean keyframe prior; results written before it had a distinct name call it ``prior``."""
    return res["global_mean_prior"] if "global_mean_prior" in res else res["prior"]


def reproduce_command(scale: str, cfg: MechanismConfig) -> str:
    """The command that gives ``cfg``: the scale and the options that differ from it."""
    base = MECHANISM_SCALES[scale]
    parts = [f"rosa experiment mechanism --scale {scale}"]
    if cfg.arms != base.arms:
        parts.append("--arms " + ",".join(cfg.arms))
    if cfg.closed_loop != base.closed_loop:
        parts.append("--closed-loop " + (",".join(cfg.closed_loop) or "none"))
    if cfg.seeds != base.seeds:
        parts.append("--seeds " + ",".join(str(x) for x in cfg.seeds))
    if cfg.eval_episodes != base.eval_episodes:
        parts.append(f"--eval-episodes {cfg.eval_episodes}")
    return " ".join(parts)


def identical_except(a: ArmSpec, b: ArmSpec, allowed: set[str]) -> list[str]:
    """The ArmSpec fields in which ``a`` and ``b`` differ beyond ``allowed`` (and the name)."""
    da, db = asdict(replace(a, name="")), asdict(replace(b, name=""))
    return sorted(k for k in da if da[k] != db[k] and k not in allowed)
