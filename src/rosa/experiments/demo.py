"""The main job: collect data, train a baseline and ROSA with the same seed and budget, evaluate, report.

``rosa demo`` (and ``make demo``) runs this on the embedded default (the ``xs`` preset, fine-tuned
from the tiny pretrained VLM of ``rosa pretrain``). Every number in the report is measured in the
run that writes it; a second run reuses the finished stages from ``OUT/work``.

``rosa demo --benchmark metaworld`` runs the same job on Meta-World's kept ML10 training tasks
(:mod:`rosa.sim.metaworld`), with the defaults of :func:`metaworld_defaults`, and also evaluates both arms on
ML10's held-out tasks (``split="unseen"``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from rosa.atomic import atomic_write_json
from rosa.experiments.harness.concurrent import train_and_evaluate, use_concurrent_arms
from rosa.experiments.harness.report import Report, bar_chart, fmt_sr, sample_std
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec, Workspace
from rosa.experiments.harness.study import MIN_SAMPLES_PER_SCENE, samples_per_scene_for
from rosa.progress import Heartbeat
from rosa.provenance import provenance
from rosa.train.config import DEMO_RECIPE

DEFAULT_TASKS = ("pick_place", "slide_block", "open_drawer")
BENCHMARKS = ("tabletop", "metaworld")


def metaworld_defaults() -> dict[str, object]:
    """The DemoConfig fields ``--benchmark metaworld`` sets where the command line leaves them (the tabletop's
    defaults are the fields' own); needs the optional ``metaworld`` package for its task list."""
    from rosa.sim import metaworld

    _require_metaworld()
    return {
        # The ML10 training tasks whose keyframe replay reaches 95 % (results/metaworld/replay.md).
        "tasks": tuple(t for t, spec in metaworld.tasks().items() if not spec.held_out),
        # 8 tasks x 50 demos: about the tabletop default's 3 x 150 keyframe samples, so an epoch costs the same.
        "demos_per_task": 50,
        # 10 scenes per task (the tabletop's ~17 per task over 8 tasks would double the state collection); drawn
        # around each task's expert keyframes, as workspace="feasible" (DemoConfig's default) has it.
        "state_scenes": 80,
        # 8 tasks x 10 episodes x 3 repeats: 240 episodes per arm, about the tabletop's 225 (the same standard error).
        "eval_episodes": 10,
    }


def _require_metaworld() -> None:
    from rosa.sim import metaworld

    if not metaworld.available():
        raise ValueError(
            "DemoConfig.benchmark: 'metaworld' needs the metaworld package (make setup installs it with --no-deps)"
        )


def demo_config(benchmark: str = "tabletop", **given: object) -> DemoConfig:
    """A DemoConfig for ``benchmark``: the fields in ``given`` as given, the others the benchmark's defaults."""
    if benchmark not in BENCHMARKS:
        raise ValueError(f"DemoConfig.benchmark: expected one of {BENCHMARKS}, got {benchmark!r}")
    defaults = metaworld_defaults() if benchmark == "metaworld" else {}
    return DemoConfig(benchmark=benchmark, **{**defaults, **given})  # type: ignore[arg-type]


def benchmark_defaults(benchmark: str) -> dict[str, object]:
    """Every DemoConfig field's default under ``benchmark`` (what ``rosa demo --benchmark B`` runs)."""
    from dataclasses import fields

    out = {f.name: f.default for f in fields(DemoConfig)}
    out.update(metaworld_defaults() if benchmark == "metaworld" else {})
    out["benchmark"] = benchmark
    return out


@dataclass(frozen=True)
class DemoConfig:
    out: str = "outputs/demo"
    """Output dir (report.md/.html; work/ caches stages)."""
    # Meta-World's defaults (tasks, demos, scenes, episodes) are metaworld_defaults(); the tabletop's are below.
    benchmark: str = "tabletop"
    """tabletop (our MuJoCo tasks) or metaworld (ML10's kept training tasks, plus its held-out tasks evaluated;
    its own defaults for --tasks, --demos-per-task, --state-scenes and --eval-episodes)."""
    tasks: tuple[str, ...] = DEFAULT_TASKS
    """Comma-separated benchmark tasks."""
    # Sized to about 20 minutes on 2 cores; how it was chosen: docs/research/2026-12-20-demo-default.md.
    demos_per_task: int = field(default=150, metadata={"range": (1, 1_000_000)})
    """Expert demos per task."""
    # The training recipe is rosa.train.config.DEMO_RECIPE (also `rosa train --recipe demo`), the one place it is set.
    epochs: int = field(default=DEMO_RECIPE.default("epochs"), metadata={"range": (1, 10_000)})
    """Training epochs for both arms."""
    preset: str = "xs"
    """Model preset."""
    image_size: int = field(default=96, metadata={"range": (96, 336)})
    """Front camera size in px."""
    ratio: float = field(default=0.25, metadata={"range": (0.0, 100.0)})  # the paper's state:action = 1:4
    """ROSA's state:action ratio (0.25 = 1:4)."""
    # Relevant scenes: 100, the paper's best (Tab. 6), did not help here
    # (docs/research/2026-12-20-demo-default.md).
    state_scenes: int = field(default=50, metadata={"range": (1, 1_000_000)})
    """Relevant scenes for robot-state data."""
    # None: MIN_SAMPLES_PER_SCENE, or more when the demos' training actions need more at the ratio (each epoch draws
    # ratio x actions states afresh, without repeats, from the pool's training split). Given, it is used as is.
    samples_per_scene: int | None = field(default=None, metadata={"range": (1, 1_000_000)})
    """Robot-state samples per scene (default: enough to cover the ratio, at least 8)."""
    # Where states are drawn: "feasible" (each task's expert keyframes' box and angle arcs plus FEASIBLE_MARGIN, the
    # paper's feasible action space) or "wide" (WorkspaceConfig's defaults: tilts the experts never use).
    workspace: str = "feasible"
    """Where robot states are drawn: feasible (around the experts' keyframes) or wide."""
    # None: PretrainConfig's defaults, i.e. the bundled VLM's recipe, so a fresh machine reuses that checkpoint.
    pretrain_scenes: int | None = field(default=None, metadata={"range": (1, 1_000_000)})
    """Scenes for the VLM pretraining data (default: the bundled VLM's recipe)."""
    pretrain_epochs: int | None = field(default=None, metadata={"range": (1, 10_000)})
    """VLM pretraining epochs (default: the recipe's)."""
    pretrain_tower_steps: int | None = field(default=None, metadata={"range": (0, 1_000_000_000)})
    """VLM pretraining phase-1 (tower) steps (default: the recipe's)."""
    init: str = "pretrained"
    """'pretrained' (the tiny VLM of --preset and the --pretrain-* recipe: by default for xs the bundled one,
    bundled:xs), 'random', a VLM shipped in the package (bundled:xs, bundled:xs-objects, ...), or a checkpoint to
    start from (a directory or an owner/name hub id, as for rosa train --init)."""
    # Trained, as the paper fine-tunes all layers (Sec. 3.3): only then can ROSA's states shape what the tower sees.
    freeze_vision: bool = False
    """Keep the pretrained vision tower fixed while fine-tuning."""
    # Gripper-only keyframes folded into the move before them (rosa.data.episodes;
    # docs/research/2026-12-17-fold-gripper-and-augmentation.md).
    fold_gripper: bool = True
    """Fold gripper-only keyframes into the move before them (rosa collect demos --fold-gripper)."""
    # Demo augmentation (rosa.data.episodes): every m-th frame of the first `augment_span` of each move. Off.
    augment_every: int = field(default=0, metadata={"range": (0, 10_000)})
    """Demo augmentation: every k-th frame between keyframes (rosa collect demos; 0: off)."""
    augment_span: float = field(default=1.0, metadata={"range": (1e-06, 1.0)})
    """Augmentation frames only from this first fraction of each move."""
    # TrainConfig.bin_sigma / token_noise / vision_dropout, as the demo recipe has them.
    bin_sigma: float = field(default=DEMO_RECIPE.default("bin_sigma"), metadata={"range": (0.0, 256.0)})
    """Soft pose-token targets, std in bins (0 with --token-noise 0: the paper's one-hot CE)."""
    token_noise: float = field(default=DEMO_RECIPE.default("token_noise"), metadata={"range": (0.0, 256.0)})
    """Noise on the teacher-forced pose tokens, std in bins."""
    vision_dropout: float = field(
        default=DEMO_RECIPE.default("vision_dropout"), metadata={"range": (0.0, 0.99)}
    )
    """Dropout on the projected image tokens while training (rosa train)."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """One seed for data, init and training of both arms."""
    eval_episodes: int = field(default=25, metadata={"range": (1, 100_000)})
    """Evaluation episodes per task."""
    # Three repeats on fresh seeds, as the paper scores (Sec. 4.1): one repeat of 25 episodes per task has a standard
    # error of about 6 points on the average.
    eval_repeats: int = field(default=3, metadata={"range": (1, 1000)})
    """Evaluation repeats on fresh seeds (3 is the paper's)."""
    workers: int = field(default=2, metadata={"range": (1, 256)})
    """Worker processes for collection and evaluation."""
    # On CPU (no GPU, workers >= 2) the two arms train side by side, half the cores each, and the first one trained
    # is evaluated beside the other's training (rosa.experiments.harness.concurrent): one training process of this model
    # does not keep 2 cores busy. False: one stage after another, each with every core.
    concurrent_arms: bool = True
    """On CPU with --workers >= 2, train both arms at once (half the cores each) and evaluate each once trained."""
    progress: bool = True
    """Show progress: bars on a terminal, a line at least every 30 s in a log file."""
    # Each run keeps only final/ (the policy the later stages use); its epoch checkpoints (one full policy each) are
    # not written. Resuming a killed run needs neither: it reads RUN/resume, which the trainer deletes when done.
    keep_checkpoints: bool = False
    """Keep every run's epoch checkpoints (default: only final/; resuming a killed run needs none)."""

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("DemoConfig.tasks: give at least one task")
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"DemoConfig.benchmark: expected one of {BENCHMARKS}, got {self.benchmark!r}")
        self._check_tasks_of_benchmark()
        if self.demos_per_task < 1 or self.epochs < 1:
            raise ValueError("DemoConfig: demos_per_task and epochs must be >= 1")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"DemoConfig.ratio: ROSA needs a state ratio in (0, 1], got {self.ratio}")
        if self.workspace not in ("feasible", "wide"):
            raise ValueError(f"DemoConfig.workspace: expected 'feasible' or 'wide', got {self.workspace!r}")
        if self.state_scenes < 1:
            raise ValueError(f"DemoConfig.state_scenes: expected an integer >= 1, got {self.state_scenes}")
        if self.samples_per_scene is not None and self.samples_per_scene < 1:
            raise ValueError(
                f"DemoConfig.samples_per_scene: expected an integer >= 1, got {self.samples_per_scene}"
            )
        if self.augment_every < 0 or not 0.0 < self.augment_span <= 1.0:
            raise ValueError(
                f"DemoConfig: augment_every must be >= 0 and augment_span in (0, 1], got {self.augment_every} and "
                f"{self.augment_span}"
            )

    def _check_tasks_of_benchmark(self) -> None:
        """Meta-World's demo trains on its training tasks only (a held-out one would be seen in training), and the
        tabletop's on no Meta-World task; other unknown names fail at collection, as before."""
        from rosa.sim import metaworld

        if self.benchmark == "metaworld":
            _require_metaworld()
            valid = [t for t, spec in metaworld.tasks().items() if not spec.held_out]
            wrong = [t for t in self.tasks if t not in valid]
        else:
            valid, wrong = [], [t for t in self.tasks if t in metaworld.ml10_tasks()]
        if wrong:
            raise ValueError(
                f"DemoConfig.tasks: {wrong} are not training tasks of benchmark {self.benchmark!r}"
                + (f"; valid: {valid}" if valid else "; pass --benchmark metaworld for Meta-World's tasks")
            )

    @property
    def unseen_tasks(self) -> tuple[str, ...]:
        """The held-out tasks the demo also evaluates: ML10's kept test tasks on Meta-World, none on the tabletop
        (its held-out variants are the unseen study's, rosa.experiments.unseen)."""
        from rosa.sim import metaworld

        if self.benchmark != "metaworld":
            return ()
        return tuple(t for t, spec in metaworld.tasks().items() if spec.held_out)


