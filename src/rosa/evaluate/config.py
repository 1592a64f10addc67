"""What an evaluation is asked to do (:class:`EvalConfig`), one episode of it (:class:`EpisodeSpec`) and what
that episode gave (:class:`EpisodeResult`, one line of ``OUT/episodes.jsonl``)."""

from __future__ import annotations

from dataclasses import dataclass, field

ORACLE = "oracle"
"""Policy spec for the scripted expert (privileged state): the protocol's upper reference."""
RANDOM = "random"
"""Policy spec for uniformly random actions inside the task's workspace: the lower reference."""


@dataclass(frozen=True)
class EvalConfig:
    policy: str  # a checkpoint / run directory, or "oracle" / "random"
    """Run or checkpoint dir; or 'oracle' / 'random' references."""
    tasks: tuple[str, ...]
    """Benchmark tasks (repeat the option or comma-separate)."""
    out: str = field(metadata={"path": True})
    """Results dir."""
    episodes: int = field(default=25, metadata={"range": (1, 100_000)})  # per task and repeat (paper: 25)
    """Episodes per task and repeat (paper: 25)."""
    repeats: int = field(default=3, metadata={"range": (1, 1000)})  # paper: 3
    """Repeats on fresh seeds (paper: 3); SR is mean ± std over them."""
    max_steps: int = field(
        default=25, metadata={"range": (1, 10_000)}
    )  # keyframe moves per episode (PerAct protocol)
    """Keyframe steps per episode before it counts as failed."""
    split: str = (
        "train"  # "train" = the training distribution of variants; "unseen" = held-out variants (Tab. 4)
    )
    """'train' variants, or 'unseen' held-out variants (Tab. 4)."""
    variant: str | None = None  # one held-out variant for split="unseen"; None = cycle through all
    """With --split unseen: only this held-out variant."""
    image_size: int | None = field(
        default=None, metadata={"range": (96, 336)}
    )  # None: taken from the checkpoint
    """Env image size (default: the checkpoint's)."""
    workers: int = field(default=1, metadata={"range": (1, 256)})
    """Parallel episode worker processes."""
    videos: int = field(
        default=1, metadata={"range": (0, 10_000)}
    )  # the first N episodes of each task (repeat 0)
    """Record a GIF of the first N episodes of each task."""
    video_size: int = field(default=224, metadata={"range": (96, 336)})
    """Square size of the recorded GIFs, in px."""
    seed: int = field(
        default=0, metadata={"range": (0, 2_147_483_647)}
    )  # episode seeds come from eval_seed()
    """Seed of the 'random' reference policy (episode seeds are fixed by the protocol)."""

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("EvalConfig.tasks: give at least one task")
        for name, v in (
            ("episodes", self.episodes),
            ("repeats", self.repeats),
            ("max_steps", self.max_steps),
        ):
            if v < 1:
                raise ValueError(f"EvalConfig.{name}: expected >= 1, got {v}")
        if self.workers < 1:
            raise ValueError(f"EvalConfig.workers: expected >= 1, got {self.workers}")
        if self.split not in ("train", "unseen"):
            raise ValueError(f"EvalConfig.split: expected 'train' or 'unseen', got {self.split!r}")


@dataclass(frozen=True)
class EpisodeSpec:
    task: str
    repeat: int
    index: int
    seed: int
    variant: str | None
    record_video: bool

    @property
    def key(self) -> str:
        return f"{self.task}/{self.variant or '-'}/{self.repeat}/{self.index}"


@dataclass
class EpisodeResult:
    task: str
    repeat: int
    index: int
    seed: int
    variant: str | None
    success: bool
    steps: int
    reason: str  # "success", "max_steps", "stalled", "looping", "policy_done", or the env's invalid reason
    instruction: str
    video: str | None = None

    @property
    def key(self) -> str:
        return f"{self.task}/{self.variant or '-'}/{self.repeat}/{self.index}"
