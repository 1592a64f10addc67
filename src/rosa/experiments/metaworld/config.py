"""The Meta-World held-out-task study's design: its tasks, arms, matched settings and scales."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec

ARMS = ("baseline", "rosa", "rosa-shuffled")
STARTS = ("arm-text", "bundled")
# ML10's training and held-out tasks whose keyframe replay reaches 95 % (results/metaworld/replay.md); fixed here,
# not read from the package, so that the study's run keys do not move with rosa.sim.metaworld's task list.
TRAIN_TASKS = (
    "mw_reach", "mw_push", "mw_pick_place", "mw_door_open", "mw_drawer_close", "mw_button_press_topdown", "mw_peg_insert_side", "mw_window_open",
    "mw_sweep", "mw_basketball",
)  # fmt: skip
HELD_OUT_TASKS = ("mw_drawer_open", "mw_door_close", "mw_shelf_place")
STATE_GOAL_CM = 5.0  # the manipulation check: ROSA's held-out state error at most this ...
STATE_GOAL_OF_PRIOR = 0.5  # ... and at most this fraction of a constant answer's (the pool's mean state)
FLOOR = 0.02  # below this pooled held-out success in every arm, the held-out question cannot be answered
DECIDING_SEEDS = 5  # fewer: the exact sign-flip test cannot reach p < 0.05 (3 seeds: p >= 1/8), so a pilot


@dataclass(frozen=True)
class MetaWorldStudyConfig:
    """One Meta-World held-out-task study. The defaults are the protocol's."""

    tasks: tuple[str, ...] = TRAIN_TASKS
    """Training tasks: every arm's demos, and the scenes of the state pool."""
    held_out_tasks: tuple[str, ...] = HELD_OUT_TASKS
    """Tasks no arm trains on, evaluated on Meta-World's held-out split."""
    demos_per_task: int = field(default=20, metadata={"range": (1, None)})
    """Expert demos per training task: the low-data rung."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Training seeds; each draws its own demos and state pool. Fewer than five make a pilot."""
    bounds_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Seeds whose demos fix the bins of every arm, whichever seeds run (so a pilot's runs are the study's own)."""
    steps: int = field(default=3000, metadata={"range": (1, None)})
    """Optimizer steps of every arm (the baseline sees its demos more often)."""
    ratio: float = 0.25
    """State:action ratio of the ROSA arms (the paper's 1:4)."""
    state_scenes: int = field(default=200, metadata={"range": (2, None)})
    """Scenes of each seed's state pool, drawn over the training tasks."""
    samples_per_scene: int = field(default=10, metadata={"range": (1, None)})
    """Robot states per scene."""
    eval_episodes: int = field(default=10, metadata={"range": (1, None)})
    """Layouts per task; every arm and seed plays the same ones."""
    eval_max_steps: int = field(default=25, metadata={"range": (1, None)})
    """Keyframe moves per episode."""
    heldout_state_scenes: int = field(default=30, metadata={"range": (2, None)})
    """Scenes of the manipulation check's states (seed 999: no training pool's)."""
    start: str = "arm-text"
    """Starting VLM: 'arm-text' (asked where the gripper is, answered in text; its action tokens mean nothing) or
    'bundled' (the bundled VLM, whose action tokens already mean tabletop image positions)."""
    arms: tuple[str, ...] = ARMS
    """Arms to train: 'baseline', 'rosa' and optionally 'rosa-shuffled'."""
    image_size: int = 96
    """Image side in pixels (the xs preset's)."""
    preset: str = "xs"
    """Model preset."""
    pretrain_scenes: int | None = None
    """Scenes of the starting VLM's pretraining (None: the start's bundled recipe)."""
    pretrain_epochs: int | None = None
    """Epochs of the starting VLM's pretraining (None: the recipe's)."""
    pretrain_tower_steps: int | None = None
    """Tower steps of the starting VLM's pretraining (None: the recipe's)."""

    def __post_init__(self) -> None:
        overlap = sorted(set(self.tasks) & set(self.held_out_tasks))
        checks = [
            ("tasks", len(self.tasks) >= 1 and all(t.startswith("mw_") for t in self.tasks), "Meta-World tasks (mw_*)"),
            ("held_out_tasks", len(self.held_out_tasks) >= 1 and not overlap
             and all(t.startswith("mw_") for t in self.held_out_tasks),
             f"Meta-World tasks (mw_*) that are not training tasks (both: {overlap})"),
            ("seeds", len(self.seeds) >= 2 and len(set(self.seeds)) == len(self.seeds), "two or more distinct seeds"),
            ("bounds_seeds", len(self.bounds_seeds) >= 1, "one or more seeds"),
            ("ratio", 0 < self.ratio <= 1, "a number in (0, 1]"),
            ("start", self.start in STARTS, f"one of {list(STARTS)}"),
            ("arms", "baseline" in self.arms and "rosa" in self.arms and set(self.arms) <= set(ARMS),
             f"'baseline', 'rosa' and optionally 'rosa-shuffled' (valid: {list(ARMS)})"),
        ]  # fmt: skip
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(
                    f"MetaWorldStudyConfig.{name}: expected {expected}, got {getattr(self, name)!r}"
                )


SCALES = {
    "default": MetaWorldStudyConfig(),
    # Structure only (tests): two training tasks, one held out, a few steps, from the bundled VLM.
    "tiny": MetaWorldStudyConfig(
        tasks=("mw_reach", "mw_push"), held_out_tasks=("mw_drawer_open",), demos_per_task=2, seeds=(0, 1),
        bounds_seeds=(0, 1), steps=3,
        state_scenes=2, samples_per_scene=3, eval_episodes=1, eval_max_steps=2, heldout_state_scenes=2,
        start="bundled",
    ),
}  # fmt: skip


def pretrain_spec(cfg: MetaWorldStudyConfig) -> PretrainSpec:
    base = PretrainSpec(cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, 0, cfg.pretrain_tower_steps)
    return replace(base, where_answer="text") if cfg.start == "arm-text" else base


def demos_spec(cfg: MetaWorldStudyConfig, seed: int) -> DemoSpec:
    return DemoSpec(cfg.tasks, cfg.demos_per_task, seed=seed, image_size=cfg.image_size)


def state_spec(cfg: MetaWorldStudyConfig, seed: int) -> StateSpec:
    return StateSpec(
        "relevant", cfg.state_scenes, cfg.samples_per_scene, tasks=cfg.tasks, seed=seed, image_size=cfg.image_size,
        workspace_from=demos_spec(cfg, seed),
    )  # fmt: skip


def arms(cfg: MetaWorldStudyConfig, seed: int) -> dict[str, ArmSpec]:
    """Every arm of one seed. They differ only in the fields their names say (tested)."""
    common = dict(
        demos=demos_spec(cfg, seed), preset=cfg.preset, seed=seed, max_steps=cfg.steps,
        bin_sigma=0.0, token_noise=0.0, freeze_vision=False,
        bounds_from=tuple(demos_spec(cfg, s) for s in cfg.bounds_seeds),  # one set of bins for every arm and seed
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


def eval_specs(cfg: MetaWorldStudyConfig, workers: int) -> dict[str, EvalSpec]:
    """The two closed-loop protocols: the training tasks (their train split) and the held-out tasks."""
    train = EvalSpec(cfg.tasks, cfg.eval_episodes, 1, cfg.eval_max_steps, workers=workers)
    return {"train": train, "held_out": replace(train, tasks=cfg.held_out_tasks, split="unseen")}


def heldout_states_spec(cfg: MetaWorldStudyConfig) -> StateSpec:
    return StateSpec(
        "relevant", cfg.heldout_state_scenes, 10, tasks=cfg.tasks, seed=999, image_size=cfg.image_size,
        workspace_from=demos_spec(cfg, cfg.seeds[0]),
    )  # fmt: skip


def reproduce_command(scale: str, cfg: MetaWorldStudyConfig) -> str:
    base = SCALES[scale]
    parts = [f"rosa experiment metaworld --scale {scale}"]
    if cfg.seeds != base.seeds:
        parts.append("--seeds " + ",".join(map(str, cfg.seeds)))
    for name in ("demos_per_task", "steps", "state_scenes", "start"):
        if getattr(cfg, name) != getattr(base, name):
            parts.append(f"--{name.replace('_', '-')} {getattr(cfg, name)}")
    if cfg.arms != base.arms:
        parts.append("--arms " + ",".join(cfg.arms))
    return " ".join(parts)
