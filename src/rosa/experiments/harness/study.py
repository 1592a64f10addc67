"""What the paper's tables share (their definitions are ``rosa.experiments.data_scale``, ``one_shot``, ``ratio``,
``scenes``, ``probe`` and ``unseen``; the table of experiments is :mod:`rosa.experiments.registry`): the scales,
the arms, seed aggregation, p values and output writing.

Method:

* every configuration is trained with ``len(scale.seeds)`` seeds (>= 3 at the default scale) and
  evaluated closed-loop (``scale.eval_episodes`` per task); we report mean +- sample std (ddof=1) over seeds,
  and "n=1" instead of a spread for one seed;
* every arm of one comparison differs only in what its name says: the same demos, bounds (the demos' own,
  ``ArmSpec.bounds="actions"``), trainable tower, objective (``Scale.bin_sigma`` / ``token_noise``), epochs and
  seeds; robot states come from the demos' feasible workspace;
* budgets follow the paper: the same number of *epochs* over each run's training set, so ROSA sees
  the expert data as often as the baseline, plus the state samples. A compute-matched ROSA row (the
  baseline's optimisation steps) is reported beside it, at the rungs in ``Scale.matched_rungs``;
* the per-task-keyframe-mean prior's held-out keyframe error is printed beside every data-scale rung: a
  rung where both arms are no better than the prior says nothing about ROSA;
* fine-tuning starts from the pretrained tiny VLM; Image-BC is the non-VLA reference.

The default scale is the recipe of ``rosa experiment mechanism``: its baseline and ROSA runs are the tables'
own (same run keys), so the two studies share every run they have in common.

Outputs: ``results/<experiment>/results.json``, ``table.md`` (paper numbers in adjacent columns) and
PNG plots. Stage outputs are cached under ``results/work[-<scale>]``, shared by all experiments and runs.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from rosa.atomic import atomic_write_json
from rosa.experiments.harness import offline
from rosa.experiments.harness.records import RunRecords
from rosa.experiments.harness.report import Report, fmt_ms, sample_std
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec, Workspace
from rosa.experiments.harness.stats import fisher_greater, paired_t_greater, successes
from rosa.provenance import provenance

# Numbers reported in the paper (RLBench, 12 tasks; success rate %), kept as data beside the code.
PAPER: dict[str, Any] = json.loads((Path(__file__).with_name("paper.json")).read_text())


MIN_SAMPLES_PER_SCENE = 8  # 50 scenes x 8 covers 1:4 of the default tasks' demos


def samples_per_scene_for(n_train_actions: int, ratio: float, scenes: int, val_fraction: float) -> int:
    """Robot-state samples per scene so that the pool's training split covers ``ratio`` x ``n_train_actions`` states
    (:func:`rosa.train.data.prepare_data` holds whole scenes out for validation, as
    :func:`rosa.train.data.split_episodes` does), and at least :data:`MIN_SAMPLES_PER_SCENE`."""
    from rosa.data.mix import n_state_samples

    need = n_state_samples(n_train_actions, ratio)
    n_val = min(max(round(val_fraction * scenes), 1), scenes - 1) if val_fraction > 0 and scenes >= 2 else 0
    return max(MIN_SAMPLES_PER_SCENE, math.ceil(need / (scenes - n_val)))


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
    # Robot-state samples per scene; None: enough for a 1:1 ratio on the base rung's demos (what the mechanism
    # study collects), so one state pool serves every ratio and rung.
    samples_per_scene: int | None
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
    # Data-scale rungs with a compute-matched ROSA row (None: every rung). The row tells extra steps from extra
    # state data only where ROSA beats the baseline, so the default scale runs it at the analyses' rung.
    matched_rungs: tuple[int, ...] | None = None
    # Keyframe steps per evaluation episode (the paper's protocol: 25). A failing policy runs every episode to
    # this limit, so it sets the evaluation cost; the tiny scale checks structure, not numbers, and caps it.
    eval_max_steps: int = 25
    # The objective of every arm (TrainConfig.bin_sigma / token_noise; 0 = the paper's one-hot CE).
    bin_sigma: float = 0.0
    token_noise: float = 0.0
    # One demo per task is a dozen samples: at the rungs' epochs it would take a handful of steps, so the
    # one-shot arms get their own epoch count (None: ``epochs``).
    one_shot_epochs: int | None = None
    unseen_episodes_per_variant: int = 25  # per held-out variant and seed (rosa.experiments.unseen)
    # The VLM's captioned tasks and share of held-out-variant scenes (PretrainConfig.tasks / unseen_fraction;
    # None: the bundled VLM's). Demos and robot states keep the training variants whatever these are.
    pretrain_tasks: tuple[str, ...] | None = None
    pretrain_unseen_fraction: float | None = None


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
        unseen_episodes_per_variant=1,
    ),
    # The mechanism study's recipe (rosa.experiments.mechanism.MechanismConfig): 12 epochs from the bundled VLM,
    # soft bin targets 16 and token noise 8, 50 relevant state scenes; rungs where the baseline climbs; the
    # analyses at 50 demos per task, where the baseline is off the floor. 17 episodes per task and seed is the
    # mechanism study's closed loop, so its evaluations are reused.
    "default": Scale(
        "default",
        tasks=("pick_place", "slide_block", "open_drawer"),
        ladder=(10, 25, 50, 100, 150),
        base_demos=50,
        one_shot_tasks=("pick_place", "slide_block", "open_drawer"),
        epochs=12,
        seeds=(0, 1, 2),
        eval_episodes=17,
        eval_repeats=1,
        state_scenes=50,
        scene_ladder=(25, 50, 100),
        samples_per_scene=None,
        probe_scenes=60,
        probe_samples_per_scene=10,
        pretrain_scenes=None,
        pretrain_epochs=None,
        pretrain_tower_steps=None,
        bin_sigma=16.0,
        token_noise=8.0,
        one_shot_epochs=400,
        matched_rungs=(50,),
    ),
}


# The default recipe from a VLM that knows the held-out variants' objects, as the paper's web-pretrained VLM knows
# objects its robot data never shows: slide_block is captioned too (the bundled VLM never saw its scenes, so it
# could not know the puck or the distractors), and half of the scenes of tasks with held-out variants show one.
SCALES["wide-vlm"] = replace(
    SCALES["default"],
    name="wide-vlm",
    pretrain_tasks=("pick_place", "two_in_container", "slide_block"),
    pretrain_unseen_fraction=0.5,
)


def paired_study_scale(name: str, cfg: Any) -> Scale:
    """The :class:`Scale` of a paired study whose config names its tasks, rung, seeds and budgets the way
    :class:`rosa.experiments.confirmatory.ConfirmatoryConfig` does: one rung, one evaluation repeat, no ladders."""
    return Scale(
        name, tasks=cfg.tasks, ladder=(cfg.demos_per_task,), base_demos=cfg.demos_per_task, one_shot_tasks=cfg.tasks,
        epochs=1, seeds=cfg.seeds, eval_episodes=cfg.eval_episodes, eval_repeats=1, state_scenes=cfg.state_scenes,
        scene_ladder=(), samples_per_scene=cfg.samples_per_scene, probe_scenes=0, probe_samples_per_scene=0,
        pretrain_scenes=cfg.pretrain_scenes, pretrain_epochs=cfg.pretrain_epochs,
        pretrain_tower_steps=cfg.pretrain_tower_steps, image_size=cfg.image_size, eval_max_steps=cfg.eval_max_steps,
        imagebc=False,
    )  # fmt: skip


def recorded_fields(cls: type, recorded: dict[str, Any]) -> dict[str, Any]:
    """The fields of the dataclass ``cls`` in a results.json's copy of one: JSON lists back to tuples, and keys
    that are no longer fields dropped (a config recorded by an older rosa)."""
    known = {f.name for f in fields(cls)}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in recorded.items() if k in known}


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
            "xs",
            scale.pretrain_scenes,
            scale.pretrain_epochs,
            0,
            scale.pretrain_tower_steps,
            scale.pretrain_tasks,
            scale.pretrain_unseen_fraction,
        )
        self.ev = EvalSpec(
            scale.tasks, scale.eval_episodes, scale.eval_repeats, scale.eval_max_steps, workers=workers
        )
        self.console, self._arms = Console(stderr=True), 0
        self._per_scene: int | None = None
        # (commit, CPU) of every evaluation a table uses: reused runs may come from other commits and machines.
        self.sources: dict[tuple[str, str], int] = {}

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
            self.samples_per_scene(),
            tasks=names,
            seed=0,
            image_size=self.scale.image_size,
            workspace_from=workspace_from,
        )

    def samples_per_scene(self) -> int:
        """``scale.samples_per_scene``, or the pool a 1:1 ratio needs on the base rung's demos (collected if need be)."""
        if self.scale.samples_per_scene is not None:
            return self.scale.samples_per_scene
        if self._per_scene is None:
            from rosa.train.data import prepare_data

            demos_dir = self.ws.demos(self.demos(self.scale.base_demos))
            plan = prepare_data((str(demos_dir),), (), 0.0, True, 0.1, 0)
            self._per_scene = samples_per_scene_for(
                len(plan.train_actions), 1.0, self.scale.state_scenes, 0.1
            )
        return self._per_scene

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
        # Image-BC regresses the action and emits no tokens: the token objective does not apply to it.
        tokens = kw.get("model", "rosa") != "imagebc"
        kw = {
            "epochs": self.scale.epochs,
            "bin_sigma": self.scale.bin_sigma if tokens else 0.0,
            "token_noise": self.scale.token_noise if tokens else 0.0,
        } | kw
        return ArmSpec(name, demos, states if ratio > 0 else None, ratio, seed=seed, **kw)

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
        res = recorded if recorded is not None else self.ws.evaluate(arm, ev, self.pre)
        if recorded is None:
            self.records.put(run.name, key, res)
        prov = res.get("provenance", {})
        src = (str(prov.get("git_commit", "unknown"))[:10], str(prov.get("cpu", "unknown")))
        self.sources[src] = self.sources.get(src, 0) + 1
        return res

    def over_seeds(self, make_arm, ev: EvalSpec | None = None) -> dict:
        """Train+evaluate ``make_arm(seed)`` for every seed; SR mean +- sample std over seeds (None for one)."""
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
            "sr_std": sample_std(avgs),
            "per_seed": avgs,
            "per_task": {t: {"mean": float(np.mean(v)), "std": sample_std(v)} for t, v in per_task.items()},
            "runs": runs,
            # Pooled over seeds, for the significance column (rosa.experiments.harness.stats).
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

    def offline_error(self, arm: ArmSpec, heldout: Path) -> dict[str, Any]:
        """Held-out keyframe error of the run of ``arm`` (rosa.experiments.harness.offline.keyframe_error), trained if need
        be. One record per run and held-out set, whichever study asks first, so every table reads the same figure."""
        name = self.ws.run_dir(arm, self.pre).name
        err = offline.recorded_keyframe_error(self.records, name, heldout)
        if err is None:
            err = offline.keyframe_error(self.ws.train(arm, self.pre), heldout)
            self.records.put(name, offline.keyframe_error_key(heldout), err)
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
        if self.sources:
            results["sources"] = [
                {"git_commit": c, "cpu": cpu, "evaluations": n}
                for (c, cpu), n in sorted(self.sources.items())
            ]
            report.text(sources_text(results))
        atomic_write_json(self.out / "results.json", results)
        report.write(self.out, stem="table")
        return self.out