def _resolve_samples_per_scene(ws: Workspace, cfg: DemoConfig, pre: PretrainSpec) -> DemoConfig:
    """``cfg`` with ``samples_per_scene`` set, from the collected demos' training split, when it was left None."""
    if cfg.samples_per_scene is not None:
        return cfg
    from rosa.train.data import prepare_data

    tc = ws.train_config(arms(replace(cfg, samples_per_scene=MIN_SAMPLES_PER_SCENE))[0], pre, make=False)
    plan = prepare_data(tc.data, (), tc.ratio, tc.redraw_states, tc.val_fraction, tc.seed)
    n = samples_per_scene_for(len(plan.train_actions), cfg.ratio, cfg.state_scenes, tc.val_fraction)
    return replace(cfg, samples_per_scene=n)


def demo_spec(cfg: DemoConfig) -> DemoSpec:
    """The expert demos both arms train on."""
    return DemoSpec(
        cfg.tasks,
        cfg.demos_per_task,
        seed=cfg.seed,
        image_size=cfg.image_size,
        fold_gripper=cfg.fold_gripper,
        augment_every=cfg.augment_every,
        augment_span=cfg.augment_span,
    )


def arms(cfg: DemoConfig) -> tuple[ArmSpec, ArmSpec]:
    if cfg.samples_per_scene is None:
        raise ValueError("arms: resolve DemoConfig.samples_per_scene first (_resolve_samples_per_scene)")
    demos = demo_spec(cfg)
    states = StateSpec(
        "relevant",
        cfg.state_scenes,
        cfg.samples_per_scene,
        tasks=cfg.tasks,
        seed=cfg.seed,
        image_size=cfg.image_size,
        workspace_from=demos if cfg.workspace == "feasible" else None,
    )
    common = dict(
        demos=demos,
        preset=cfg.preset,
        init=cfg.init,
        epochs=cfg.epochs,
        seed=cfg.seed,
        freeze_vision=cfg.freeze_vision,
        bin_sigma=cfg.bin_sigma,
        token_noise=cfg.token_noise,
        vision_dropout=cfg.vision_dropout,
    )
    return ArmSpec("baseline", **common), ArmSpec("rosa", states=states, ratio=cfg.ratio, **common)


