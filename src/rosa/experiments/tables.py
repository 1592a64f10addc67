"""The paper's experiments as commands: data scale (Tab. 1 / Fig. 5), one-shot (Tab. 2), state ratio
(Tab. 5), scene type and quantity (Tab. 6) and the linear probe (Tab. 7).

Method (see the README for the reasoning):

* every configuration is trained with ``len(scale.seeds)`` seeds (>= 3 at the default scale) and
  evaluated closed-loop (``scale.eval_episodes`` per task); we report mean +- std over seeds;
* budgets follow the paper: the same number of *epochs* over each run's training set, so ROSA sees
  the expert data as often as the baseline, plus the state samples. A compute-matched ROSA row (the
  baseline's optimisation steps) is reported beside it, because a fixed step budget gives ROSA ~20 %
  fewer passes over the expert data;
* the predict-the-mean prior's held-out keyframe error is printed beside every data-scale rung: a
  rung where both arms are no better than the prior says nothing about ROSA;
* fine-tuning starts from the pretrained tiny VLM; random-init starts are an extra row;
* Image-BC is the non-VLA reference where the paper's tables have non-VLA rows.

Outputs: ``results/<experiment>/results.json``, ``table.md`` (paper numbers in adjacent columns) and
PNG plots. Stage outputs are cached under ``results/work[-<scale>]``, shared by all experiments and runs.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from rosa.atomic import atomic_write_json
from rosa.experiments.records import RunRecords
from rosa.experiments.report import Report, bar_chart, line_chart
from rosa.experiments.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec, Workspace
from rosa.experiments.stats import fisher_greater, successes
from rosa.provenance import provenance

# Numbers reported in the paper (RLBench, 12 tasks; success rate %).
PAPER = {
    "data-scale": {
        "demos": [50, 100, 200, 400, 500],
        "baseline": [18.6, 52.3, 78.8, 86.1, 90.5],
        "rosa": [25.7, 63.7, 80.1, 88.0, 92.1],
    },
    "one-shot": {
        "tasks": ["turn tap", "put money in safe", "push buttons"],
        "baseline": [0, 0, 0],
        "rosa": [4, 4, 32],
    },
    "ratio": {"ratio": [0, 1 / 8, 1 / 4, 1 / 2], "sr": [52.3, 56.0, 63.7, 58.7]},
    "scenes": {
        "rows": [
            ("relevant", 50, 58.1),
            ("relevant", 100, 63.7),
            ("relevant", 200, 62.9),
            ("irrelevant", 100, 63.7),
        ]
    },
    "probe": {"rows": [("VLM", 0, 5.2), ("baseline", 61, 2.1), ("ROSA", 92, 1.4)]},
}
EXPERIMENTS = ("data-scale", "one-shot", "ratio", "scenes", "probe")


@dataclass(frozen=True)
class Scale:
    """How big an experiment run is. ``tiny`` is for tests (minutes); ``default`` for 2-core machines."""

    name: str
    tasks: tuple[str, ...]
    ladder: tuple[int, ...]  # demos per task for data-scale (paper: 50, 100, 200, 400, 500 over 12 tasks)
    base_demos: int  # demos per task for the analyses (paper: 100)
    one_shot_tasks: tuple[str, ...]
    epochs: int
    seeds: tuple[int, ...]
    eval_episodes: int
    eval_repeats: int
    state_scenes: int  # relevant scenes of the default ROSA arm (paper: 100)
    scene_ladder: tuple[int, ...]  # paper: 50, 100, 200
    samples_per_scene: int
    probe_scenes: int
    probe_samples_per_scene: int
    pretrain_scenes: int | None  # None: PretrainConfig's default (the bundled VLM's recipe)
    pretrain_epochs: int | None
    pretrain_tower_steps: int | None
    image_size: int = 96
    imagebc: bool = True
    # Data-scale rungs that also get random-init rows. Random-init arms train the whole tower (~1.5x the
    # steps' cost), so the default scale adds them at the analyses' rung only, not at every rung.
    random_init_rungs: tuple[int, ...] = ()
    # Keyframe steps per evaluation episode (the paper's protocol: 25). A failing policy runs every episode to
    # this limit, so it sets the evaluation cost; the tiny scale checks structure, not numbers, and caps it.
    eval_max_steps: int = 25


SCALES: dict[str, Scale] = {
    "tiny": Scale(
        "tiny",
        tasks=("pick_place",),
        ladder=(2, 4),
        base_demos=3,
        one_shot_tasks=("pick_place",),
        epochs=1,
        seeds=(0,),
        eval_episodes=2,
        eval_repeats=1,
        state_scenes=4,
        scene_ladder=(2, 4),
        samples_per_scene=4,
        probe_scenes=4,
        probe_samples_per_scene=3,
        pretrain_scenes=8,
        pretrain_epochs=1,
        pretrain_tower_steps=20,
        imagebc=True,
        random_init_rungs=(4,),
        eval_max_steps=8,
    ),
    "default": Scale(
        "default",
        tasks=("pick_place", "slide_block", "open_drawer"),
        ladder=(5, 10, 20, 40),
        base_demos=20,
        one_shot_tasks=("pick_place", "slide_block", "open_drawer"),
        epochs=30,
        seeds=(0, 1, 2),
        eval_episodes=25,
        eval_repeats=1,
        state_scenes=100,
        scene_ladder=(50, 100, 200),
        samples_per_scene=8,
        probe_scenes=60,
        probe_samples_per_scene=10,
        pretrain_scenes=None,
        pretrain_epochs=None,
        pretrain_tower_steps=None,
        random_init_rungs=(20,),
    ),
}


def get_scale(name: str) -> Scale:
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; valid: {sorted(SCALES)}")
    return SCALES[name]


class Experiment:
    """Shared plumbing: the workspace, arm construction, seed aggregation and output writing."""

    def __init__(
        self,
        name: str,
        scale: Scale,
        results_root: str | Path = "results",
        workers: int = 2,
        progress: bool = True,
    ) -> None:
        self.name, self.scale = name, scale
        suffix = "" if scale.name == "default" else f"-{scale.name}"
        self.out = Path(results_root) / f"{name}{suffix}"
        # One workspace per scale, shared by all experiments: the ratio, scene and probe studies reuse
        # the same baseline and ROSA runs, and every dataset is collected once.
        # Runs keep only their final checkpoint: 30 epoch checkpoints x 15 MB x ~100 runs would fill the disk.
        self.ws = Workspace(
            Path(results_root) / f"work{suffix}", workers=workers, progress=progress, prune_checkpoints=True
        )
        # The workspace is a cache that a fresh machine lacks; the records are committed with the results.
        self.records = RunRecords(Path(results_root) / f"run-records{suffix}.json")
        self.pre = PretrainSpec(
            "xs", scale.pretrain_scenes, scale.pretrain_epochs, 0, scale.pretrain_tower_steps
        )
        self.ev = EvalSpec(
            scale.tasks, scale.eval_episodes, scale.eval_repeats, scale.eval_max_steps, workers=workers
        )
        self.console, self._arms = Console(stderr=True), 0

    def demos(self, n: int, tasks: tuple[str, ...] | None = None) -> DemoSpec:
        return DemoSpec(tasks or self.scale.tasks, n, seed=0, image_size=self.scale.image_size)

    def heldout_demos(self, tasks: tuple[str, ...] | None = None) -> DemoSpec:
        # Different seed base than any training demo set: layouts never repeat a training episode's.
        return DemoSpec(
            tasks or self.scale.tasks,
            max(2, self.scale.ladder[0]),
            seed=999,
            image_size=self.scale.image_size,
        )

    def states(
        self,
        scenes: str = "relevant",
        num: int | None = None,
        tasks: tuple[str, ...] | None = None,
        workspace_from: DemoSpec | None = None,
    ) -> StateSpec:
        """``workspace_from``: the arm's demos, whose keyframes fix the feasible workspace (None: the wide one)."""
        # Irrelevant scenes are the simulator's own non-benchmark scene set-ups: no task names.
        names = (tasks or self.scale.tasks) if scenes == "relevant" else ()
        return StateSpec(
            scenes,
            num or self.scale.state_scenes,
            self.scale.samples_per_scene,
            tasks=names,
            seed=0,
            image_size=self.scale.image_size,
            workspace_from=workspace_from,
        )

    def arm(
        self,
        name: str,
        demos: DemoSpec,
        seed: int,
        ratio: float = 0.0,
        states: StateSpec | None = None,
        **kw: Any,
    ) -> ArmSpec:
        if ratio > 0 and states is None:
            states = self.states(tasks=demos.tasks, workspace_from=demos)
        return ArmSpec(
            name, demos, states if ratio > 0 else None, ratio, epochs=self.scale.epochs, seed=seed, **kw
        )

    def evaluate(self, arm: ArmSpec, ev: EvalSpec | None = None) -> dict:
        # One line per arm, so a log of an hours-long study says where it is and what was reused.
        self._arms += 1
        ev = ev or self.ev
        run = self.ws.run_dir(arm, self.pre)
        key = self.ws.eval_name(ev)
        recorded = self.records.get(run.name, key)
        status = "cached" if (run / "final").exists() else "recorded" if recorded is not None else "training"
        steps = f", {arm.max_steps} steps" if arm.max_steps else ""
        self.console.print(
            f"[bold]{self.name}[/] arm {self._arms}: {arm.name}, {arm.demos.demos_per_task} demos/task, "
            f"ratio {arm.ratio:g}{steps}, seed {arm.seed} -> {run.name} ({status})",
            highlight=False,
            soft_wrap=True,
        )
        if recorded is not None:
            return recorded
        res = self.ws.evaluate(arm, ev, self.pre)
        self.records.put(run.name, key, res)
        return res

    def over_seeds(self, make_arm, ev: EvalSpec | None = None) -> dict:
        """Train+evaluate ``make_arm(seed)`` for every seed; SR mean +- std over seeds."""
        avgs, per_task, runs, counts = [], {}, [], []
        for s in self.scale.seeds:
            arm = make_arm(s)
            res = self.evaluate(arm, ev)
            runs.append(str(self.ws.run_dir(arm, self.pre)))
            avgs.append(res["average"]["success_rate_mean"])
            counts.append(successes(res))
            for t, v in res["tasks"].items():
                per_task.setdefault(t, []).append(v["success_rate_mean"])
        return {
            "sr_mean": float(np.mean(avgs)),
            "sr_std": float(np.std(avgs)),
            "per_seed": avgs,
            "per_task": {
                t: {"mean": float(np.mean(v)), "std": float(np.std(v))} for t, v in per_task.items()
            },
            "runs": runs,
            # Pooled over seeds, for the significance column (rosa.experiments.stats).
            "successes": sum(k for k, _ in counts),
            "episodes": sum(n for _, n in counts),
        }

    def steps_of(self, arm: ArmSpec) -> int:
        """Optimisation steps the finished run of ``arm`` took (for compute-matched arms)."""
        name = self.ws.run_dir(arm, self.pre).name
        steps = self.records.get(name, "steps")
        if steps is None:
            run = self.ws.train(arm, self.pre)
            rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
            steps = int(max(r.get("step", 0) for r in rows))
            self.records.put(name, "steps", steps)
        return int(steps)

    def offline_error(self, arm: ArmSpec, heldout: Path) -> dict[str, float]:
        """Held-out keyframe error of the run of ``arm`` (rosa.experiments.offline), trained if need be."""
        from rosa.experiments.offline import policy_error

        name, key = self.ws.run_dir(arm, self.pre).name, f"offline-{heldout.name}"
        err = self.records.get(name, key)
        if err is None:
            err = policy_error(self.ws.train(arm, self.pre), heldout)
            self.records.put(name, key, err)
        return err

    def episodes_per_seed(self, tasks: tuple[str, ...] | None = None) -> int:
        """Closed-loop episodes behind one seed's success rate."""
        return len(tasks or self.scale.tasks) * self.scale.eval_episodes * self.scale.eval_repeats

    def write(self, results: dict, report: Report) -> Path:
        results = {
            "experiment": self.name,
            "scale": asdict(self.scale),
            **results,
            "provenance": provenance(),
        }
        atomic_write_json(self.out / "results.json", results)
        report.write(self.out, stem="table")
        return self.out


