"""What a pretraining run is: :class:`PretrainConfig` and the task lists its scenes come from."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rosa.sim.tasks import load_all

# The default: fruit-and-container scenes, the bundled VLM's recipe.
VQA_TASKS = ("pick_place", "two_in_container")
# Every task of the benchmark in a fixed order (scene i comes from tasks[i % len(tasks)]; `rosa pretrain --tasks
# all`), so a task added to the registry later does not change that recipe. Not the default: the same budget spread
# over every task localised worse (docs/research/2026-12-18-vlm-pretraining-scenes.md).
EVERY_TASK = (
    "pick_place",
    "two_in_container",
    "close_jar",
    "open_drawer",
    "put_item_in_drawer",
    "slide_block",
    "push_buttons",
    "turn_tap",
)
# How a "where is the X in the image?" question is answered (PretrainConfig.where_answer): "tokens", two action
# tokens <act_u><act_v> (256 bins), or "text", two integers "u v" in per cent of the image width and height.
WHERE_ANSWERS = ("tokens", "text")


@dataclass(frozen=True)
class PretrainConfig:
    out: str = field(metadata={"path": True})
    """Output directory: data/ (the VQA set) and the checkpoint."""
    preset: str = "xs"
    """Tiny model preset to pretrain."""
    scenes: int = field(default=1000, metadata={"range": (1, 1_000_000)})
    """Simulated scenes to caption."""
    # Phase 2 at 3e-4 for 8 epochs: only then does the LM read positions off the tower's tokens
    # (docs/research/2026-12-15-tiny-vlm-pretraining.md).
    epochs: int = field(default=8, metadata={"range": (1, 10_000)})
    """Phase-2 (VQA) pretraining epochs."""
    max_steps: int = field(default=0, metadata={"range": (0, 1_000_000_000)})
    """Stop after this many optimizer steps (0: epochs decide)."""
    lr: float = field(default=3e-4, metadata={"range": (1e-12, 10.0)})
    """Phase-2 peak learning rate."""
    batch_size: int = field(default=32, metadata={"range": (1, 65_536)})
    """Per-process batch size."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """Seed of the scene generation and of training."""
    workers: int = field(default=1, metadata={"range": (1, 256)})  # the data does not depend on it
    """Processes rendering scenes."""
    val_fraction: float = field(default=0.05, metadata={"range": (0.0, 0.99)})
    """Fraction of the VQA set held out for validation."""
    progress: bool = True
    """Show progress: bars on a terminal, a line at least every 30 s in a log file."""
    tower_steps: int = field(default=1500, metadata={"range": (0, 1_000_000_000)})
    """Phase-1 tower localisation steps (direct (u, v) regression), 0 skips it."""
    tower_lr: float = field(default=1e-3, metadata={"range": (1e-12, 10.0)})
    """Phase-1 learning rate."""
    tower_batch_size: int = field(default=32, metadata={"range": (1, 65_536)})
    """Phase-1 batch size."""
    # Scenes with the arm posed at a random safe pose (the robot-state collector's workspace and safety checks)
    # and the question "where is the gripper in the image?": a web VLM grounds any visible object, a robot
    # gripper included, in 2-D; without it the tower had no features for the arm
    # (docs/research/2026-12-15-paper-tables-default-scale.md). Still no robot state: no pose in the robot's frame, no
    # gripper opening.
    arm_fraction: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    """Share of scenes with the arm at a random pose and a 'where is the gripper' question."""
    # Of the posed scenes, this share poses the fingertips near a scene object (0-16 cm above it, pointing down,
    # open or closed) instead of anywhere in the workspace: the poses a task's expert passes through around an
    # object, where VLAs fine-tuned from a VLM without them confused the pre-grasp with the grasp
    # (docs/research/2026-12-18-near-object-vlm.md). Still 2-D grounding of the gripper only.
    arm_near_fraction: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    """Share of those posed scenes with the fingertips 0-16 cm above a scene object."""
    tasks: tuple[str, ...] = VQA_TASKS
    """The simulator tasks whose scenes are captioned (EVERY_TASK: every benchmark task)."""
    # Share of scenes drawn from one of their task's held-out variants (a cube, a box, distractors, a novel
    # block): a web VLM knows objects that the robot data never shows, which the paper's generalisation claim
    # rests on. Demos and robot states keep the training variants whatever this is.
    unseen_fraction: float = field(default=0.0, metadata={"range": (0.0, 1.0)})
    """Share of scenes from their task's held-out variants (objects the demos never show)."""
    # "tokens": where answers are the action tokens <act_u><act_v>, so the action tokens reach fine-tuning
    # already meaning image positions. "text": digits, "37 52" (per cent of the width and height), as a web VLM
    # answers; the action tokens then mean nothing before fine-tuning.
    where_answer: str = "tokens"
    """How 'where is the X in the image?' is answered: tokens (`<act_u><act_v>`, the action tokens) or text ('37 52',
    per cent of the image width and height: the action tokens then mean nothing yet)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        known = load_all()
        unknown = [t for t in self.tasks if t not in known]
        if not self.tasks or unknown:
            raise ValueError(
                f"PretrainConfig.tasks: expected one or more of {', '.join(known)}, got {list(self.tasks)!r}"
            )
        checks = [
            ("scenes", self.scenes >= 1, "an integer >= 1"),
            ("epochs", self.epochs >= 1, "an integer >= 1"),
            ("max_steps", self.max_steps >= 0, "an integer >= 0"),
            ("lr", self.lr > 0, "a number > 0"),
            ("batch_size", self.batch_size >= 1, "an integer >= 1"),
            ("tower_steps", self.tower_steps >= 0, "an integer >= 0 (0 skips phase 1)"),
            ("tower_lr", self.tower_lr > 0, "a number > 0"),
            ("tower_batch_size", self.tower_batch_size >= 1, "an integer >= 1"),
            ("val_fraction", 0.0 <= self.val_fraction < 1.0, "a number in [0, 1)"),
            ("arm_fraction", 0.0 <= self.arm_fraction <= 1.0, "a number in [0, 1]"),
            ("unseen_fraction", 0.0 <= self.unseen_fraction <= 1.0, "a number in [0, 1]"),
            ("where_answer", self.where_answer in WHERE_ANSWERS, f"one of {', '.join(WHERE_ANSWERS)}"),
            (
                "arm_near_fraction",
                0.0 <= self.arm_near_fraction <= 1.0,
                "a number in [0, 1] (of the posed scenes)",
            ),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"PretrainConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

    def data_plan(self, image_size: int) -> dict[str, Any]:
        """Everything the VQA set depends on (and nothing else)."""
        plan = {"scenes": self.scenes, "seed": self.seed, "tasks": list(self.tasks), "image_size": image_size}
        if self.arm_fraction:  # absent at 0, so sets made before the field existed keep their plan
            plan["arm_fraction"] = self.arm_fraction
        if self.arm_fraction and self.arm_near_fraction:  # likewise
            plan["arm_near_fraction"] = self.arm_near_fraction
        if self.unseen_fraction:  # likewise
            plan["unseen_fraction"] = self.unseen_fraction
        if self.where_answer != "tokens":  # likewise
            plan["where_answer"] = self.where_answer
        return plan