def run_demo(cfg: DemoConfig) -> Path:
    from rich.console import Console

    console = Console()
    out = Path(cfg.out)
    ws = Workspace(
        out / "work", workers=cfg.workers, progress=cfg.progress, prune_checkpoints=not cfg.keep_checkpoints
    )
    pre = PretrainSpec(
        cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, cfg.seed, cfg.pretrain_tower_steps
    )
    ev = EvalSpec(cfg.tasks, cfg.eval_episodes, cfg.eval_repeats, workers=cfg.workers)
    timings: dict[str, float] = {}

    def stage(name: str, fn, status: Callable[[], str] | None = None):
        console.rule(f"[bold]{name}")
        t0 = time.perf_counter()
        with Heartbeat(name, status) if cfg.progress else contextlib.nullcontext():
            r = fn()
        timings[name] = time.perf_counter() - t0
        console.print(f"[green]done[/] {name} in {timings[name]:.0f} s")
        return r

    demos_dir = stage("collect expert demos", lambda: ws.demos(demo_spec(cfg)))
    command = reproduce_command(cfg)  # as asked: a resolved samples_per_scene is the same again
    cfg = _resolve_samples_per_scene(ws, cfg, pre)
    baseline, rosa = arms(cfg)
    states_dir = stage("collect robot-state data", lambda: ws.states(rosa.states))  # type: ignore[arg-type]
    _check_state_pool(ws, rosa, pre, cfg)
    if cfg.init == "pretrained":
        stage("pretrain the tiny VLM (captions + VQA, no states or actions)", lambda: ws.pretrained(pre))
    runs: dict = {}
    results: dict = {}
    if use_concurrent_arms(cfg.concurrent_arms, cfg.workers):
        console.rule("[bold]train both arms at once, each evaluated once trained")
        runs, results, overlapped = train_and_evaluate(ws, (baseline, rosa), pre, ev, console)
        timings.update(overlapped)
    else:
        for arm in (baseline, rosa):
            runs[arm.name] = stage(
                f"train {arm.name}",
                lambda a=arm: ws.train(a, pre),
                lambda a=arm: _train_status(ws.run_dir(a, pre)),
            )
        for arm in (baseline, rosa):
            results[arm.name] = stage(f"evaluate {arm.name}", lambda a=arm: ws.evaluate(a, ev, pre))
    unseen: dict = {}
    if cfg.unseen_tasks:
        # The same protocol on tasks neither arm saw in training (Meta-World: ML10's held-out test tasks).
        ev_unseen = replace(ev, tasks=cfg.unseen_tasks, split="unseen")
        for arm in (baseline, rosa):
            unseen[arm.name] = stage(
                f"evaluate {arm.name} on held-out tasks", lambda a=arm: ws.evaluate(a, ev_unseen, pre)
            )

    record = {
        "config": asdict(cfg),
        "data": {"demos": str(demos_dir), "states": str(states_dir)},
        "runs": {k: str(v) for k, v in runs.items()},
        "results": results,
        **({"results_unseen": unseen} if unseen else {}),
        "timings_s": timings,
        "provenance": provenance(),
    }
    atomic_write_json(out / "demo.json", record)
    write_report(cfg, out, runs, results, timings, demos_dir, states_dir, command, unseen)
    console.print(f"report: {out / 'report.md'} and {out / 'report.html'}")
    return out / "report.md"


