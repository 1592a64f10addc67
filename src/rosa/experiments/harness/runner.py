"""Cached, resumable experiment stages: data -> (pretrain) -> train -> evaluate.

Every stage is keyed by a hash of the config that determines its content, and lives under one
workspace directory (``outputs/`` or ``results/<experiment>/work``). Re-running an experiment reuses
every dataset, checkpoint and evaluation that already exists for the same config and seed; a stage
killed half-way resumes through the stage's own resume mechanism (sharded collection, trainer
resume state, the evaluation record).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from rosa.atomic import held_lock
from rosa.core import check_train_seed

# Seeds of the training side. Data of different kinds never shares seeds, so a state scene never
# replays an expert demo's layout; all stay below EVAL_SEED_START (checked).
DEMO_SEED_BASE = 0
STATE_SEED_BASE = 100_000_000
PROBE_SEED_BASE = 200_000_000
PRETRAIN_SEED_BASE = 300_000_000


def config_hash(obj: Any) -> str:
    blob = json.dumps(obj if isinstance(obj, dict) else asdict(obj), sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


@dataclass(frozen=True)
class DemoSpec:
    tasks: tuple[str, ...]
    demos_per_task: int
    seed: int = 0
    image_size: int = 96
    fold_gripper: bool = True  # rosa.data.episodes: gripper-only keyframes folded into the move before them
    augment_every: int = 0  # rosa.data.episodes: demo augmentation (0 = keyframes only)
    augment_span: float = 1.0


@dataclass(frozen=True)
class StateSpec:
    scenes: str  # "relevant" | "irrelevant"
    num_scenes: int
    samples_per_scene: int
    tasks: tuple[str, ...] = ()  # for relevant scenes: whose layouts
    seed: int = 0
    image_size: int = 96
    # The demos whose keyframes fix the feasible workspace states are drawn in (StateCollectionConfig.workspace_from:
    # each task's keyframe box and angle arcs plus FEASIBLE_MARGIN); None: the wide WorkspaceConfig defaults.
    workspace_from: DemoSpec | None = None


@dataclass(frozen=True)
class ArmSpec:
    """One trained policy: its data, model and optimisation budget."""

    name: str
    demos: DemoSpec
    states: StateSpec | None = None
    ratio: float = 0.0
    model: str = "rosa"  # "rosa" (VLA) | "imagebc"
    preset: str = "xs"
    init: str = "pretrained"  # "pretrained" (the tiny VLM of `rosa pretrain`) | "random" | a checkpoint path
    epochs: int = 6
    max_steps: int = 0  # > 0: compute-matched budgets
    seed: int = 0
    lr: float | None = None
    batch_size: int = 16
    # Trained, as the paper fine-tunes every layer (Sec. 3.3): only then can states shape what the tower sees.
    # True (a VLA from a checkpoint keeps its tower frozen) is an ablation. Random-init arms always train it.
    freeze_vision: bool = False
    shuffle_state_labels: bool = False  # TrainConfig.shuffle_state_labels (the shuffled-label control)
    bounds: str = "actions"  # TrainConfig.bounds: "all" is the earlier per-arm fit (kept for recorded runs)
    # TrainConfig.bounds_from: demo sets whose actions fix the bins (every seed's draw, so all seeds share them).
    bounds_from: tuple[DemoSpec, ...] = ()
    bin_sigma: float = 0.0  # TrainConfig.bin_sigma (soft pose-token targets; 0 = the paper's one-hot CE)
    token_noise: float = 0.0  # TrainConfig.token_noise (noise on the teacher-forced pose tokens; 0 = off)
    vision_dropout: float = 0.0  # TrainConfig.vision_dropout (dropout on the projected image tokens; 0 = off)
    # TrainConfig.val_fraction. One-shot arms hold out nothing: of one demo per task, validation would take a whole
    # task's only demo.
    val_fraction: float = 0.1


@dataclass(frozen=True)
class EvalSpec:
    tasks: tuple[str, ...]
    episodes: int = 25
    repeats: int = 3
    max_steps: int = 25
    split: str = "train"
    workers: int = 2


@dataclass(frozen=True)
class PretrainSpec:
    preset: str = "xs"  # the preset fixes the image size
    # None: PretrainConfig's default -- the bundled VLM's recipe lives there only, so the default spec reuses it.
    scenes: int | None = None
    epochs: int | None = None
    seed: int = 0
    tower_steps: int | None = None  # phase 1 (rosa.pretrain); the tiny test scales use a few
    tasks: tuple[str, ...] | None = None  # PretrainConfig.tasks (None: its default)
    unseen_fraction: float | None = None  # PretrainConfig.unseen_fraction (None: its default)
    arm_fraction: float | None = (
        None  # PretrainConfig.arm_fraction (None: its default; 0: the arm always at home)
    )
    where_answer: str | None = (
        None  # PretrainConfig.where_answer (None: its default; "text": digits, no action tokens)
    )


def prune_epoch_checkpoints(run: Path) -> None:
    """Delete a finished run's ``checkpoint-epoch-*`` dirs; ``final/`` (the policy) is what later stages use."""

    if not (run / "final").exists():
        return
    for ckpt in run.glob("checkpoint-epoch-*"):
        shutil.rmtree(ckpt)


