"""TrainConfig: every knob of a training run, with the paper's defaults (Sec. 3.3)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from rosa.core import FEASIBLE_MARGIN
from rosa.model.locate import expand_bundled
from rosa.model.memory import LOAD_IN_CHOICES

PAPER_LR = 2e-5
"""Full fine-tuning of a *pretrained* VLM (paper Sec. 3.3)."""

TINY_RANDOM_INIT_LR = 1e-3
"""Default for the tiny presets trained from random init (or from our own small ``rosa pretrain`` stage).

2e-5 is tuned for a 7B model that already knows vision and language; a few-million-parameter model starting
from scratch barely moves at that rate (the lr sweep: docs/research/2026-12-15-what-limits-the-tiny-default.md).
Pass ``lr`` to override.
"""

TINY_FINETUNE_LR = 3e-4
"""Default for a tiny preset fine-tuned from a checkpoint (``init``: e.g. the ``rosa pretrain`` VLM).

Lower than from random init: the LM's readout of positions forms slowly and a high rate memorises first
(docs/research/2026-12-15-tiny-vlm-pretraining.md).
"""

REPORT_TO_CHOICES = ("none", "tensorboard", "wandb", "trackio")
"""Experiment trackers a run can log to (through accelerate's trackers), beside RUN/metrics.jsonl."""

DEFAULT_STATE_RATIO = 0.25
"""state : action = 1 : 4 (paper Sec. 3.3)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``train(TrainConfig(...))`` returns the run directory.

    Data: ``data`` are dataset directories (rosa.data.store) holding action samples, or a dataset
    already mixed with states (``rosa data mix``): that one is used as it is. ``states`` names a pool of
    robot-state samples mixed in *on the fly* at exactly ``ratio`` states per action (the data stage's
    :func:`rosa.data.mix.select_state_indices`), re-drawn each epoch when ``redraw_states`` (so the
    whole pool is seen over the epochs) or drawn once.
    """

    data: tuple[str, ...] = field(metadata={"path": True})
    """Dataset dir(s): expert actions, or a mixed dataset."""
    out: str = field(metadata={"path": True})
    """Run directory (rerun the same command to resume a killed run)."""
    states: tuple[str, ...] = field(default=(), metadata={"path": True})
    """Robot-state dataset(s) mixed in on the fly."""
    ratio: float = field(default=DEFAULT_STATE_RATIO, metadata={"range": (0.0, 100.0)})
    """States per action when mixing on the fly (0.25 = the paper's 1:4)."""
    redraw_states: bool = True
    """Draw the on-the-fly states afresh every epoch (off: once, for the whole run)."""
    # The tokenizer's range. "actions": the action samples' min/max widened by bounds_margin (m, rad), so arms that
    # share demos share bins whatever states they add (states drawn in the feasible space lie inside); "all":
    # fitted on every sample, states included (each arm then gets its own bins).
    bounds: str = "actions"
    """Tokenizer range: actions (the action samples' range plus --bounds-margin, the same for every arm on these
    demos) or all (fitted on every sample, states included)."""
    bounds_margin: tuple[float, float] = FEASIBLE_MARGIN
    """Metres,radians added to the action range (with --bounds actions)."""
    # Datasets whose action samples fix the tokenizer's range instead of this run's own (widened by bounds_margin,
    # with bounds "actions"): arms and seeds that draw different demos then still share one set of bins.
    bounds_from: tuple[str, ...] = field(default=(), metadata={"path": True})
    """Dataset(s) whose action samples fix the range instead (with --bounds actions)."""
    # A control: the training states' targets permuted among themselves (same images, wrong labels).
    shuffle_state_labels: bool = False
    """Control: permute the training states' targets among themselves."""
    # model
    preset: str = "xs"
    """Model preset (rosa.model.presets); 'imagebc' = the Image-BC baseline."""
    model: str = "rosa"  # "rosa" (the VLA) or "imagebc" (the Image-BC baseline)
    """'rosa' or 'imagebc'."""
    # A pretrain stage output or any checkpoint to start from (rosa.model.locate): a directory, an owner/name hub id,
    # or bundled:<name> (a VLM shipped in the package), which is stored as its directory.
    init: str | None = None
    """Start from this checkpoint: a `bundled:<name>` VLM, a rosa run or checkpoint, or a VLM of a supported family
    (a save_pretrained directory or an owner/name hub id)."""
    lora: bool = False
    """Train LoRA adapters on the LM instead of all its weights."""
    # Memory for big models (rosa.model.memory). Gradient checkpointing: the LM's (and a hub tower's) layers
    # recompute their activations in the backward pass instead of keeping them: the same loss and gradients,
    # less memory, more compute.
    gradient_checkpointing: bool = False
    """Recompute the LM's (and a hub tower's) activations in the backward pass: less memory, more compute, the
    same loss."""
    # "8bit" / "4bit": the pretrained LM loaded quantised by bitsandbytes (QLoRA), so only with lora, a
    # pretrained LM (lm_id / llava_id, or a LLaVA-family --init) and a CUDA GPU; "full": as the preset says.
    load_in: str = "full"
    """full, 8bit or 4bit: load the pretrained LM quantised by bitsandbytes (with --lora, on a CUDA GPU)."""
    # optimisation (paper Sec. 3.3: 6 epochs in sim, lr 2e-5, warmup + cosine decay)
    epochs: int = field(default=6, metadata={"range": (1, 10_000)})
    """Epochs (paper: 6 in simulation)."""
    max_steps: int = field(default=0, metadata={"range": (0, 1_000_000_000)})
    """Stop after this many optimizer steps (0: epochs decide; the schedule spans them)."""
    lr: float | None = field(default=None, metadata={"range": (1e-12, 10.0)})
    """Peak learning rate (default: 2e-5 for pretrained hub models, 3e-4 for a tiny preset from --init, else
    1e-3)."""
    # The vision tower's lr as a fraction of lr (LLaVA-OneVision style): a pretrained tower can adapt a little
    # (e.g. to see the gripper's fingers) without being overwritten by the first steps. 1.0: one lr for all.
    vision_lr_scale: float = field(default=1.0, metadata={"range": (0.0, 100.0)})
    """The vision tower's lr as a fraction of --lr."""
    # Soft bin targets (rosa.train.loss): std in bins of a Gaussian around each pose-token label; 0, the default, is
    # the paper's one-hot CE (rosa demo turns 16 on; docs/research/2026-12-17-soft-bin-targets.md).
    bin_sigma: float = field(default=0.0, metadata={"range": (0.0, 256.0)})
    """Soft bin targets: std in bins of a Gaussian around each pose-token label (0 = the paper's one-hot CE). See
    docs/research/2026-12-17-soft-bin-targets."""
    # Gaussian noise (std, bins) on the teacher-forced pose tokens the LM reads while training (labels unchanged;
    # rosa.train.loss.jitter_pose_inputs): without it the gripper token is read off the exact pose tokens. 0: off.
    token_noise: float = field(default=0.0, metadata={"range": (0.0, 256.0)})
    """Gaussian noise (std, bins) on the teacher-forced pose tokens while training, so that later tokens (the
    gripper) read the image, not the exact pose tokens (0 = off)."""
    # Dropout (probability) on the projected image tokens the LM reads, in training only (rosa.train.adapters), against
    # memorising the few keyframes; no dependable gain measured (docs/research/2026-12-17-soft-bin-targets.md). 0: off.
    vision_dropout: float = field(default=0.0, metadata={"range": (0.0, 0.99)})
    """Dropout on the projected image tokens while training (0 = off, the paper's recipe)."""
    # Weight of an auxiliary loss (not in the paper) on towers with a fovea (rosa.model.tower): the fovea's
    # location heatmap is pulled towards the pixel the true TCP projects to, for state samples only (their target
    # is the current pose) and only where the state dataset's meta.json records the camera. 0: off.
    tcp_heatmap_weight: float = field(default=0.0, metadata={"range": (0.0, 1000.0)})
    """Weight of the auxiliary loss pulling the fovea's location towards the pixel the TCP projects to, on state
    samples whose dataset records the camera (0 = off, the paper's recipe)."""
    warmup_ratio: float = field(default=0.03, metadata={"range": (0.0, 1.0)})  # LLaVA's fine-tuning recipe
    """Fraction of steps with linear warmup, then cosine decay."""
    weight_decay: float = field(default=0.0, metadata={"range": (0.0, 10.0)})  # LLaVA's fine-tuning recipe
    """AdamW weight decay (not on biases and norms)."""
    adam_betas: tuple[float, float] = (0.9, 0.999)
    """AdamW's beta1,beta2."""
    max_grad_norm: float = field(default=1.0, metadata={"range": (0.0, 1e6)})
    """Clip the gradient norm to this (0: no clipping)."""
    batch_size: int = field(default=16, metadata={"range": (1, 65_536)})  # per process
    """Per-process batch size."""
    grad_accum: int = field(default=1, metadata={"range": (1, 4096)})
    """Gradient accumulation steps."""
    mixed_precision: str = "auto"  # "auto": bf16 on a GPU that has it, never on CPU; or "no", "bf16", "fp16"
    """auto (bf16 on a GPU that has it), no, bf16, fp16."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """The one seed of the run (split, order, init, state draws)."""
    # data split and bookkeeping
    val_fraction: float = field(
        default=0.1, metadata={"range": (0.0, 0.99)}
    )  # of episodes, held out by episode
    """Fraction of episodes held out for validation."""
    val_max_samples: int = field(default=512, metadata={"range": (1, 1_000_000_000)})
    """Validation samples per kind at the most, to keep validation cheap."""
    save_every_steps: int = field(default=50, metadata={"range": (1, 1_000_000_000)})
    """Save resumable state (optimizer, scheduler, RNG, position) every N optimizer steps."""
    save_epoch_checkpoints: bool = True
    """Keep a checkpoint of every epoch beside final/."""
    log_every_steps: int = field(default=10, metadata={"range": (1, 1_000_000_000)})
    """Log the training metrics every N optimizer steps."""
    # Experiment trackers, comma-separated (REPORT_TO_CHOICES): "none", or any of tensorboard (RUN/tensorboard),
    # wandb, trackio. metrics.jsonl is written in any case. Offline: wandb with WANDB_MODE=offline (files in
    # RUN/wandb); trackio is local unless told of a Space.
    report_to: str = "none"
    """Experiment trackers: none, or comma-separated tensorboard (RUN/tensorboard), wandb, trackio. Offline:
    WANDB_MODE=offline; trackio is local by default."""
    tensorboard: bool = False  # older spelling of report_to="tensorboard" (either turns it on)
    progress: bool = True
    """Show progress: a bar on a terminal, a line at least every 30 s in a log file."""
    extra: dict[str, Any] = field(default_factory=dict)  # model-builder options passed through

    def __post_init__(self) -> None:
        self._normalise()
        if not self.data:
            raise ValueError("TrainConfig.data: expected at least one dataset directory")
        checks = self._checks()
        if self.model == "imagebc":  # its CNN has no separate vision tower to freeze or slow down
            checks += self._imagebc_checks()
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"TrainConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

    def _normalise(self) -> None:
        """One spelling per value (tuples of str paths, a float ratio, a bundled init as its directory), so that
        saved configs and the run keys made from them match however the config was given."""
        if isinstance(self.data, (str, Path)):
            object.__setattr__(self, "data", (str(self.data),))
        if isinstance(self.states, (str, Path)):
            object.__setattr__(self, "states", (str(self.states),))
        object.__setattr__(self, "data", tuple(str(d) for d in self.data))
        object.__setattr__(self, "states", tuple(str(d) for d in self.states))
        if isinstance(self.bounds_from, (str, Path)):
            object.__setattr__(self, "bounds_from", (str(self.bounds_from),))
        object.__setattr__(self, "bounds_from", tuple(str(d) for d in self.bounds_from))
        object.__setattr__(self, "out", str(self.out))
        # 0 and 0.0 are one ratio: keep one spelling so saved configs (and the experiment runs keyed by them) match.
        object.__setattr__(self, "ratio", float(self.ratio))
        if self.init is not None:
            # As its directory: the run key (rosa:model/bundled/...) and resume check of a run started from the path.
            object.__setattr__(self, "init", expand_bundled(str(self.init)))

    def _checks(self) -> list[tuple[str, bool, str]]:
        """``(field, holds, what was expected)`` for every model, in the order they are reported."""
        checks = [
            ("epochs", self.epochs >= 1, "an integer >= 1"),
            ("max_steps", self.max_steps >= 0, "an integer >= 0"),
            ("batch_size", self.batch_size >= 1, "an integer >= 1"),
            ("grad_accum", self.grad_accum >= 1, "an integer >= 1"),
            ("ratio", 0.0 <= self.ratio <= 1.0, "a number in [0, 1] (states per action, 0.25 = 1:4)"),
            ("warmup_ratio", 0.0 <= self.warmup_ratio < 1.0, "a number in [0, 1)"),
            (
                "vision_lr_scale",
                self.vision_lr_scale > 0,
                "a number > 0 (freeze the tower with freeze_vision)",
            ),
            ("val_fraction", 0.0 <= self.val_fraction < 1.0, "a number in [0, 1)"),
            ("max_grad_norm", self.max_grad_norm >= 0, "a number >= 0 (0 disables clipping)"),
            ("save_every_steps", self.save_every_steps >= 1, "an integer >= 1"),
            ("log_every_steps", self.log_every_steps >= 1, "an integer >= 1"),
            ("model", self.model in ("rosa", "imagebc"), "'rosa' or 'imagebc'"),
            ("bounds", self.bounds in ("actions", "all"), "'actions' or 'all'"),
            (
                "bounds_from",
                not self.bounds_from or self.bounds == "actions",
                "empty unless bounds is 'actions' (it names the datasets whose actions fix the range)",
            ),
            (
                "bounds_margin",
                len(self.bounds_margin) == 2 and all(m >= 0 for m in self.bounds_margin),
                "two numbers >= 0 (metres, radians)",
            ),
            (
                "shuffle_state_labels",
                not self.shuffle_state_labels or self.ratio > 0,
                "False unless states are mixed in (ratio > 0)",
            ),
            (
                "mixed_precision",
                self.mixed_precision in ("auto", "no", "bf16", "fp16"),
                "auto, no, bf16 or fp16",
            ),
        ]
        trackers = [t.strip() for t in str(self.report_to).split(",")]
        checks.append(
            (
                "report_to",
                all(t in REPORT_TO_CHOICES for t in trackers)
                and ("none" not in trackers or len(trackers) == 1),
                f"'none' or a comma-separated subset of {list(REPORT_TO_CHOICES[1:])}",
            )
        )
        if self.lr is not None:
            checks.append(("lr", self.lr > 0, "a number > 0"))
        checks.append(("bin_sigma", self.bin_sigma >= 0, "a number >= 0 (bins; 0 = one-hot targets)"))
        checks.append(("token_noise", self.token_noise >= 0, "a number >= 0 (bins; 0 = off)"))
        checks.append(("tcp_heatmap_weight", self.tcp_heatmap_weight >= 0, "a number >= 0 (0 = off)"))
        checks.append(
            ("vision_dropout", 0.0 <= self.vision_dropout < 1.0, "a probability in [0, 1) (0 = off)")
        )
        checks.append(("load_in", self.load_in in LOAD_IN_CHOICES, f"one of {list(LOAD_IN_CHOICES)}"))
        checks.append(
            (
                "load_in",
                self.load_in == "full" or self.lora,
                "'full' unless lora is set (a quantised base is frozen: only LoRA adapters train on it)",
            )
        )
        return checks

    def _imagebc_checks(self) -> list[tuple[str, bool, str]]:
        """The fields model 'imagebc' leaves no room for."""
        return [
            ("load_in", self.load_in == "full", "'full' for model 'imagebc'"),
            (
                "gradient_checkpointing",
                not self.gradient_checkpointing,
                "False for model 'imagebc' (its CNN has no transformers layers)",
            ),
            ("vision_lr_scale", self.vision_lr_scale == 1.0, "1.0 for model 'imagebc'"),
            ("extra", "freeze_vision" not in self.extra, "no freeze_vision for model 'imagebc'"),
            ("bin_sigma", not self.bin_sigma, "0 for model 'imagebc' (it emits no tokens)"),
            ("token_noise", not self.token_noise, "0 for model 'imagebc' (it reads no tokens)"),
            ("vision_dropout", not self.vision_dropout, "0 for model 'imagebc' (no projector)"),
        ]

    @property
    def trackers(self) -> tuple[str, ...]:
        """The trackers to log to: ``report_to``'s, plus tensorboard when the older ``tensorboard`` flag is set."""
        names = [t.strip() for t in self.report_to.split(",") if t.strip() not in ("", "none")]
        if self.tensorboard and "tensorboard" not in names:
            names.append("tensorboard")
        return tuple(names)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["adam_betas"] = list(self.adam_betas)
        d["bounds_margin"] = list(self.bounds_margin)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"TrainConfig: unknown keys {unknown}; expected a subset of {sorted(names)}")
        d = dict(d)
        for k in ("data", "states", "adam_betas", "bounds_margin", "bounds_from"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        with open(path) as f:
            d = json.load(f)
        return cls.from_dict(d.get("config", d))


@dataclass(frozen=True)
class TrainRecipe:
    """A named set of training defaults: ``overrides`` maps :class:`TrainConfig` fields to the values that replace
    its defaults. Whatever is given explicitly (a keyword here, a flag of ``rosa train --recipe``) wins."""

    name: str
    about: str  # a few words, for help texts (the values are listed from overrides)
    overrides: Mapping[str, Any]

    def __post_init__(self) -> None:
        names = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(self.overrides) - names)
        if unknown:
            raise ValueError(f"TrainRecipe {self.name!r}: unknown TrainConfig fields {unknown}")
        object.__setattr__(self, "overrides", MappingProxyType(dict(self.overrides)))

    def describe(self) -> str:
        """``name: about, field value, ...`` for help texts."""
        values = ", ".join(
            f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in self.overrides.items()
        )
        return f"{self.name}: {self.about}" + (f", {values}" if values else "")

    def default(self, name: str) -> Any:
        """The recipe's value of TrainConfig field ``name`` (TrainConfig's own default where it sets none)."""
        if name in self.overrides:
            return self.overrides[name]
        f = next(f for f in dataclasses.fields(TrainConfig) if f.name == name)
        return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]

    def config(self, **fields: Any) -> TrainConfig:
        """A TrainConfig with this recipe's values for every field not in ``fields``."""
        return TrainConfig(**{**self.overrides, **fields})


PAPER_RECIPE = TrainRecipe("paper", "the paper's recipe (Sec. 3.3), TrainConfig's defaults", {})

DEMO_RECIPE = TrainRecipe(
    "demo",
    "the arms of `rosa demo` (which start from --init pretrained)",
    {
        # Enough to converge at the demo's 150 demos/task without memorising (docs/research/2026-12-20-demo-default.md).
        "epochs": 12,
        # Soft bin targets with noise on the teacher-forced pose tokens: both arms succeed more often with them than
        # with the paper's one-hot CE (the same note).
        "bin_sigma": 16.0,
        "token_noise": 8.0,
    },
)

RECIPES: Mapping[str, TrainRecipe] = MappingProxyType({r.name: r for r in (PAPER_RECIPE, DEMO_RECIPE)})
"""The training recipes by name: ``rosa train --recipe`` and ``rosa demo`` (which trains with ``demo``) read them
here, so the two cannot drift apart."""


def train_recipe(name: str) -> TrainRecipe:
    """The recipe called ``name``; a clear error listing the others."""
    if name not in RECIPES:
        raise ValueError(f"recipe {name!r}: expected one of {', '.join(RECIPES)}")
    return RECIPES[name]