def _train_status(run: Path) -> str:
    """A training run's position read off its files, for the log-file heartbeat."""
    from rosa.experiments.harness.concurrent import epochs_done

    epoch, epochs = epochs_done(run)
    return f"epoch {epoch:.1f}/{epochs}" if epoch is not None and epochs is not None else "starting"


def _check_state_pool(ws: Workspace, arm: ArmSpec, pre: PretrainSpec, cfg: DemoConfig) -> None:
    """Before anything trains: the ROSA arm's state pool must cover its exact ratio (more action samples, e.g. with
    demo augmentation, need more states), else the run would stop after the baseline's training."""
    from rosa.train.data import prepare_data

    tc = ws.train_config(arm, pre, make=False)
    try:
        prepare_data(tc.data, tc.states, tc.ratio, tc.redraw_states, tc.val_fraction, tc.seed)
    except ValueError as e:
        raise ValueError(
            f"rosa demo: {e}. The pool is --state-scenes {cfg.state_scenes} x --samples-per-scene "
            f"{cfg.samples_per_scene}; raise one of them"
        ) from e


def write_report(
    cfg: DemoConfig,
    out: Path,
    runs: dict,
    results: dict,
    timings: dict,
    demos_dir: Path,
    states_dir: Path,
    command: str | None = None,
    unseen: dict | None = None,
) -> None:
    """The demo's report in ``out``: the set-up, success (on held-out tasks too when ``unseen`` has their
    evaluations), offline errors and failures, curves, rollouts, timing."""
    b, r = results["baseline"], results["rosa"]
    on = " on Meta-World" if cfg.benchmark == "metaworld" else ""
    rep = Report(f"ROSA demo{on}: baseline vs ROSA, preset {cfg.preset}")
    _setup_section(rep, cfg, runs, demos_dir, states_dir)
    _success_section(rep, cfg, b, r, out)
    if unseen:
        _success_section(rep, cfg, unseen["baseline"], unseen["rosa"], out, held_out=True)
    _offline_and_failures_section(rep, runs, b, r)
    _curves_and_rollouts_section(rep, cfg, runs, b, r, out)
    rep.heading("Timing (seconds, this run; 0 = reused from an earlier run)")
    if any("overlap" in k for k in timings):
        rep.text(
            "The two arms trained at once (half the cores each) and each was evaluated once trained, so the train "
            "and evaluate stages overlap: their wall-clock total is its own row."
        )
    rep.table(["stage", "seconds"], [[k, f"{v:.0f}"] for k, v in timings.items()])
    rep.heading("Reproduce")
    rep.code(command or reproduce_command(cfg))
    rep.write(out)