def _sr(r: dict) -> str:
    return f"{r['sr_mean']:.1f} ± {r['sr_std']:.1f}"


def _pooled(r: dict, per_seed: int | None) -> tuple[int, int] | None:
    """Successes and episodes pooled over seeds: recorded, or else exactly implied by the per-seed rates.

    Records written before the counts existed hold only each seed's rate over ``per_seed`` episodes; a rate
    that is not a whole number of episodes means the protocol differed, and nothing is inferred.
    """
    if "successes" in r:
        return int(r["successes"]), int(r["episodes"])
    if not per_seed or "per_seed" not in r:
        return None
    ks = [rate * per_seed / 100 for rate in r["per_seed"]]
    if any(abs(k - round(k)) > 1e-6 for k in ks):
        return None
    return sum(round(k) for k in ks), per_seed * len(ks)


def _p(a: dict, b: dict, per_seed: int | None = None) -> str:
    """One-sided Fisher p that ``a`` beats ``b``, from their pooled episode counts ("-" if they are unknown)."""
    ka, kb = _pooled(a, per_seed), _pooled(b, per_seed)
    if ka is None or kb is None:
        return "-"
    p = fisher_greater(*ka, *kb)
    return f"{p:.3f} ({ka[0]}/{ka[1]} vs {kb[0]}/{kb[1]})"