def _collecting(out: Path) -> contextlib.AbstractContextManager[None]:
    """The lock of one dataset's collection, beside it: two collectors of one set (studies run as one process per
    ``--runs`` share a workspace) once raced, and one failed reading a unit the other was finalizing."""
    return held_lock(out.with_name(f".{out.name}.lock"))


class Workspace:
    """A directory of cached stage outputs, shared by the demo and every experiment."""

    def __init__(
        self, root: str | Path, workers: int = 2, progress: bool = True, prune_checkpoints: bool = False
    ) -> None:
        """``prune_checkpoints``: a finished run keeps only ``final/`` (its epoch checkpoints are deleted)."""
        self.root = Path(root)
        self.workers = workers
        self.progress = progress
        self.prune_checkpoints = prune_checkpoints
        self.root.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ data
    # ``make=False``: only the directory a stage would fill, with no work done; run keys need no more.
    def demos(self, spec: DemoSpec, make: bool = True) -> Path:
        from rosa.data.episodes import DemoCollectionConfig, collect_demos

        seed = check_train_seed(DEMO_SEED_BASE + spec.seed, "demo seed")
        cfg = DemoCollectionConfig(
            tasks=spec.tasks,
            episodes_per_task=spec.demos_per_task,
            seed=seed,
            image_size=spec.image_size,
            fold_gripper=spec.fold_gripper,
            augment_every=spec.augment_every,
            augment_span=spec.augment_span,
            workers=self.workers,
        )
        # Keyed by the collector's full plan, so a changed collection default never reuses stale data.
        out = self.root / "data" / f"demos-{config_hash(cfg.plan())}"
        if make and not (out / "meta.json").exists():
            with _collecting(out):  # another process may be collecting the same set: wait, then reuse it
                if not (out / "meta.json").exists():
                    collect_demos(replace(cfg, out=str(out)), progress=self.progress)
        return out

    def states(self, spec: StateSpec, make: bool = True) -> Path:
        from rosa.data.states import StateCollectionConfig, collect_states

        seed = check_train_seed(STATE_SEED_BASE + spec.seed, "state seed")
        cfg = StateCollectionConfig(
            scenes=spec.scenes,
            num_scenes=spec.num_scenes,
            samples_per_scene=spec.samples_per_scene,
            tasks=(spec.tasks or None) if spec.scenes == "relevant" else None,
            seed=seed,
            image_size=spec.image_size,
            workers=self.workers,
            workspace_from=str(self.demos(spec.workspace_from, make)) if spec.workspace_from else "",
        )
        plan = cfg.plan()
        if cfg.workspace_from:  # the demos are content-keyed: their name, not where the workspace lives
            plan["workspace_from"] = self._portable(cfg.workspace_from)
        out = self.root / "data" / f"states-{config_hash(plan)}"
        if make and not (out / "meta.json").exists():
            with _collecting(out):
                if not (out / "meta.json").exists():
                    collect_states(replace(cfg, out=str(out)), progress=self.progress)
        return out

    # ------------------------------------------------------------------ pretrain
    def pretrain_config(self, spec: PretrainSpec) -> Any:
        """The PretrainConfig a spec asks for (``out`` left empty); unset spec fields keep its defaults."""
        from rosa.pretrain import PretrainConfig

        given = {
            "scenes": spec.scenes,
            "epochs": spec.epochs,
            "tower_steps": spec.tower_steps,
            "tasks": spec.tasks,
            "unseen_fraction": spec.unseen_fraction,
            "arm_fraction": spec.arm_fraction,
            "where_answer": spec.where_answer,
        }
        return PretrainConfig(
            out="",
            preset=spec.preset,
            seed=check_train_seed(PRETRAIN_SEED_BASE + spec.seed),
            workers=self.workers,
            progress=self.progress,
            **{k: v for k, v in given.items() if v is not None},
        )

    def pretrained(self, spec: PretrainSpec, make: bool = True) -> Path:
        from rosa.pretrain import bundled_checkpoint, recipe_of
        from rosa.train.pretrain import pretrain

        cfg = self.pretrain_config(spec)
        # Keyed by the whole recipe (every PretrainConfig field but where/how it runs), so a changed
        # default in the pretraining stage never reuses a stale checkpoint.
        recipe = recipe_of(cfg)
        out = self.root / "pretrain" / f"{spec.preset}-{config_hash(recipe)}"
        if (out / "final").exists():
            return out / "final"
        bundled = bundled_checkpoint(recipe)
        if (
            bundled is not None
        ):  # shipped with the package, made by this very recipe: ~30 min of pretraining saved
            return bundled
        if make:
            pretrain(replace(cfg, out=str(out)))
        return out / "final"

    # ------------------------------------------------------------------ train
    def train_config(self, arm: ArmSpec, pretrain: PretrainSpec | None, make: bool = True) -> Any:
        """The arm's ``TrainConfig`` with an empty ``out`` (:meth:`train` names the run). With ``make=False`` its
        data and init paths are named without collecting or pretraining anything."""
        from rosa.train import TrainConfig

        demos = self.demos(arm.demos, make)
        states = (self.states(arm.states, make),) if arm.states is not None and arm.ratio > 0 else ()
        init: str | None
        if arm.init == "pretrained" and arm.model == "rosa":
            init = str(self.pretrained(pretrain or PretrainSpec(preset=arm.preset), make))
        elif arm.init in ("random", "pretrained"):
            init = None
        else:
            init = arm.init
        return TrainConfig(
            data=(str(demos),),
            out="",
            states=tuple(str(s) for s in states),
            ratio=arm.ratio,
            preset="imagebc" if arm.model == "imagebc" else arm.preset,
            model=arm.model,
            init=init,
            epochs=arm.epochs,
            max_steps=arm.max_steps,
            lr=arm.lr,
            batch_size=arm.batch_size,
            seed=arm.seed,
            progress=self.progress,
            bin_sigma=arm.bin_sigma,
            token_noise=arm.token_noise,
            vision_dropout=arm.vision_dropout,
            shuffle_state_labels=arm.shuffle_state_labels,
            bounds=arm.bounds,
            bounds_from=tuple(str(self.demos(d, make)) for d in arm.bounds_from),
            val_fraction=arm.val_fraction,
            extra={"freeze_vision": True}
            if arm.freeze_vision and init is not None and arm.model == "rosa"
            else {},
        )

    def run_dir(self, arm: ArmSpec, pretrain: PretrainSpec | None = None) -> Path:
        """Keyed by the full TrainConfig (data and init dirs are themselves content-keyed).

        Paths enter the key relative to the workspace (or to the installed package, for the bundled
        VLM), so the same study gets the same run names from any checkout or results location; that is
        what lets ``data-scale --rungs`` merge rungs measured on another machine. Naming a run collects,
        pretrains and trains nothing.
        """
        cfg = asdict(self.train_config(arm, pretrain, make=False))
        for k in ("out", "progress", "report_to"):  # where it logs is not what it learns
            cfg.pop(k)
        cfg["data"] = [self._portable(x) for x in cfg["data"]]
        cfg["states"] = [self._portable(x) for x in cfg["states"]]
        if cfg["bounds_from"]:
            cfg["bounds_from"] = [self._portable(x) for x in cfg["bounds_from"]]
        else:  # absent, as before the field existed: recorded runs keep their names
            del cfg["bounds_from"]
        cfg["init"] = self._init_key(cfg["init"]) if cfg["init"] else cfg["init"]
        for added in (
            "bin_sigma",
            "token_noise",
            "vision_dropout",
            "shuffle_state_labels",
            "tcp_heatmap_weight",
            "gradient_checkpointing",
        ):  # off, as before these fields existed: recorded runs keep their names
            if not cfg[added]:
                del cfg[added]
        if cfg["load_in"] == "full":  # likewise: the weights as the preset loads them
            del cfg["load_in"]
        if cfg["bounds"] == "all":  # the tokenizer range every run had before the field existed
            del cfg["bounds"], cfg["bounds_margin"]
        return self.root / "runs" / f"{arm.name}-{config_hash(cfg)}"

    def _init_key(self, init: str) -> str:
        """``init`` as a run key: portable, and for the bundled VLM also the recipe that made it -- a new bundled
        VLM replaces the old one at the same path, and run records measured from the old one must not be taken
        for the new one's."""
        key = self._portable(init)
        recipe = Path(init).parent / "recipe.json"
        if key.startswith("rosa:") and recipe.is_file():
            key += "@" + config_hash(json.loads(recipe.read_text())["recipe"])
        return key

    def _portable(self, path: str) -> str:
        import rosa

        p = Path(path).resolve()
        for base, tag in ((self.root.resolve(), "workspace"), (Path(rosa.__file__).resolve().parent, "rosa")):
            if p.is_relative_to(base):
                return f"{tag}:{p.relative_to(base).as_posix()}"
        return path

    def train(self, arm: ArmSpec, pretrain: PretrainSpec | None = None) -> Path:
        from rosa.train import train

        run = self.run_dir(arm, pretrain)
        if not (run / "final").exists():
            # Not written at all when pruned (the run's key keeps the default: whether they are kept is not what
            # it learns); the prune below clears those of runs trained before.
            cfg = replace(self.train_config(arm, pretrain), out=str(run))
            train(replace(cfg, save_epoch_checkpoints=False) if self.prune_checkpoints else cfg)
        if self.prune_checkpoints:
            prune_epoch_checkpoints(run)
        return run

    # ------------------------------------------------------------------ evaluate
    @staticmethod
    def eval_name(spec: EvalSpec) -> str:
        """An evaluation's key: its protocol, not how many processes run it."""
        return f"eval-{config_hash(replace(spec, workers=0))}"

    def evaluate(self, arm: ArmSpec, spec: EvalSpec, pretrain: PretrainSpec | None = None) -> dict:
        from rosa.evaluate import EvalConfig, evaluate

        run = self.train(arm, pretrain)
        out = run / self.eval_name(spec)
        if (out / "eval.json").exists():
            return json.loads((out / "eval.json").read_text())
        cfg = EvalConfig(
            policy=str(run),
            tasks=spec.tasks,
            out=str(out),
            episodes=spec.episodes,
            repeats=spec.repeats,
            max_steps=spec.max_steps,
            split=spec.split,
            workers=spec.workers or self.workers,
        )
        return evaluate(cfg, progress=self.progress)