def _setup_section(rep: Report, cfg: DemoConfig, runs: dict, demos_dir: Path, states_dir: Path) -> None:
    from rosa.data.store import read_meta

    tasks = list(cfg.tasks)
    nd = read_meta(demos_dir).get("counts", {})
    ns = read_meta(states_dir).get("counts", {})
    kind = "of Meta-World's kept ML10 training tasks" if cfg.benchmark == "metaworld" else "tasks"
    where = f"{len(tasks)} {kind}"
    rep.text(
        f"Preset `{cfg.preset}` ({cfg.image_size} px), {cfg.demos_per_task} expert demos per task on "
        f"{where}, fine-tuned from {_start(cfg.init)} "
        f"for {cfg.epochs} epochs with seed {cfg.seed}. ROSA adds robot-state samples from {cfg.state_scenes} relevant "
        f"scenes at state:action = {cfg.ratio:g}, drawn "
        + (
            "around the demos' expert keyframes (the feasible action space)"
            if cfg.workspace == "feasible"
            else "in the wide default workspace"
        )
        + f"; both arms tokenize with the same bounds (the demos' range plus a margin). Closed-loop: {cfg.eval_episodes} episodes per task x "
        f"{cfg.eval_repeats} repeat(s) on fixed evaluation seeds (± is the sample std over repeats), at most 25 "
        "keyframe steps. The vision tower is "
        f"{'frozen' if cfg.freeze_vision else 'trained'}; the keyframes are Algorithm 1's"
        + (", with each gripper-only keyframe folded into the move before it." if cfg.fold_gripper else ".")
        + _objective(runs["baseline"])
    )
    rep.text(
        f"Data: {nd.get('num_samples', '?')} action samples ({_by_task(nd)}) and a pool of "
        f"{ns.get('num_samples', '?')} robot-state samples."
    )