def _p_note(reference: str = "the baseline") -> str:
    return (
        f"p: one-sided Fisher exact test that the row beats {reference}, on episodes pooled over seeds. It "
        "holds the trained policies fixed, so it measures episode luck only, not the spread between seeds."
    )


# --------------------------------------------------------------------------- Tab. 1 / Fig. 5
_RANDOM_INIT = ("baseline_random_init", "rosa_random_init")


def data_scale(exp: Experiment, rungs: tuple[int, ...] | None = None) -> Path:
    """Run the ladder's rungs, or only ``rungs``; rungs already in results.json with the same run keys are kept.

    The top rungs take hours, so a study can be finished over several invocations (or machines):
    ``--rungs 40`` adds one rung to the table without retraining the others.
    """
    from rosa.experiments.offline import prior_error

    sc = exp.scale
    todo = tuple(rungs) if rungs else sc.ladder
    bad = [n for n in todo if not isinstance(n, int) or n < 1]
    if bad or len(set(todo)) != len(todo):
        raise ValueError(
            f"data-scale rungs must be distinct positive demos-per-task counts; got {list(todo)}"
        )
    kept = _earlier_rungs(exp, exclude=todo)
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
        matched = exp.over_seeds(
            lambda s, d=d: replace(
                exp.arm("rosa-matched", d, s, ratio=0.25), max_steps=exp.steps_of(exp.arm("baseline", d, s))
            )
        )
        row: dict[str, Any] = {
            "demos_per_task": n,
            "baseline": base,
            "rosa": rosa,
            "rosa_compute_matched": matched,
        }
        if n in sc.random_init_rungs:
            row["baseline_random_init"] = exp.over_seeds(
                lambda s, d=d: exp.arm("baseline-rand", d, s, init="random")
            )
            row["rosa_random_init"] = exp.over_seeds(
                lambda s, d=d: exp.arm("rosa-rand", d, s, ratio=0.25, init="random")
            )
        if sc.imagebc:
            row["imagebc"] = exp.over_seeds(lambda s, d=d: exp.arm("imagebc", d, s, model="imagebc"))
        row["prior_error"] = prior_error(exp.ws.demos(d), held)
        row["offline_error"] = offline
        row["provenance"] = provenance()  # per rung: a merged table may hold rungs from several commits
        new.append(row)
        # Written after every rung: the top rungs take hours, and a partial table is worth reading meanwhile.
        out = _write_data_scale(exp, sorted([*kept, *new], key=lambda r: r["demos_per_task"]), kept=kept)
    return out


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
    rep = _data_scale_report(exp, {"rungs": rungs}, kept)
    return exp.write({"complete": complete, "rungs": rungs, "paper": PAPER["data-scale"]}, rep)