def sources_text(results: dict) -> str:
    """The table's line on where its closed-loop numbers were measured (commit and CPU of each evaluation)."""
    parts = [
        f"{x['evaluations']} at commit {x['git_commit']} on {x['cpu']}" for x in results.get("sources", [])
    ]
    return "Evaluations behind this table: " + "; ".join(parts) + "." if parts else ""


def sr_cell(r: dict) -> str:
    return fmt_ms(r["sr_mean"], r["sr_std"])


def pooled_counts(r: dict, per_seed: int | None) -> tuple[int, int] | None:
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


def p_cell(a: dict, b: dict, per_seed: int | None = None) -> str:
    """One-sided Fisher p that ``a`` beats ``b``, from their pooled episode counts ("-" if they are unknown)."""
    ka, kb = pooled_counts(a, per_seed), pooled_counts(b, per_seed)
    if ka is None or kb is None:
        return "-"
    p = fisher_greater(*ka, *kb)
    out = f"{p:.3f} ({ka[0]}/{ka[1]} vs {kb[0]}/{kb[1]})"
    sa, sb = a.get("per_seed", []), b.get("per_seed", [])
    if len(sa) == len(sb) >= 2:  # the seeds pair up: the same training seeds, in order
        out += f"; paired {paired_t_greater(sa, sb):.3f}"
    return out


def p_note(reference: str = "the baseline") -> str:
    return (
        f"p: one-sided Fisher exact test that the row beats {reference}, on episodes pooled over seeds. It "
        "holds the trained policies fixed, so it measures episode luck only, not the spread between seeds; "
        "'paired': a one-sided paired t-test over the training seeds' success rates, which counts that spread."
    )