def _success_section(
    rep: Report, cfg: DemoConfig, b: dict, r: dict, out: Path, held_out: bool = False
) -> None:
    """The success table, verdict and chart of one evaluation: the training tasks, or ``held_out`` ones."""
    tasks = list(cfg.unseen_tasks if held_out else cfg.tasks)
    if held_out:
        rep.heading("Success rate on held-out tasks (%)")
        rep.text(
            "The same protocol on tasks no arm trained on (Meta-World's ML10 test tasks, split `unseen`): the "
            "paper's claim is that robot-state data helps most here."
        )
    else:
        rep.heading("Success rate (%)")
    headers = ["method", *tasks, "average"]
    rows = []
    for name, res in (("baseline", b), ("ROSA", r)):
        rows.append(
            [name]
            + [fmt_sr(res["tasks"][t]["success_rate_mean"], repeat_std(res, t)) for t in tasks]
            + [fmt_sr(res["average"]["success_rate_mean"], repeat_std(res))]
        )
    rep.table(headers, rows)
    delta = r["average"]["success_rate_mean"] - b["average"]["success_rate_mean"]
    verdict = (
        f"ROSA {'beats' if delta > 0 else 'does not beat'} the baseline in this run "
        f"({delta:+.1f} points on average)."
    )
    verdict += noise_note(
        b["average"]["success_rate_mean"],
        r["average"]["success_rate_mean"],
        cfg.eval_episodes * cfg.eval_repeats * len(tasks),
    )
    rep.text(verdict + " Both arms share data, seed and epochs; ROSA's extra samples are robot states only.")
    chart = bar_chart(
        [*tasks, "average"],
        {
            "baseline": (
                [b["tasks"][t]["success_rate_mean"] for t in tasks] + [b["average"]["success_rate_mean"]],
                [repeat_std(b, t) for t in tasks] + [repeat_std(b)],
            ),
            "ROSA": (
                [r["tasks"][t]["success_rate_mean"] for t in tasks] + [r["average"]["success_rate_mean"]],
                [repeat_std(r, t) for t in tasks] + [repeat_std(r)],
            ),
        },
        out / ("success_unseen.png" if held_out else "success.png"),
        title="closed-loop success" + (", held-out tasks" if held_out else ""),
    )
    rep.image(chart, "Success rate per task, baseline vs ROSA" + (", held-out tasks" if held_out else ""))