def _data_scale_report(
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
    by_commit: dict[str, list[int]] = {}
    for r in rungs:
        by_commit.setdefault(str(r.get("provenance", {}).get("git_commit", "unknown"))[:10], []).append(
            r["demos_per_task"]
        )
    if kept:
        rep.text(
            f"Rungs {[r['demos_per_task'] for r in kept]} come from an earlier invocation of this command with "
            "the same run keys (see each rung's provenance in results.json)."
        )
    elif len(by_commit) > 1:  # e.g. a redrawn table of a study finished over several invocations
        rep.text(
            "The rungs were written by several invocations of this command with the same run keys: "
            + "; ".join(f"rungs {v} at commit {k}" for k, v in by_commit.items())
            + " (each rung's provenance in results.json names its machine)."
        )
    rep.text(
        f"Tasks: {', '.join(sc.tasks)}; {len(sc.seeds)} training seed(s); {sc.eval_episodes} episodes per task of at most "
        f"{sc.eval_max_steps} keyframe steps; "
        f"{sc.epochs} epochs for every arm. Paper: 12 RLBench tasks, 7B model. Errors are held-out keyframe "
        "position errors (seed-0 run); the prior predicts the training mean per task and keyframe."
    )
    extra = [k for k in (*_RANDOM_INIT, "imagebc") if any(k in r for r in rungs)]
    headers = ["demos/task", "baseline SR", "ROSA SR", "p ROSA > baseline", "ROSA (compute-matched)"]
    headers += [k.replace("_", " ") + " SR" for k in extra]
    headers += ["prior err (cm)", "baseline err (cm)", "ROSA err (cm)"]
    rows = []
    for r in rungs:
        oe = r["offline_error"]
        rows.append(
            [
                r["demos_per_task"],
                _sr(r["baseline"]),
                _sr(r["rosa"]),
                _p(r["rosa"], r["baseline"]),
                _sr(r["rosa_compute_matched"]),
            ]
            + [_sr(r[k]) if k in r else "-" for k in extra]
            + [f"{100 * r['prior_error']['mean_m']:.1f}"]
            + [f"{100 * oe[k]['mean_m']:.1f}" if k in oe else "-" for k in ("baseline", "rosa")]
        )
    rep.table(headers, rows)
    rep.text(_p_note())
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


# --------------------------------------------------------------------------- Tab. 2
def one_shot(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(1, sc.one_shot_tasks)
    ev = replace(exp.ev, tasks=sc.one_shot_tasks)
    base = exp.over_seeds(lambda s: exp.arm("baseline", d, s), ev)
    rosa = exp.over_seeds(lambda s: exp.arm("rosa", d, s, ratio=0.25), ev)
    # With one demo, 1:4 is only one or two state samples per task; the paper does not say which amount
    # its one-shot run used, so we also report the largest ratio the mixing admits (1:1).
    rosa_1 = exp.over_seeds(lambda s: exp.arm("rosa-r1", d, s, ratio=1.0), ev)
    res = {"baseline": base, "rosa": rosa, "rosa_ratio_1": rosa_1}
    return exp.write({**res, "paper": PAPER["one-shot"]}, _one_shot_report(exp, res))


def _one_shot_report(exp: Experiment, res: dict[str, Any]) -> Report:
    sc = exp.scale
    n = exp.episodes_per_seed(sc.one_shot_tasks)
    arms = (("baseline", res["baseline"]), ("ROSA 1:4", res["rosa"]), ("ROSA 1:1", res["rosa_ratio_1"]))
    rep = Report(f"One-shot (paper Tab. 2), scale '{sc.name}'")
    rep.text("One expert demo per task. ROSA rows: robot-state samples at the paper's 1:4, and at 1:1.")
    tasks = list(sc.one_shot_tasks)
    rep.table(
        ["method", *tasks, "average", "p vs baseline"],
        [
            [
                name,
                *[f"{r['per_task'][t]['mean']:.1f} ± {r['per_task'][t]['std']:.1f}" for t in tasks],
                _sr(r),
                "-" if name == "baseline" else _p(r, res["baseline"], n),
            ]
            for name, r in arms
        ],
    )
    rep.text(_p_note())
    p = PAPER["one-shot"]
    rep.heading("Paper (RLBench)")
    rep.table(["method", *p["tasks"]], [["baseline", *p["baseline"]], ["ROSA", *p["rosa"]]])
    png = bar_chart(
        [*tasks, "average"],
        {
            name: (
                [r["per_task"][t]["mean"] for t in tasks] + [r["sr_mean"]],
                [r["per_task"][t]["std"] for t in tasks] + [r["sr_std"]],
            )
            for name, r in arms
        },
        exp.out / "sr_per_task.png",
        title="one-shot: success per task (mean ± std over seeds)",
    )
    rep.image(png, "One-shot success rate per task")
    return rep


# --------------------------------------------------------------------------- Tab. 5
def ratio(exp: Experiment) -> Path:
    sc = exp.scale
    d = exp.demos(sc.base_demos)
    res: dict[str, Any] = {}
    for r in PAPER["ratio"]["ratio"]:
        # 0 and the paper's 1:4 are the probe's and data-scale's own arms: same names, so their runs are reused.
        name = "baseline" if r == 0 else "rosa" if r == 0.25 else f"rosa-r{r:g}"
        out = exp.over_seeds(lambda s, r=r, name=name: exp.arm(name, d, s, ratio=r))
        res[f"{r:g}"] = out
    return exp.write({"ratios": res, "paper": PAPER["ratio"]}, _ratio_report(exp, {"ratios": res}))


def _ratio_report(exp: Experiment, results: dict[str, Any]) -> Report:
    sc, res = exp.scale, results["ratios"]
    n = exp.episodes_per_seed()
    paper = {f"{r:g}": v for r, v in zip(PAPER["ratio"]["ratio"], PAPER["ratio"]["sr"], strict=True)}
    rows = [
        [k, _sr(out), "-" if k == "0" else _p(out, res["0"], n), paper.get(k, "-")] for k, out in res.items()
    ]
    rep = Report(f"State:action ratio (paper Tab. 5), scale '{sc.name}'")
    rep.text(f"{sc.base_demos} demos per task (paper: 100), tasks {', '.join(sc.tasks)}.")
    rep.table(["state/action ratio", "our SR", "p vs ratio 0", "paper SR"], rows)
    rep.text(_p_note("ratio 0 (the baseline)"))
    png = bar_chart(
        [f"{k}" for k in res],
        {"ours": ([r["sr_mean"] for r in res.values()], [r["sr_std"] for r in res.values()])},
        exp.out / "sr_vs_ratio.png",
        title="success against the state:action ratio (mean ± std over seeds)",
    )
    rep.image(png, "SR against the state:action ratio (paper Tab. 5)")
    return rep


# --------------------------------------------------------------------------- Tab. 6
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
        [kind, n, _sr(res[f"{kind}-{n}"]), f"{paper.get((kind, pn), '-')} ({pn} scenes)" if pn else "-"]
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


# --------------------------------------------------------------------------- Tab. 7
def probe(exp: Experiment) -> Path:
    from rosa.experiments.probe import probe_split, run_prior, run_probe
    from rosa.model import build_model, get_preset, save_model

    sc = exp.scale
    d = exp.demos(sc.base_demos)
    # A NEW held-out state set: its own seed and scene count, never used for training.
    probe_set = exp.ws.states(
        StateSpec(
            "relevant",
            sc.probe_scenes,
            sc.probe_samples_per_scene,
            tasks=sc.tasks,
            seed=777,
            image_size=sc.image_size,
        )
    )
    models: dict[str, list[str]] = {"untrained": [], "VLM (pretrained)": [], "baseline": [], "ROSA": []}
    for s in sc.seeds:
        untrained = exp.ws.root / "untrained" / f"seed{s}"
        if not (untrained / "config.json").exists():
            import torch

            from rosa.data.store import bounds_of

            torch.manual_seed(s)
            model, proc = build_model(get_preset("xs"), bounds_of(exp.ws.demos(d)), [])
            save_model(model, proc, untrained)
        models["untrained"].append(str(untrained))
        models["baseline"].append(str(exp.ws.train(exp.arm("baseline", d, s), exp.pre)))
        models["ROSA"].append(str(exp.ws.train(exp.arm("rosa", d, s, ratio=0.25), exp.pre)))
    models["VLM (pretrained)"] = [str(exp.ws.pretrained(exp.pre))]
    split = probe_split(probe_set)  # decoded once for every model
    res = {"predict-the-mean prior": {k: (float(v), 0.0) for k, v in run_prior(split).items()}}
    for name, ckpts in models.items():
        outs = [run_probe(c, split) for c in ckpts]
        res[name] = {
            k: (float(np.mean([o[k] for o in outs])), float(np.std([o[k] for o in outs]))) for k in outs[0]
        }
    return exp.write(
        {"models": models, "probe": res, "paper": PAPER["probe"]}, _probe_report(exp, {"probe": res})
    )


def _probe_report(exp: Experiment, results: dict[str, Any]) -> Report:
    from rosa.experiments.probe import ANGLE_THRESHOLD_DEG, POS_THRESHOLD_M

    res = results["probe"]
    rep = Report(f"Linear probe of 3D understanding (paper Tab. 7), scale '{exp.scale.name}'")
    rep.text(
        f"Ridge probe on frozen last-layer LLM features (ridge strength cross-validated over training scenes); "
        f"accuracy = position error < {100 * POS_THRESHOLD_M:.0f} cm and every angle error < "
        f"{ANGLE_THRESHOLD_DEG:.0f}°. MSE over standardised pose dimensions. The prior predicts the mean pose."
    )
    rep.table(
        ["model", "acc %", "MSE", "pos err (cm)"],
        [
            [
                n,
                f"{100 * r['acc'][0]:.0f} ± {100 * r['acc'][1]:.0f}",
                f"{r['mse'][0]:.2f}",
                f"{100 * r['pos_err_m'][0]:.1f}",
            ]
            for n, r in res.items()
        ],
    )
    rep.heading("Paper")
    rep.table(["model", "acc %", "error"], [list(r) for r in PAPER["probe"]["rows"]])
    png = bar_chart(
        list(res),
        {
            "position error": (
                [100 * r["pos_err_m"][0] for r in res.values()],
                [100 * r["pos_err_m"][1] for r in res.values()],
            )
        },
        exp.out / "probe_error.png",
        ylabel="probe position error (cm)",
        title="linear probe: end-effector position error (lower is better)",
    )
    rep.image(png, "Probe position error per model (paper Tab. 7 reports accuracy and error)")
    return rep


RUNNERS = {"data-scale": data_scale, "one-shot": one_shot, "ratio": ratio, "scenes": scenes, "probe": probe}


REPORTS = {
    "data-scale": _data_scale_report,
    "one-shot": _one_shot_report,
    "ratio": _ratio_report,
    "scenes": _scenes_report,
    "probe": _probe_report,
}


def redraw(name: str, results_root: str | Path = "results", scale: str = "default") -> Path:
    """Rewrite an experiment's table and plots from its ``results.json``, training and evaluating nothing.

    For a study whose runs are gone (or took hours) when only the presentation changed. ``results.json``
    itself is left as measured; the report uses the scale recorded in it, not the current code's.
    """
    if name not in REPORTS:
        raise ValueError(f"unknown experiment {name!r}; valid: {sorted(REPORTS)}")
    base = get_scale(scale)
    exp = Experiment(name, base, results_root, workers=1, progress=False)
    path = exp.out / "results.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: run `rosa experiment {name} --scale {scale}` first")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e})") from e
    if not isinstance(results, dict) or results.get("experiment") != name:
        raise ValueError(f"{path} is not a results.json of the {name!r} experiment")
    known = {f.name for f in fields(Scale)}
    recorded = {
        k: tuple(v) if isinstance(v, list) else v for k, v in results.get("scale", {}).items() if k in known
    }
    exp.scale = replace(base, **recorded)
    try:
        report = REPORTS[name](exp, results)
    except (KeyError, IndexError, TypeError) as e:
        raise ValueError(
            f"{path} lacks what the {name} table needs ({type(e).__name__}: {e}); it may come from an "
            "older rosa: rerun the experiment instead"
        ) from e
    report.write(exp.out, stem="table")
    return exp.out


def run_experiment(
    name: str,
    scale: str = "default",
    results_root: str | Path = "results",
    workers: int = 2,
    progress: bool = True,
    **options: Any,
) -> Path:
    """Run one experiment; ``options`` are that experiment's own (data-scale: ``rungs``)."""
    if name not in RUNNERS:
        raise ValueError(f"unknown experiment {name!r}; valid: {sorted(RUNNERS)}")
    return RUNNERS[name](Experiment(name, get_scale(scale), results_root, workers, progress), **options)
