"""``rosa experiment confirmatory``: one powered, pre-registered test of ROSA's central claim.

Does adding robot-state data (1:4, paper Sec. 3.3) raise closed-loop success over expert data alone, and is it the
state *labels* that do it? Three arms per training seed, differing only in what their names say:

* ``baseline``: expert keyframes only;
* ``rosa``: + robot states at 1:4 from the seed's own state pool (the feasible space of its demos);
* ``rosa-shuffled``: the same state images at 1:4 with their targets permuted among themselves.

Everything else is matched (tested): the paper's objective (one-hot next-token CE: no soft targets, no token
noise), the tower trained, one set of Bounds for every arm and seed (fitted on every seed's demos), the *same number
of optimizer steps* (the baseline sees its demos more often), and the starting VLM. Each seed draws its own demos and
state pool, so the answer is about ROSA rather than one data draw; every arm and seed plays the same evaluation
layouts, so the test is paired by layout within a seed and by seed across seeds
(:func:`rosa.experiments.harness.stats.seed_level_test`). The protocol, its power calculation and the decision rule are in
``docs/research/2026-12-24-confirmatory-protocol.md`` (committed before any result).

The primary start is the ``xs-objects`` VLM: pretrained on the same scenes as the bundled one, but never asked about
the arm, the arm at home, and object positions answered in text, so that its action tokens mean nothing before
fine-tuning. ``start="arm-text"`` is the same recipe with the arm posed and "where is the gripper?" answered in
text too: it sees the arm as a web VLM sees any object, and its action tokens still mean nothing (a pilot's start,
added by the protocol's second amendment). ``start="bundled"`` (the bundled VLM, whose action tokens already mean
image positions) is secondary.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.architectures import keyframe_analysis, keyframe_tables, write_comparison
from rosa.experiments.harness import offline
from rosa.experiments.harness.paired import (
    cached_record,
    episodes_of,
    episodes_recorded,
    run_bounds,
    study_statuses,
    success_matrix,
)
from rosa.experiments.harness.report import Report, bar_chart
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec
from rosa.experiments.harness.stats import (
    fisher_greater,
    layout_differences,
    seed_level_test,
    sign_flip_greater,
    two_way_bootstrap_ci,
)
from rosa.experiments.harness.study import Experiment, paired_study_scale

ARMS = ("baseline", "rosa", "rosa-shuffled")
STARTS = ("objects", "arm-text", "bundled")
# The architectures whose starting VLMs the studies pretrain: keypoints and patch tokens.
PRESETS = ("xs", "xs-vit")
PAPER_50 = {"baseline": 18.6, "rosa": 25.7}  # Tab. 1, 50 demos: the +7.1 points the study is powered for
PAPER_RATIO = 0.25  # the paper's state:action ratio (1:4); a study at another keeps its own results folder
STATE_GOAL_CM = 5.0  # the manipulation check: ROSA's held-out state position error, mean over seeds
EFFECT = (
    0.07  # the paper's effect size at 50 demos (fraction): the interval must exclude it for a powered null
)


@dataclass(frozen=True)
class ConfirmatoryConfig:
    """One confirmatory study. The defaults are the protocol's (docs/research/2026-12-24-confirmatory-protocol.md)."""

    tasks: tuple[str, ...] = ("pick_place", "slide_block", "open_drawer")
    """Tasks of every arm's demos, of the state pools' scenes and of the evaluation."""
    demos_per_task: int = field(default=50, metadata={"range": (1, None)})
    """Expert demos per task: the paper's 50-demo rung."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7)
    """Training seeds; each draws its own demos and state pool."""
    # The length a pilot passed the manipulation check at (6000, with start "arm-text" and state_scenes 2000:
    # docs/research/2026-12-24-confirmatory-pilot.md; the study passes both as flags, since the recorded pilots'
    # file names are relative to this default pool).
    steps: int = field(default=6000, metadata={"range": (1, None)})
    """Optimizer steps of every arm (the baseline sees its demos more often). The study refuses to start until a
    recorded pilot passed the manipulation check at this length (--require-pilot)."""
    ratio: float = field(default=PAPER_RATIO, metadata={"range": (0.0, 1.0)})
    """State:action ratio of the ROSA arms (the paper's 1:4)."""
    state_scenes: int = field(default=100, metadata={"range": (2, None)})
    """Scenes of each seed's state pool."""
    samples_per_scene: int = field(default=20, metadata={"range": (1, None)})
    """Robot states per scene."""
    eval_episodes: int = field(default=68, metadata={"range": (1, None)})
    """Layouts per task; every arm and seed plays the same ones."""
    eval_max_steps: int = field(default=25, metadata={"range": (1, None)})
    """Keyframe moves per episode."""
    heldout_state_scenes: int = field(default=30, metadata={"range": (2, None)})
    """Scenes of the manipulation check's states, other scenes than any training pool's."""
    heldout_demos: int = field(default=10, metadata={"range": (1, None)})
    """Held-out demos per task, for the offline keyframe error (secondary)."""
    start: str = "objects"
    """Starting VLM: 'objects' (never asked about the arm), 'arm-text' (asked where the gripper is, answered in
    text) or 'bundled' (answered in action tokens)."""
    arms: tuple[str, ...] = ARMS
    """Arms to train: 'baseline', 'rosa' and optionally 'rosa-shuffled'."""
    image_size: int = field(default=96, metadata={"range": (16, None)})
    """Image side in pixels (the xs preset's)."""
    preset: str = "xs"
    """Model preset, i.e. the architecture: 'xs' (keypoint tower) or 'xs-vit' (patch-token ViT, as the paper's
    LLaVA), with the start's recipe pretrained for it."""
    lr: float | None = field(default=None, metadata={"range": (0.0, None)})
    """Learning rate (None: TrainConfig's, the fine-tuning rate from a VLM)."""
    pretrain_scenes: int | None = None
    """Scenes of the starting VLM's pretraining (None: the start's bundled recipe)."""
    pretrain_epochs: int | None = None
    """Epochs of the starting VLM's pretraining (None: the recipe's)."""
    pretrain_tower_steps: int | None = None
    """Tower steps of the starting VLM's pretraining (None: the recipe's)."""

    def __post_init__(self) -> None:
        checks = [
            ("seeds", len(self.seeds) >= 2 and len(set(self.seeds)) == len(self.seeds), "two or more distinct seeds"),
            ("demos_per_task", self.demos_per_task >= 1, "an integer >= 1"),
            ("steps", self.steps >= 1, "an integer >= 1"),
            ("ratio", 0 < self.ratio <= 1, "a number in (0, 1]"),
            ("state_scenes", self.state_scenes >= 2, "an integer >= 2"),
            ("samples_per_scene", self.samples_per_scene >= 1, "an integer >= 1"),
            ("eval_episodes", self.eval_episodes >= 1, "an integer >= 1"),
            ("start", self.start in STARTS, f"one of {list(STARTS)}"),
            ("preset", self.preset in PRESETS, f"one of {list(PRESETS)}"),
            ("arms", "baseline" in self.arms and "rosa" in self.arms and set(self.arms) <= set(ARMS),
             f"'baseline', 'rosa' and optionally 'rosa-shuffled' (valid: {list(ARMS)})"),
        ]  # fmt: skip
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(
                    f"ConfirmatoryConfig.{name}: expected {expected}, got {getattr(self, name)!r}"
                )


SCALES = {
    "default": ConfirmatoryConfig(),
    # Structure only (tests): one task, two seeds, a few steps; its own tiny VLM.
    "tiny": ConfirmatoryConfig(
        tasks=("pick_place",), demos_per_task=3, seeds=(0, 1), steps=4, state_scenes=3, samples_per_scene=4,
        eval_episodes=2, eval_max_steps=3, heldout_state_scenes=2, heldout_demos=2, pretrain_scenes=8,
        pretrain_epochs=1, pretrain_tower_steps=20,
    ),
}  # fmt: skip


def pretrain_spec(cfg: ConfirmatoryConfig) -> PretrainSpec:
    """The starting VLM: ``objects`` asks for the recipe of the bundled ``xs-objects`` VLM; ``arm-text`` for the
    bundled recipe with every where answer in text (the arm posed and asked about, never in action tokens)."""
    base = PretrainSpec(cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, 0, cfg.pretrain_tower_steps)
    if cfg.start == "objects":
        return replace(base, arm_fraction=0.0, where_answer="text")
    if cfg.start == "arm-text":
        return replace(base, where_answer="text")
    return base


def demos_spec(cfg: ConfirmatoryConfig, seed: int) -> DemoSpec:
    # Each training seed draws its own demos (disjoint episode seeds: derived from the base seed).
    return DemoSpec(cfg.tasks, cfg.demos_per_task, seed=seed, image_size=cfg.image_size)


def state_spec(cfg: ConfirmatoryConfig, seed: int) -> StateSpec:
    return StateSpec(
        "relevant", cfg.state_scenes, cfg.samples_per_scene, tasks=cfg.tasks, seed=seed, image_size=cfg.image_size,
        workspace_from=demos_spec(cfg, seed),
    )  # fmt: skip


def arms(cfg: ConfirmatoryConfig, seed: int) -> dict[str, ArmSpec]:
    """Every arm of one seed. They differ only in the fields their names say (tested)."""
    common = dict(
        demos=demos_spec(cfg, seed), preset=cfg.preset, seed=seed, max_steps=cfg.steps, lr=cfg.lr,
        bin_sigma=0.0, token_noise=0.0, freeze_vision=False,
        # One set of bins for every arm and seed: every seed's demos together fix them.
        bounds_from=tuple(demos_spec(cfg, s) for s in cfg.seeds),
    )  # fmt: skip
    st = state_spec(cfg, seed)
    out = {
        "baseline": ArmSpec("baseline", **common),
        "rosa": ArmSpec("rosa", states=st, ratio=cfg.ratio, **common),
        "rosa-shuffled": ArmSpec(
            "rosa-shuffled", states=st, ratio=cfg.ratio, shuffle_state_labels=True, **common
        ),
    }
    return {k: v for k, v in out.items() if k in cfg.arms}


def heldout_states_spec(cfg: ConfirmatoryConfig) -> StateSpec:
    # Seed 999: scenes no training pool uses; the manipulation check never touches an evaluation layout.
    return StateSpec(
        "relevant", cfg.heldout_state_scenes, 10, tasks=cfg.tasks, seed=999, image_size=cfg.image_size,
        workspace_from=demos_spec(cfg, cfg.seeds[0]),
    )  # fmt: skip


def config_of(scale: str) -> ConfirmatoryConfig:
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; valid: {sorted(SCALES)}")
    return SCALES[scale]


def ratio_label(ratio: float) -> str:
    """``1to2`` for 0.5, ``1to1`` for 1.0; the number itself where 1/ratio is no integer."""
    inv = 1 / ratio
    return f"1to{round(inv)}" if abs(inv - round(inv)) < 1e-9 else f"ratio-{ratio:g}"


def experiment_for(
    cfg: ConfirmatoryConfig, scale: str, results_root: str | Path, workers: int, progress: bool
):
    """The shared plumbing (workspace, run records, output dir) for ``cfg``, its start VLM set."""

    sc = paired_study_scale(scale, cfg)
    # One results folder per start and architecture; the keypoint model's names predate the option.
    name = "confirmatory" + ("" if cfg.start == "objects" else f"-{cfg.start}")
    name += "" if cfg.preset == "xs" else f"-{cfg.preset}"
    # Another state:action ratio keeps its own pilot gate and table beside the paper's 1:4.
    name += "" if cfg.ratio == PAPER_RATIO else f"-{ratio_label(cfg.ratio)}"
    exp = Experiment(name, sc, results_root, workers, progress)
    exp.pre = pretrain_spec(cfg)
    return exp


def run_confirmatory(
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    finished_only: bool = False,
    only: tuple[tuple[str, int], ...] | None = None,
    require_pilot: bool | None = None,
    **overrides: Any,
) -> Path:
    """Train, measure and report every arm and seed (cached and resumable like every experiment); returns the
    output dir. ``finished_only``: train and evaluate nothing, report what exists and name what is missing.
    ``only``: train and evaluate just these ``(arm, seed)`` pairs (e.g. one per process or machine; the run records
    gather them), reporting the others as far as they exist. ``require_pilot`` (default: at the default scale):
    train nothing unless a recorded pilot passed the manipulation check at ``cfg.steps`` with this state pool."""

    cfg = replace(config_of(scale), **overrides)
    unknown = [f"{a}:{s}" for a, s in only or () if a not in cfg.arms or s not in cfg.seeds]
    if unknown:
        raise ValueError(
            f"--runs: {unknown} are not arm:seed pairs of this study (arms {list(cfg.arms)}, seeds {list(cfg.seeds)})"
        )
    exp = experiment_for(cfg, scale, results_root, workers, progress)
    if (scale == "default" if require_pilot is None else require_pilot) and not finished_only:
        _check_pilot(cfg, scale, exp.out)
    ev = EvalSpec(cfg.tasks, cfg.eval_episodes, 1, cfg.eval_max_steps, workers=workers)
    # A report of finished runs names its held-out sets without collecting them: the records hold every figure.
    held_states = exp.ws.states(heldout_states_spec(cfg), make=not finished_only)
    held = exp.ws.demos(
        DemoSpec(cfg.tasks, cfg.heldout_demos, seed=999, image_size=cfg.image_size), make=not finished_only
    )

    per_arm: dict[str, dict[str, Any]] = {name: {"seeds": {}} for name in cfg.arms}
    missing: list[str] = []
    for seed in cfg.seeds:
        for name, arm in arms(cfg, seed).items():
            run_dir = exp.ws.run_dir(arm, exp.pre)
            key = exp.ws.eval_name(ev)
            # Evaluated in this workspace but not yet recorded counts too: recording it reads nothing new.
            done = episodes_recorded(exp, run_dir.name, [ev]) or (run_dir / key / "eval.json").exists()
            skip = finished_only or (only is not None and (name, seed) not in only)
            if skip and not done:
                missing.append(f"{name} seed {seed}")
                continue
            rec: dict[str, Any] = {"run": run_dir.name}
            res = exp.evaluate(arm, ev)
            rec["closed_loop"] = {
                "sr": res["average"]["success_rate_mean"],
                "per_task": {t: v["success_rate_mean"] for t, v in res["tasks"].items()},
            }
            rec["episodes"] = cached_record(
                exp, run_dir.name, f"episodes-{key}", lambda a=arm: episodes_of(exp, a, ev)
            )
            rec["state"] = cached_record(
                exp, run_dir.name, f"states-{held_states.name}", lambda a=arm: offline.state_error(exp.ws.train(a, exp.pre), held_states)
            )  # fmt: skip
            rec["keyframes"] = cached_record(
                exp, run_dir.name, f"keyframes-{held.name}", lambda a=arm: offline.keyframe_error(exp.ws.train(a, exp.pre), held)
            )  # fmt: skip
            rec["steps"] = exp.steps_of(arm)
            rec["objective"] = {"bin_sigma": arm.bin_sigma, "token_noise": arm.token_noise}
            rec["bounds"] = cached_record(
                exp, run_dir.name, "bounds", lambda a=arm: run_bounds(exp.ws.train(a, exp.pre))
            )
            per_arm[name]["seeds"][str(seed)] = rec
    results = {
        "config": asdict(cfg),
        "start": {"spec": asdict(exp.pre), "init": _init_of(exp, cfg)},
        "arms": per_arm,
        "analysis": analyse(cfg, per_arm),
        "data": {"heldout_states": held_states.name, "heldout_demos": held.name},
        "command": reproduce_command(scale, cfg),
        "missing": missing,
    }
    return exp.write(results, report(cfg, results, exp.out))


def study_status(
    scale: str = "default", results_root: str | Path = "results", **overrides: Any
) -> list[dict]:
    """Every arm and seed of the study with where its run stands (:func:`rosa.experiments.harness.paired.run_status`): trains, measures and reads
    no outcome, so a running pre-registered study can be followed without being looked at."""
    cfg = replace(config_of(scale), **overrides)
    exp = experiment_for(cfg, scale, results_root, 1, False)
    ev = EvalSpec(cfg.tasks, cfg.eval_episodes, 1, cfg.eval_max_steps)
    return study_statuses(exp, cfg.seeds, lambda seed: arms(cfg, seed), [ev])


def compare_presets(
    presets: tuple[str, ...], scale: str = "default", results_root: str | Path = "results", **overrides: Any
) -> Path:
    """Both architectures' studies reported from their finished runs (nothing trains), then the architecture
    hypothesis (:mod:`rosa.experiments.architectures`), the first preset the reference; returns its output dir."""
    if len(presets) != 2 or len(set(presets)) != 2:
        raise ValueError(
            f"--compare-presets: expected two distinct presets such as 'xs,xs-vit', got {list(presets)}"
        )
    overrides.pop("preset", None)
    dirs = {
        p: run_confirmatory(scale, results_root, 1, False, finished_only=True, preset=p, **overrides)
        for p in presets
    }
    first = dirs[presets[0]]
    return write_comparison(dirs, first.with_name(f"{first.name}-architectures"))


def _check_pilot(cfg: ConfirmatoryConfig, scale: str, out: Path) -> None:
    """The protocol's gate: no study run before a pilot fixed L (its choice recorded in ``pilot*.json``)."""
    path = out / f"{pilot_stem(cfg, scale)}.json"
    choice = json.loads(path.read_text()).get("choice", "") if path.is_file() else "no pilot recorded"
    if choice != f"L = {cfg.steps}":
        raise ValueError(
            f"the protocol starts no study run before a pilot passes the manipulation check at --steps {cfg.steps} "
            f"with --state-scenes {cfg.state_scenes}; {path}: {choice!r}. Run `rosa experiment confirmatory --pilot "
            f"{cfg.steps}` first (docs/research/2026-12-24-confirmatory-protocol.md), or pass --no-require-pilot"
            + (
                ""
                if path.is_file()
                else f"; a pilot committed elsewhere is read from --results: copy it to {path}"
            )
        )


def _init_of(exp, cfg: ConfirmatoryConfig) -> str:
    """The starting VLM's path as a run key names it (portable), without pretraining anything."""
    return exp.ws._init_key(str(exp.ws.pretrained(exp.pre, make=False)))


def analyse(cfg: ConfirmatoryConfig, per_arm: dict) -> dict[str, Any]:
    """The protocol's analysis over the seeds every arm has finished: the primary test, the interval, the
    manipulation check, the matched-design checks, the secondary figures and the verdict."""
    done = [str(s) for s in cfg.seeds if all(str(s) in per_arm[a]["seeds"] for a in cfg.arms)]
    out: dict[str, Any] = {"seeds_complete": done, "seeds_planned": len(cfg.seeds)}
    if not done:
        out["verdict"] = "not run"
        return out
    mats, layouts = {}, None
    for a in cfg.arms:
        mats[a], lay = success_matrix(per_arm, a, done)
        if layouts is not None and lay != layouts:
            raise ValueError(f"{a}: played other layouts than {cfg.arms[0]}; the pairing is broken")
        layouts = lay
    per: dict[str, Any] = {}
    for a in cfg.arms:
        sr = 100 * mats[a].mean(axis=1)
        state = [100 * per_arm[a]["seeds"][s]["state"]["pos_err_m"] for s in done]
        per[a] = {
            "sr_per_seed": sr.tolist(),
            "sr_mean": float(sr.mean()),
            "sr_std": float(sr.std(ddof=1)) if len(sr) > 1 else None,
            "successes": int(mats[a].sum()),
            "episodes": int(mats[a].size),
            "state_cm_per_seed": state,
            "state_cm_mean": float(np.mean(state)),
            "state_yaw_deg_mean": float(np.mean([per_arm[a]["seeds"][s]["state"]["yaw_err_deg"] for s in done])),
            "state_gripper_mean": float(np.mean([per_arm[a]["seeds"][s]["state"]["gripper_acc"] for s in done])),
            "keyframe_cm_mean": float(np.mean([100 * per_arm[a]["seeds"][s]["keyframes"]["pos_err_m"] for s in done])),
            "steps": sorted({int(per_arm[a]["seeds"][s]["steps"]) for s in done}),
        }  # fmt: skip
    out["arms"] = per
    tests: dict[str, Any] = {}
    for other in [a for a in ("baseline", "rosa-shuffled") if a in cfg.arms]:
        a, b = mats["rosa"], mats[other]
        t: dict[str, Any] = {"primary": seed_level_test(a, b) if len(done) >= 2 else None}
        t["layout_sign_flip_p"] = sign_flip_greater(layout_differences(a, b))
        t["two_way_bootstrap_95"] = list(two_way_bootstrap_ci(a - b))
        t["fisher_pooled_p"] = fisher_greater(int(a.sum()), a.size, int(b.sum()), b.size)
        tests[f"rosa_vs_{other}"] = t
    out["tests"] = tests
    bounds = {json.dumps(per_arm[a]["seeds"][s]["bounds"]) for a in cfg.arms for s in done}
    steps = {st for a in cfg.arms for st in per[a]["steps"]}
    out["checks"] = {
        "identical_bounds": len(bounds) == 1,
        "identical_steps": len(steps) == 1,
        # The paper's one-hot next-token CE on every arm (no soft bin targets, no token noise).
        "one_hot_ce": all(
            per_arm[a]["seeds"][s].get("objective", {}).get("bin_sigma", 0) == 0
            and per_arm[a]["seeds"][s].get("objective", {}).get("token_noise", 0) == 0
            for a in cfg.arms
            for s in done
        ),
        "steps": sorted(steps),
        "same_layouts": True,  # success_matrix raised otherwise
        "layouts_per_seed": len(layouts or []),
        "manipulation": per["rosa"]["state_cm_mean"] <= STATE_GOAL_CM,
    }
    # The architecture hypothesis' secondary split (records from before the per-keyframe figures lack it).
    if all("per_keyframe_m" in per_arm[a]["seeds"][s]["keyframes"] for a in cfg.arms for s in done):
        out["keyframes"] = keyframe_analysis(per_arm, cfg.arms, done)
    out["verdict"] = verdict(cfg, out)
    return out


def verdict(cfg: ConfirmatoryConfig, a: dict[str, Any]) -> str:
    """The protocol's decision rule, word for word (docs/research/2026-12-24-confirmatory-protocol.md)."""
    if len(a["seeds_complete"]) < len(cfg.seeds):
        return f"incomplete: {len(a['seeds_complete'])} of {len(cfg.seeds)} seeds; no verdict before all have run"
    c = a["checks"]
    if not (c["identical_bounds"] and c["identical_steps"] and c.get("one_hot_ce", True)):
        return "invalid: the arms differ in bounds or optimizer steps, or an arm is not on one-hot CE"
    if not c["manipulation"]:
        return "inconclusive: the manipulation check failed (ROSA did not learn the state), so the mechanism was not tested"
    t = a["tests"]
    vs_base = t["rosa_vs_baseline"]["primary"]
    vs_shuf = t.get("rosa_vs_rosa-shuffled", {}).get("primary")
    if vs_base["p"] < 0.05 and vs_shuf is not None and vs_shuf["p"] < 0.05:
        return (
            "ROSA helps: it beats the baseline and the shuffled-label control (primary test, p < 0.05 each)"
        )
    if vs_base["high"] < EFFECT:
        return (
            f"no effect of the paper's size: the 95 % interval of ROSA - baseline, [{100 * vs_base['low']:+.1f}, "
            f"{100 * vs_base['high']:+.1f}] points, excludes +{100 * EFFECT:.0f}"
        )
    return "inconclusive: neither rule is met"


# --------------------------------------------------------------------------- report
def _fmt_p(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def report(cfg: ConfirmatoryConfig, res: dict[str, Any], out: Path) -> Report:
    a = res["analysis"]
    rep = Report("ROSA decided: the confirmatory test")
    rep.text(
        f"{cfg.demos_per_task} demos per task on {', '.join(cfg.tasks)}, each seed its own demos and state pool "
        f"({cfg.state_scenes} scenes x {cfg.samples_per_scene}); {cfg.steps} optimizer steps for every arm; one-hot "
        f"CE; tower trained; start: the `{cfg.start}` VLM. Closed loop: {cfg.eval_episodes} layouts per task, the "
        f"same for every arm and seed. Seeds complete: {len(a['seeds_complete'])} of {a['seeds_planned']}."
    )
    rep.text(f"**Verdict: {a['verdict']}.**")
    if "arms" not in a:
        rep.heading("Reproduce").code(res["command"])
        return rep
    rows = []
    for name, r in a["arms"].items():
        sd = "-" if r["sr_std"] is None else f"{r['sr_std']:.1f}"
        rows.append([name, f"{r['sr_mean']:.1f} ± {sd}", f"{r['successes']}/{r['episodes']}",
                     " / ".join(f"{x:.1f}" for x in r["sr_per_seed"]), f"{r['state_cm_mean']:.2f}",
                     f"{r['state_yaw_deg_mean']:.1f}", f"{r['state_gripper_mean']:.2f}", f"{r['keyframe_cm_mean']:.2f}",
                     ",".join(map(str, r["steps"]))])  # fmt: skip
    rep.table(
        ["arm", "success % (mean ± sample std over seeds)", "episodes", "per seed", "state pos err (cm)",
         "state yaw err (°)", "state gripper acc", "held-out keyframe err (cm)", "steps"],
        rows,
    )  # fmt: skip
    rep.heading("Tests (one-sided, that ROSA succeeds more often)")
    trows = []
    for k, t in a["tests"].items():
        p = t["primary"]
        ci = "-" if p is None else f"[{100 * p['low']:+.1f}, {100 * p['high']:+.1f}]"
        diff = "-" if p is None else f"{100 * p['mean']:+.1f}"
        bs = t["two_way_bootstrap_95"]
        trows.append([k.replace("_", " "), diff, _fmt_p(p and p["p"]), ci, _fmt_p(p and p["t_p"]),
                      _fmt_p(t["layout_sign_flip_p"]),
                      f"[{100 * bs[0]:+.1f}, {100 * bs[1]:+.1f}]", _fmt_p(t["fisher_pooled_p"])])  # fmt: skip
    rep.table(
        ["comparison", "difference (points)", "primary p", "primary 95 % interval", "t-test p over seeds (secondary)",
         "layout sign-flip p (secondary)",
         "two-way bootstrap 95 % (secondary)", "Fisher pooled p (secondary)"],
        trows,
    )  # fmt: skip
    rep.text(
        "Primary: each seed's success difference paired by layout, then an exact one-sided sign-flip test over seeds, "
        "and the interval that inverts it (rosa.experiments.harness.stats.seed_level_test). The t-test p over the same "
        "per-seed differences is reported beside it. The layout sign-flip and Fisher p treat the trained runs as fixed "
        "and run anticonservative when runs vary; they are reported, not decided on."
    )
    c = a["checks"]
    rep.text(
        f"Checks: identical bounds {c['identical_bounds']}; identical steps {c['identical_steps']} ({c['steps']}); "
        f"one-hot CE on every arm {c.get('one_hot_ce')}; "
        f"{c['layouts_per_seed']} paired layouts per seed; manipulation check (ROSA's held-out state error <= "
        f"{STATE_GOAL_CM:g} cm) {'passed' if c['manipulation'] else 'failed'}. The paper at 50 demos: "
        f"{PAPER_50['baseline']} -> {PAPER_50['rosa']} %."
    )
    chart = bar_chart(
        ["success (%)"],
        {n: ([r["sr_mean"]], [r["sr_std"] or 0.0]) for n, r in a["arms"].items()},
        out / "success.png",
        title="closed-loop success, mean ± sample std over seeds",
    )
    rep.image(chart, "closed-loop success per arm")
    if "keyframes" in a:
        keyframe_tables(rep, a["keyframes"])
    if res.get("missing"):
        rep.text("Missing (not finished when this was written): " + "; ".join(res["missing"]) + ".")
    rep.heading("Reproduce")
    rep.code(res["command"])
    return rep


def reproduce_command(scale: str, cfg: ConfirmatoryConfig) -> str:
    base = SCALES[scale]
    parts = [f"rosa experiment confirmatory --scale {scale}"]
    if cfg.preset != base.preset:
        parts.append(f"--preset {cfg.preset}")
    if cfg.start != base.start:
        parts.append(f"--start {cfg.start}")
    if cfg.seeds != base.seeds:
        parts.append("--seeds " + ",".join(map(str, cfg.seeds)))
    if cfg.steps != base.steps:
        parts.append(f"--steps {cfg.steps}")
    if cfg.state_scenes != base.state_scenes:
        parts.append(f"--state-scenes {cfg.state_scenes}")
    if cfg.arms != base.arms:
        parts.append("--arms " + ",".join(cfg.arms))
    return " ".join(parts)


def pilot_stem(cfg: ConfirmatoryConfig, scale: str = "default") -> str:
    """``pilot``, or ``pilot-<N>-scenes`` for a state pool other than the scale's."""
    return "pilot" if cfg.state_scenes == SCALES[scale].state_scenes else f"pilot-{cfg.state_scenes}-scenes"