def _offline_and_failures_section(rep: Report, runs: dict, b: dict, r: dict) -> None:
    from rosa.cycles import LOOP_STEPS, MAX_LOOP_PERIOD
    from rosa.sim.robot import INVALID_REASONS

    rep.text(
        "Offline, on the held-out validation keyframes of each run (free-running constrained decoding): a policy "
        "that cannot localise objects sits near the predict-the-mean error, and then 0 % says nothing about ROSA."
    )
    rep.table(
        ["method", "action pos err (cm)", "action gripper acc", "state pos err (cm)"],
        [[name, *_val_row(runs[key])] for name, key in (("baseline", "baseline"), ("ROSA", "rosa"))],
    )
    # One column per label in a fixed order: the three of an episode that ran out its steps (rosa.evaluate's
    # cycle_label) always, then the env's refusals of a move and any other label where an episode ended so; all
    # seven known labels at once would not fit the page.
    found = {k for res in (b, r) for k in res["failure_reasons"]}
    labels = ["stalled", "looping", "max_steps", *(k for k in INVALID_REASONS if k in found)]
    labels += sorted(found - set(labels))
    rep.text(
        f"Failed episodes by reason: one that ran out its steps is `stalled` (the same action for the last "
        f"{LOOP_STEPS}), `looping` (2 to {MAX_LOOP_PERIOD} actions in turn) or `max_steps` (still moving); the "
        "others are moves the env refused, which end the episode."
    )
    rep.table(
        ["method", *labels, "failed"],
        [
            [name, *(res["failure_reasons"].get(k, 0) for k in labels), sum(res["failure_reasons"].values())]
            for name, res in (("baseline", b), ("ROSA", r))
        ],
    )


def _curves_and_rollouts_section(
    rep: Report, cfg: DemoConfig, runs: dict, b: dict, r: dict, out: Path
) -> None:
    from rosa.plot import FewPointsWarning, plot_run

    tasks = list(cfg.tasks)
    rep.heading("Learning curves")
    for name, run in runs.items():
        with warnings.catch_warnings(record=True) as few:  # a tiny run: said in the caption, not as a warning
            warnings.simplefilter("always", FewPointsWarning)
            png = plot_run(run, out / f"curves_{name}.png", title=name)
        short = " (a very short run: some curves have too few points to draw)" if few else ""
        rep.image(png, f"training and validation curves: {name}{short}")
    rep.heading("Rollouts")
    gifs = []
    for name, res in (("baseline", b), ("rosa", r)):
        for t in tasks:
            vids = res["tasks"][t]["videos"]
            if vids:
                dst = out / "rollouts" / f"{name}_{t}.gif"
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(vids[0], dst)
                gifs.append((dst, f"{name}: first evaluation episode of {t}"))
    # One row per arm and one column per task while every cell is there and they stay wide enough to watch.
    rep.gallery(gifs, columns=len(tasks) if len(gifs) == 2 * len(tasks) and len(tasks) <= 4 else None)


def repeat_std(res: dict, task: str | None = None) -> float | None:
    """Sample std (ddof=1) over an evaluation's repeats of one task's success rate, or of the average over tasks;
    None for one repeat. eval.json's ``success_rate_std`` is the population std, so it is recomputed here."""
    per_task = res["tasks"]
    tasks = [task] if task else list(per_task)
    if not all(
        "per_repeat" in per_task[t] for t in tasks
    ):  # an eval.json without per-repeat rates: as recorded
        return (per_task[task] if task else res["average"])["success_rate_std"]
    rates = [sum(col) / len(col) for col in zip(*(per_task[t]["per_repeat"] for t in tasks), strict=True)]
    return sample_std(rates)


