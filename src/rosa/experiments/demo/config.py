"""What ``rosa demo`` runs: :class:`DemoConfig`, each benchmark's defaults, and the command line that gives a config.

The tabletop's defaults are DemoConfig's own fields; ``--benchmark metaworld`` sets those of
:func:`metaworld_defaults` where the command line leaves them (:func:`demo_config`). This module sits below the
demo's report and run, which both import it; it imports neither.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from rosa.train.config import DEMO_RECIPE

DEFAULT_TASKS = ("pick_place", "slide_block", "open_drawer")
BENCHMARKS = ("tabletop", "metaworld")


@dataclass(frozen=True)
class DemoConfig:
    out: str = field(default="outputs/demo", metadata={"path": True})
    """Output dir (report.md/.html; work/ caches stages)."""
    # Meta-World's defaults (tasks, demos, scenes, episodes) are metaworld_defaults(); the tabletop's are below.
    benchmark: str = "tabletop"
    """tabletop (our MuJoCo tasks) or metaworld (ML10's kept training tasks, plus its held-out tasks evaluated;
    its own defaults for --tasks, --held-out-tasks, --demos-per-task, --state-scenes and --eval-episodes)."""
    tasks: tuple[str, ...] = DEFAULT_TASKS
    """Comma-separated benchmark tasks."""
    # Meta-World's default is every kept ML10 test task (metaworld_defaults); the tabletop has none (its held-out
    # variants are the unseen study's, rosa.experiments.unseen).
    held_out_tasks: tuple[str, ...] = ()
    """Comma-separated held-out tasks, evaluated too and never trained on (Meta-World; default: ML10's kept test
    tasks)."""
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
        # Here, not at the top: rosa.sim.metaworld loads mujoco, which `rosa --help` must not.
        from rosa.sim import metaworld

        if self.benchmark == "metaworld":
            _require_metaworld()
            specs = metaworld.tasks()
            valid = [t for t, spec in specs.items() if not spec.held_out]
            wrong = [t for t in self.tasks if t not in valid]
            held_out = [t for t, spec in specs.items() if spec.held_out]
            wrong_held_out = [t for t in self.held_out_tasks if t not in held_out]
            if wrong_held_out:
                raise ValueError(
                    f"DemoConfig.held_out_tasks: {wrong_held_out} are not held-out tasks of benchmark 'metaworld'; "
                    f"valid: {held_out}"
                )
        else:
            valid, wrong = [], [t for t in self.tasks if t in metaworld.ml10_tasks()]
            if self.held_out_tasks:
                raise ValueError(
                    "DemoConfig.held_out_tasks: only Meta-World has held-out tasks (pass --benchmark metaworld); "
                    "the tabletop's held-out variants are rosa experiment unseen's"
                )
        if wrong:
            raise ValueError(
                f"DemoConfig.tasks: {wrong} are not training tasks of benchmark {self.benchmark!r}"
                + (f"; valid: {valid}" if valid else "; pass --benchmark metaworld for Meta-World's tasks")
            )


def metaworld_defaults() -> dict[str, object]:
    """The DemoConfig fields ``--benchmark metaworld`` sets where the command line leaves them (the tabletop's
    defaults are the fields' own); needs the optional ``metaworld`` package for its task list."""
    from rosa.sim import metaworld

    _require_metaworld()
    return {
        # The ML10 training tasks whose keyframe replay reaches 95 % (results/metaworld/replay.md).
        "tasks": tuple(t for t, spec in metaworld.tasks().items() if not spec.held_out),
        # ML10's kept test tasks, evaluated on the `unseen` split: the paper's claim about unseen tasks.
        "held_out_tasks": tuple(t for t, spec in metaworld.tasks().items() if spec.held_out),
        # 10 tasks x 40 demos: about the tabletop default's 3 x 150 keyframe samples, so an epoch costs the same.
        "demos_per_task": 40,
        # 8 scenes per task (the tabletop's ~17 per task over 8 tasks would double the state collection); drawn
        # around each task's expert keyframes, as workspace="feasible" (DemoConfig's default) has it.
        "state_scenes": 80,
        # 10 tasks x 8 episodes x 3 repeats: 240 episodes per arm, about the tabletop's 225 (the same standard error).
        "eval_episodes": 8,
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
    out = {f.name: f.default for f in fields(DemoConfig)}
    out.update(metaworld_defaults() if benchmark == "metaworld" else {})
    out["benchmark"] = benchmark
    return out


_FLAG_PAIRS = {
    "freeze_vision": ("--freeze-vision", "--train-vision"),
    "fold_gripper": ("--fold-gripper", "--no-fold-gripper"),
    "concurrent_arms": ("--concurrent-arms", "--sequential-arms"),
}


def reproduce_command(cfg: DemoConfig) -> str:
    """The ``rosa demo`` command line that gives ``cfg`` (only the options that differ from the defaults)."""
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