def _objective(run: Path) -> str:
    """The training objective the run resolved (its train_config.json), as a sentence for the report."""
    f = Path(run) / "train_config.json"
    resolved = json.loads(f.read_text()).get("resolved", {}) if f.is_file() else {}
    sigma, noise = resolved.get("bin_sigma"), resolved.get("token_noise") or 0.0
    if sigma is None:
        return ""
    if not sigma:
        text = " The action tokens are learnt with one-hot cross-entropy (the paper's objective)."
    else:
        text = (
            f" The pose tokens are learnt with soft bin targets (a Gaussian of {sigma:g} bins, rosa.train.loss); "
            "the gripper token with one-hot cross-entropy."
        )
    if noise:
        text += f" The pose tokens the LM reads in training carry Gaussian noise of {noise:g} bins."
    dropout = resolved.get("vision_dropout") or 0.0
    if dropout:
        text += f" In training, dropout of {dropout:g} acts on the projected image tokens."
    return text


def _val_row(run: Path) -> list[str]:
    """The last validation record of a run: action position error, gripper accuracy, state position error."""
    rows = [json.loads(x) for x in (Path(run) / "metrics.jsonl").read_text().splitlines() if x.strip()]
    val = next((x for x in reversed(rows) if x.get("event") == "val"), {})

    def cm(key: str) -> str:
        return f"{100 * val[key]:.1f}" if key in val else "-"

    grip = f"{val['action/gripper_acc']:.2f}" if "action/gripper_acc" in val else "-"
    return [cm("action/pos_err_m"), grip, cm("state/pos_err_m")]


def _by_task(counts: dict) -> str:
    return ", ".join(f"{t}: {n}" for t, n in sorted(counts.get("by_task", {}).items()))


def noise_note(sr_a: float, sr_b: float, episodes: int) -> str:
    """A sentence when two success rates (%) over ``episodes`` each differ by less than two standard errors of
    their difference (one seed, a few dozen episodes: a winner must not be declared on noise), else ``""``."""
    p = (sr_a + sr_b) / 200
    se = 100 * (2 * p * (1 - p) / episodes) ** 0.5 if episodes > 0 else 0.0
    if se == 0 or abs(sr_b - sr_a) >= 2 * se:
        return ""
    return (
        f" That is within sampling noise: the standard error of the difference over {episodes} episodes per arm"
        f" is {se:.1f} points."
    )


def _start(init: str) -> str:
    """What the arms were fine-tuned from, in words (``init``: "pretrained", "random" or a checkpoint)."""
    return {"pretrained": "the tiny pretrained VLM", "random": "random init"}.get(
        init, f"the checkpoint `{init}`"
    )


_FLAG_PAIRS = {
    "freeze_vision": ("--freeze-vision", "--train-vision"),
    "fold_gripper": ("--fold-gripper", "--no-fold-gripper"),
    "concurrent_arms": ("--concurrent-arms", "--sequential-arms"),
}


def reproduce_command(cfg: DemoConfig) -> str:
    """The ``rosa demo`` command line that gives ``cfg`` (only the options that differ from the defaults)."""
    from dataclasses import fields

    # The benchmark before the options it sets defaults for, so the line reads as it runs.
    parts = ["rosa demo"] + ([f"--benchmark {cfg.benchmark}"] if cfg.benchmark != "tabletop" else [])
    defaults = benchmark_defaults(cfg.benchmark)
    for f in fields(DemoConfig):
        v = getattr(cfg, f.name)
        if f.name in ("progress", "workers", "keep_checkpoints", "benchmark") or (
            v == defaults[f.name] and f.name != "out"
        ):
            continue
        if f.name in _FLAG_PAIRS:  # booleans are flag pairs on the CLI, not values
            parts.append(_FLAG_PAIRS[f.name][0 if v else 1])
            continue
        flag = "--" + f.name.replace("_", "-")
        parts.append(f"{flag} {','.join(v) if isinstance(v, tuple) else v}")
    return " ".join(parts)
