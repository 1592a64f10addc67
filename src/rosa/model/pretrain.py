"""Vision-language pretraining of a tiny preset on simulator VQA: a stand-in for the web-scale VQA pretraining
behind the paper's VLM (Sec. 3.3 fine-tunes an *already pretrained* LLaVA; our tiny presets start from nothing).

    rosa pretrain --out P [--preset xs --scenes 600 --epochs 4 --seed 0]
    rosa train --data DEMOS --init P --out RUN        # fine-tune from it

It runs in two phases. **Phase 1** (``tower_steps`` > 0) trains the vision tower alone by direct regression:
tower + a small head predicts the named object's image position ``(u, v)`` from the ``where`` questions -- a
stand-in for the paper's pretrained CLIP encoder. The head (:class:`TowerRegressor`)
lets the object's name attend over the tower's tokens and answers with the attended keypoints' own ``(x, y)``,
so keypoints must land on objects (measurements: docs/research/2026-12-15-tiny-vlm-pretraining.md). Why a phase 1 at all:
trained end to end with next-token cross-entropy, the tiny LM memorises answer sequences long before the weak
gradient that reaches a random-init tower teaches it to localise, so the VLA ignores the image. **Phase 2**
copies that tower into the LLaVA and trains the whole model on all the VQA with CE. Its learning rate decides
whether the LM learns to read positions off the tokens at all (the VLM's own decoded ``where`` answers are
scored in ``where_error.json``).

The data holds **no robot state and no actions**: every sample is a rendered task scene with a question about
the scene and its answer, generated from privileged simulator state. The arm stands at home, or, in an
``arm_fraction`` share of the scenes, at a random safe pose drawn as the robot-state collector draws them
(:mod:`rosa.data.states`) or, in an ``arm_near_fraction`` share of those, with the fingertips just above a scene
object, and those scenes also ask where the gripper is in the image:

* ``what objects are on the table?`` -> ``the banana and the plate`` (names in alphabetical order);
* ``what colour is the {object}?`` -> a colour word (nearest named colour of the object's mean RGBA);
* ``where is the {object} in the image?`` -> two bin tokens ``<act_u><act_v>``: the object's projected
  centre (``env.project``) quantised to 256 bins over the image width and height -- the same tokens the
  actions use, so the model starts fine-tuning with spatial meanings attached to them;
* ``is the {a} left or right of the {b}?`` -> ``left`` / ``right`` (in the image);
* ``where is the gripper in the image?`` -> the fingertips' projected centre, as for the objects (posed-arm
  scenes only): 2-D grounding of a visible thing, as a web VLM has, never the pose in the robot's frame.

Scenes come from ``PretrainConfig.tasks`` in turn (by default the fruit-and-container tasks pick_place and
two_in_container; ``EVERY_TASK`` for all of the benchmark's), each scene's seed derived from ``(seed, index)``.
The objects asked about are the free bodies and the fixed or mocap bodies the task says a policy must see
(``Task.object_bodies``: slide_block's coloured targets, open_drawer's drawers), named by ``Task.object_word``.
The dataset -- and, on CPU, the checkpoint -- is reproducible from the seed. The VQA
answers are free text, which the sample schema (``rosa.data.schema``: a 7-float target) cannot hold, so the
set is stored in the same on-disk layout as the data stage's datasets (``P/data/data`` = ``datasets``
Arrow, ``P/data/meta.json`` with counts, config and provenance, written atomically) under its own format
name ``rosa-vqa``. Training goes through the rosa trainer (:func:`rosa.train.train`), so the checkpoint
``P/final`` is an ordinary, self-contained VLA checkpoint (its bounds are placeholders; fine-tuning replaces
them with the run's).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from rosa.core import EVAL_SEED_START, Bounds
from rosa.io import atomic_dir, atomic_write_json, provenance, to_jsonable
from rosa.train.data import SampleTable, TrainingData, _mix_seed, split_episodes

VQA_FORMAT = "rosa-vqa"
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
DATA_DIR = "data"
PLACEHOLDER_BOUNDS = Bounds(low=(0.0,) * 6 + (0.0,), high=(1.0,) * 6 + (1.0,), source="pretrain placeholder")

_COLOURS = {
    "red": (0.85, 0.1, 0.1),
    "green": (0.1, 0.7, 0.2),
    "blue": (0.15, 0.3, 0.85),
    "yellow": (0.95, 0.85, 0.15),
    "orange": (0.95, 0.55, 0.1),
    "purple": (0.55, 0.2, 0.7),
    "white": (0.92, 0.92, 0.92),
    "grey": (0.5, 0.5, 0.5),
    "brown": (0.5, 0.3, 0.15),
    "black": (0.08, 0.08, 0.08),
    "pink": (0.95, 0.55, 0.7),
}


@dataclass(frozen=True)
class PretrainConfig:
    out: str
    preset: str = "xs"
    scenes: int = 1000
    # Phase 2 at 3e-4 for 8 epochs: only then does the LM read positions off the tower's tokens
    # (docs/research/2026-12-15-tiny-vlm-pretraining.md).
    epochs: int = 8
    max_steps: int = 0
    lr: float = 3e-4
    batch_size: int = 32
    seed: int = 0
    workers: int = 1  # scene rendering processes (the data does not depend on it)
    val_fraction: float = 0.05
    progress: bool = True
    tower_steps: int = 1500  # phase 1: optimizer steps of direct (u, v) regression of the tower (0: skip it)
    tower_lr: float = 1e-3
    tower_batch_size: int = 32
    # Scenes with the arm posed at a random safe pose (the robot-state collector's workspace and safety checks)
    # and the question "where is the gripper in the image?": a web VLM grounds any visible object, a robot
    # gripper included, in 2-D; without it the tower had no features for the arm
    # (docs/research/2026-12-15-paper-tables-default-scale.md). Still no robot state: no pose in the robot's frame, no
    # gripper opening.
    arm_fraction: float = 0.5
    # Of the posed scenes, this share poses the fingertips near a scene object (0-16 cm above it, pointing down,
    # open or closed) instead of anywhere in the workspace: the poses a task's expert passes through around an
    # object, where VLAs fine-tuned from a VLM without them confused the pre-grasp with the grasp
    # (docs/research/2026-12-18-near-object-vlm.md). Still 2-D grounding of the gripper only.
    arm_near_fraction: float = 0.5
    tasks: tuple[str, ...] = VQA_TASKS  # the simulator tasks whose scenes are captioned

    def __post_init__(self) -> None:
        from rosa.sim.tasks import load_all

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
        return plan


# --------------------------------------------------------------------------- data generation


def _scene_seed(seed: int, index: int) -> int:
    # Below EVAL_SEED_START, like every training-side seed: no pretraining scene is an evaluation layout.
    return zlib.crc32(f"rosa-pretrain/{seed}/{index}".encode()) % EVAL_SEED_START


def _colour_name(rgb: np.ndarray) -> str:
    names = list(_COLOURS)
    d = [float(np.sum((np.asarray(_COLOURS[n]) - rgb) ** 2)) for n in names]
    return names[int(np.argmin(d))]


def _body_colour(env, body: str) -> str:
    m = env.sim.model
    root = env.sim.body_id(body)
    ids = {root}
    for b in range(m.nbody):  # bodies are numbered parents-first
        if m.body_parentid[b] in ids:
            ids.add(b)
    rgba = [m.geom_rgba[g] for g in range(m.ngeom) if m.geom_bodyid[g] in ids and m.geom_rgba[g, 3] > 0]
    return _colour_name(np.mean(rgba, axis=0)[:3]) if rgba else "grey"


def _bin(p: float, size: int, bins: int = 256) -> int:
    return int(np.clip(np.floor(p / size * bins), 0, bins - 1))


def where_question(name: str) -> str:
    """The one spelling of the localisation question (parsed back by ``_WHERE``)."""
    return f"where is the {name} in the image?"


GRIPPER = "gripper"  # the name the "where" question uses for the robot's fingertips


NEAR_HEIGHT = (-0.01, 0.16)  # m of the TCP above a body's origin for near-object poses: grasp to lift height
NEAR_JITTER = 0.015  # m (std) of the TCP's horizontal offset from the body


def _pose_arm(env, seed: int, near: bool = False) -> np.ndarray | None:
    """Move the arm to a random safe pose in view, as the robot-state collector does, or with ``near`` to a
    pose above a random scene object; return the TCP's image position (u, v), or None where no safe pose was
    found. The scene is reset to ``seed`` if the arm pushed something."""
    from collections import Counter

    from rosa.data.episodes import derive_seed
    from rosa.data.states import SafetyChecker, StateCollectionConfig, next_state_sample, reset_scene

    cfg = StateCollectionConfig()
    reset_scene(env, seed)
    if near:
        return _pose_arm_near(env, seed, cfg)
    checker = SafetyChecker(env, cfg.clearance, cfg.path_step, cfg.visible_margin)
    checker.sync()
    rng = np.random.default_rng(derive_seed(seed, "pretrain-arm"))
    sample, _ = next_state_sample(env, checker, rng, cfg, Counter(), seed)
    if sample is None:
        return None
    return env.project(np.asarray(sample.target[:3], dtype=np.float64)[None])[0]


def _pose_arm_near(env, seed: int, cfg) -> np.ndarray | None:
    """Fingertips pointing down 0-16 cm above a random free or task body, open or closed. The checks are the
    state collector's, but with no clearance at the goal: open fingers may straddle an item, as at a grasp;
    a pose that touches or pushes anything is redrawn."""
    from rosa.data.episodes import derive_seed
    from rosa.data.states import SafetyChecker, moved_objects, reset_scene, teleport
    from rosa.sim.tasks.base import top_down

    checker = SafetyChecker(env, 0.0, cfg.path_step, cfg.visible_margin)
    checker.sync()
    rng = np.random.default_rng(derive_seed(seed, "pretrain-arm-near"))
    bodies = list(dict.fromkeys([*env.object_poses(), *env.task.object_bodies()]))
    for _ in range(cfg.max_tries):
        p = np.asarray(env.sim.body_pos(bodies[rng.integers(len(bodies))]), dtype=np.float64)
        xy = p[:2] + rng.normal(0.0, NEAR_JITTER, 2)
        target = top_down(
            [xy[0], xy[1], p[2] + rng.uniform(*NEAR_HEIGHT)],
            rng.uniform(-np.pi / 2, np.pi / 2),
            float(rng.random() < 0.5),
        )
        if checker.check(target) is not None:
            continue
        before = env.object_poses()
        teleport(env, checker.last_solution, bool(target[6] >= 0.5), cfg.settle)
        if moved_objects(before, env.object_poses()):
            reset_scene(env, seed)
            checker.sync()
            continue
        return env.project(np.asarray(env.robot_state().pose[:3], dtype=np.float64)[None])[0]
    return None


def scene_questions(
    task: str, seed: int, image_size: int, pose_arm: bool = False, near: bool = False
) -> list[dict[str, Any]]:
    """Render one scene and ask about it: a list of {image, question, answer, task, scene, kind}. With
    ``pose_arm`` the arm stands at a random safe pose (with ``near`` above a scene object) and one more
    question asks where the gripper is."""
    from rosa.sim import make_env

    env = make_env(task, image_size=image_size)
    try:
        gripper_uv = None
        if pose_arm:
            gripper_uv = _pose_arm(env, seed, near)  # resets the scene itself
            image = np.asarray(env.render(), dtype=np.uint8)
        else:
            obs, _ = env.reset(seed=seed)
            image = np.asarray(obs["image"], dtype=np.uint8)
        rng = np.random.default_rng(seed)
        objs = []
        # The free bodies first, in the model's order (the fruit scenes' questions, as the earlier VLMs had
        # them), then the fixed or mocap ones a policy must see (targets, drawers, buttons).
        free = list(env.object_poses())
        bodies = free + [b for b in env.task.object_bodies() if b not in free]
        for body in bodies:
            uv = env.project(np.asarray(env.sim.body_pos(body), dtype=np.float64)[None])[0]
            if not (0 <= uv[0] < image_size and 0 <= uv[1] < image_size):
                continue
            objs.append({"name": env.task.object_word(body), "uv": uv, "colour": _body_colour(env, body)})
    finally:
        env.close()
    scene = f"{task}/seed{seed}" + ("/arm-near" if pose_arm and near else "/arm" if pose_arm else "")
    qa: list[tuple[str, str, str]] = []
    names = sorted(o["name"] for o in objs)
    qa.append(("objects", "what objects are on the table?", " and ".join(f"the {n}" for n in names)))
    for o in objs:
        qa.append(("colour", f"what colour is the {o['name']}?", o["colour"]))
        u, v = _bin(o["uv"][0], image_size), _bin(o["uv"][1], image_size)
        qa.append(("where", where_question(o["name"]), f"<act_{u}><act_{v}>"))
    if len(objs) >= 2:
        a, b = (objs[i] for i in rng.choice(len(objs), size=2, replace=False))
        side = "left" if a["uv"][0] < b["uv"][0] else "right"
        qa.append(("side", f"is the {a['name']} left or right of the {b['name']}?", side))
    if gripper_uv is not None:
        u, v = _bin(gripper_uv[0], image_size), _bin(gripper_uv[1], image_size)
        qa.append(("where", where_question(GRIPPER), f"<act_{u}><act_{v}>"))
    return [
        {"image": image, "question": q, "answer": ans, "kind": k, "task": task, "scene": scene}
        for k, q, ans in qa
    ]


def _arm_posed(seed: int, index: int, fraction: float) -> bool:
    return fraction > 0 and zlib.crc32(f"rosa-pretrain-arm/{seed}/{index}".encode()) / 2**32 < fraction


def _arm_near(seed: int, index: int, fraction: float) -> bool:
    return fraction > 0 and zlib.crc32(f"rosa-pretrain-arm-near/{seed}/{index}".encode()) / 2**32 < fraction


def _unit(args: tuple[int, int, int, float, tuple[str, ...], float]) -> list[dict[str, Any]]:
    seed, index, image_size, arm_fraction, tasks, near_fraction = args
    task = tasks[index % len(tasks)]
    posed = _arm_posed(seed, index, arm_fraction)
    return scene_questions(
        task, _scene_seed(seed, index), image_size, posed, posed and _arm_near(seed, index, near_fraction)
    )


def generate_vqa(out_dir: str | Path, plan: dict[str, Any], workers: int = 1, progress: bool = True) -> Path:
    """Write the VQA set of ``plan`` to ``out_dir`` (reused if it exists with the same plan)."""
    import datasets
    from tqdm.auto import tqdm

    out = Path(out_dir)
    meta_path = out / "meta.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if meta.get("format") == VQA_FORMAT and meta.get("config") == to_jsonable(plan):
            return out
        raise ValueError(f"{out}: holds a VQA set made with another config; choose another --out")
    tasks = tuple(plan.get("tasks", VQA_TASKS))
    jobs = [
        (
            plan["seed"],
            i,
            plan["image_size"],
            plan.get("arm_fraction", 0.0),
            tasks,
            plan.get("arm_near_fraction", 0.0),
        )
        for i in range(plan["scenes"])
    ]
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="vqa scenes", unit="scene", disable=not progress)
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for r in pool.imap(
                _unit, jobs, chunksize=4
            ):  # imap keeps the order: output independent of workers
                rows.extend(r)
                bar.update(1)
    else:
        for j in jobs:
            rows.extend(_unit(j))
            bar.update(1)
    bar.close()
    features = datasets.Features(
        {
            "image": datasets.Image(),
            "question": datasets.Value("string"),
            "answer": datasets.Value("string"),
            "kind": datasets.Value("string"),
            "task": datasets.Value("string"),
            "scene": datasets.Value("string"),
        }
    )
    ds = datasets.Dataset.from_dict({k: [r[k] for r in rows] for k in features}, features=features)
    kinds: dict[str, int] = {}
    for r in rows:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    meta = {
        "format": VQA_FORMAT,
        "config": to_jsonable(plan),
        "counts": {"num_samples": len(rows), "scenes": plan["scenes"], "by_question": kinds},
        "provenance": provenance(),
    }
    with atomic_dir(out) as tmp:
        ds.save_to_disk(str(tmp / "data"))
        atomic_write_json(tmp / "meta.json", meta)
    return out


# --------------------------------------------------------------------------- training on it


class VQACollator:
    """VQA rows -> LLaVA batches with the VLA processor's prompt and images; the answer is supervised."""

    def __init__(self, processor) -> None:
        self.processor = processor

    def __call__(self, rows: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
        p = self.processor
        seqs, labels = [], []
        for r in rows:
            prompt = p.prompt_ids(r["instruction"])
            ans = list(p.tokenizer(r["answer"], add_special_tokens=False)["input_ids"]) + [p.ids.eos]
            seqs.append(prompt + ans)
            labels.append([-100] * len(prompt) + ans)
        n = max(len(s) for s in seqs)
        ids = torch.full((len(seqs), n), p.ids.pad, dtype=torch.long)
        mask = torch.zeros((len(seqs), n), dtype=torch.long)
        lab = torch.full((len(seqs), n), -100, dtype=torch.long)
        for i, (s, lb) in enumerate(zip(seqs, labels, strict=True)):  # left-padded like the VLA processor
            ids[i, n - len(s) :] = torch.tensor(s)
            mask[i, n - len(s) :] = 1
            lab[i, n - len(s) :] = torch.tensor(lb)
        return {
            "input_ids": ids,
            "attention_mask": mask,
            "position_ids": (mask.cumsum(1) - 1).clamp_(min=0),
            "labels": lab,
            "pixel_values": p.preprocess_images([r["image"] for r in rows]),
        }


@dataclass
class VQATable(SampleTable):
    """A :class:`rosa.train.data.SampleTable` whose rows also carry the answer."""

    answers: list[str] = field(default_factory=list)

    def rows(self, idx) -> list[dict[str, Any]]:
        rows = super().rows(idx)
        for r, i in zip(rows, idx, strict=True):
            r["answer"] = self.answers[int(i)]
        return rows


@dataclass
class VQAData(TrainingData):
    """The VQA set as the trainer's data: one validation set, of kind ``vqa``; no states, no ratio."""

    def val_sets(self) -> list[tuple[str, np.ndarray]]:
        return [("vqa", self.val_actions)]

    def describe(self) -> str:
        return f"{len(self.train_actions)} VQA samples, validating on {len(self.val_actions)}"

    def counts(self, epoch: int = 0) -> dict[str, Any]:
        return {"train_vqa": len(self.train_actions), "val_vqa": len(self.val_actions)}


def load_vqa(data_dir: str | Path, seed: int, val_fraction: float) -> VQAData:
    """Decode a VQA set and split it by scene (seeded), for :func:`rosa.train.train`."""
    import datasets

    data_dir = Path(data_dir)
    meta = json.loads((data_dir / "meta.json").read_text())
    if meta.get("format") != VQA_FORMAT:
        raise ValueError(
            f"{data_dir}: not a rosa VQA set (format {meta.get('format')!r}, expected {VQA_FORMAT!r})"
        )
    ds = datasets.load_from_disk(str(data_dir / "data"))
    cols = ds.remove_columns(["image"])[:]
    images = [np.asarray(r["image"].convert("RGB")) for r in ds.select_columns(["image"])]
    n = len(ds)
    table = VQATable(
        images=torch.from_numpy(np.stack(images)),
        instructions=list(cols["question"]),
        targets=np.zeros((n, 7), dtype=np.float32),
        is_state=np.zeros(n, dtype=bool),
        episode_keys=[(0, "vqa", s, "", 0) for s in cols["scene"]],
        sources=[str(data_dir)],
        answers=list(cols["answer"]),
    )
    rng = np.random.default_rng(_mix_seed(seed, 0x5B17))
    train_idx, val_idx, _, _ = split_episodes(table.episode_keys, np.arange(n), val_fraction, rng)
    empty = np.zeros(0, dtype=np.int64)
    return VQAData(
        table=table,
        train_actions=train_idx,
        train_states_pool=empty,
        val_actions=val_idx,
        val_states=empty,
        on_the_fly=False,
        ratio=None,
        redraw_states=False,
        seed=seed,
        bounds=PLACEHOLDER_BOUNDS,
        provenance={"data": [{"dir": str(data_dir.resolve()), "meta": meta}], "states": []},
    )


# --------------------------------------------------------------------------- phase 1: the tower alone

TOWER_METRICS = "tower_pretrain.json"
_WHERE = re.compile(r"^where is the (.+) in the image\?$")
_BINS = re.compile(r"<act_(\d+)>")


def where_rows(data: VQAData, idx: np.ndarray) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The ``where`` questions among rows ``idx``: (row indices, object names, (n, 2) uv in [-1, 1])."""
    keep, names, uv = [], [], []
    for i in idx.tolist():
        m = _WHERE.match(data.table.instructions[i])
        if m is None:
            continue
        bins = [int(b) for b in _BINS.findall(data.table.answers[i])]
        if len(bins) != 2:
            raise ValueError(
                f"VQA row {i}: a 'where' answer must hold two bin tokens, got {data.table.answers[i]!r}"
            )
        keep.append(i)
        names.append(m.group(1))
        uv.append([(b + 0.5) / 256 * 2 - 1 for b in bins])  # bin centre, same 256 bins as the answers
    return np.asarray(keep, dtype=np.int64), names, np.asarray(uv, dtype=np.float32).reshape(-1, 2)


class TowerRegressor(nn.Module):
    """Phase-1 model: the VLA's vision tower + a head reading the named object's (u, v) off its tokens.

    The object's name is a query that attends over the K output tokens, and the answer is the attention-weighted
    mean of the keypoints' own ``(x, y)``. To answer, some keypoint must sit on the object and its token must say
    which object it is -- the object-centric tokens a causal LM can read with one attention head (instruction
    word -> token -> its coordinates). The earlier head, an MLP on the flattened tokens, localised to ~6 px and
    spread positions over many tokens, which the LM then failed to decode
    (docs/research/2026-12-15-tiny-vlm-pretraining.md).
    """

    def __init__(self, tower: nn.Module, names: list[str]) -> None:
        super().__init__()
        self.tower = tower
        self.names = {n: i for i, n in enumerate(sorted(set(names)))}
        d = tower.config.hidden_size
        self.name_embed = nn.Embedding(len(self.names), d)
        self.key = nn.Linear(d, d)

    def forward(self, pixel_values: torch.Tensor, names: list[str]) -> torch.Tensor:
        ids = torch.tensor([self.names[n] for n in names], device=pixel_values.device)
        xy, pooled = self.tower.keypoints(pixel_values)
        _, tokens = self.tower.embed_keypoints(xy, pooled)
        q = self.name_embed(ids)  # (B, D)
        att = torch.softmax((self.key(tokens) @ q.unsqueeze(-1)).squeeze(-1) / q.shape[-1] ** 0.5, dim=-1)
        return (att.unsqueeze(-1) * xy).sum(1)  # (B, 2) in [-1, 1], like the targets


def pretrain_tower(
    tower: nn.Module,
    processor,
    data: VQAData,
    steps: int,
    lr: float,
    batch_size: int,
    seed: int,
    progress: bool = True,
) -> dict[str, Any]:
    """Phase 1: train ``tower`` in place to regress the named object's image position; returns metrics
    (held-out mean/median pixel error, on the validation scenes, before and after)."""
    from tqdm.auto import tqdm

    tr, tr_names, tr_uv = where_rows(data, data.train_actions)
    va, va_names, va_uv = where_rows(data, data.val_actions)
    if len(tr) == 0:
        raise ValueError("pretrain: phase 1 needs 'where' questions in the VQA training split; found none")
    net = TowerRegressor(tower, tr_names + va_names)
    size = float(processor.image.size)
    images = data.table.images
    dev = next(tower.parameters()).device

    def pixel_error() -> tuple[float, float] | None:
        if len(va) == 0:
            return None
        net.eval()
        preds = []
        with torch.no_grad():
            for s in range(0, len(va), 64):
                pix = processor.preprocess_images(images[torch.from_numpy(va[s : s + 64])]).to(dev)
                preds.append(net(pix, va_names[s : s + 64]).float().cpu().numpy())
        # [-1, 1] -> pixels
        e = np.linalg.norm((np.concatenate(preds) - va_uv) * size / 2, axis=1)
        return float(e.mean()), float(np.median(e))

    before = pixel_error()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=0.0)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps))
    )
    rng = np.random.default_rng(_mix_seed(seed, 0x70E1))
    order: list[int] = []
    target = torch.from_numpy(tr_uv)
    losses = []
    net.train()
    for _ in tqdm(range(steps), desc="tower pretrain", unit="step", disable=not progress):
        if len(order) < batch_size:
            order += rng.permutation(len(tr)).tolist()
        b, order = order[:batch_size], order[batch_size:]
        pix = processor.preprocess_images(images[torch.from_numpy(tr[b])]).to(dev)
        loss = torch.nn.functional.mse_loss(net(pix, [tr_names[i] for i in b]).float(), target[b].to(dev))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        net.train()
    after = pixel_error()
    return {
        "steps": steps,
        "train_where": len(tr),
        "val_where": len(va),
        "first_loss": losses[0] if losses else None,
        "last_loss": float(np.mean(losses[-10:])) if losses else None,
        "val_pixel_error_before": before,  # (mean, median) pixels at the tower's input size
        "val_pixel_error_after": after,
    }


class _VQAAdapter:
    """Builds the tiny VLA with a tokenizer that knows the VQA words (after phase 1 has trained its tower);
    validates by answer-token accuracy."""

    arch = "llava"

    def __init__(self, questions: list[str], answers: list[str], pcfg: PretrainConfig | None = None) -> None:
        self.corpus = sorted(set(questions) | {a for a in answers if "<act_" not in a})
        self.pcfg = pcfg
        self.tower_metrics: dict[str, Any] | None = None
        self.tower_state: dict[str, torch.Tensor] | None = None  # phase-1 tower weights, for checks

    def build(self, cfg, data):
        from rosa.model import build_vla, get_preset

        mcfg = get_preset(cfg.preset)
        if mcfg.arch != "llava" or mcfg.pretrained:
            raise ValueError(f"pretrain: expected a tiny VLA preset (xs, s, xs-clip), got {cfg.preset!r}")
        model, processor = build_vla(mcfg, PLACEHOLDER_BOUNDS, self.corpus)
        p = self.pcfg
        if p is not None and p.tower_steps > 0:
            tower = model.model.vision_tower  # trained in place: phase 2 starts from exactly these weights
            self.tower_metrics = pretrain_tower(
                tower, processor, data, p.tower_steps, p.tower_lr, p.tower_batch_size, p.seed, p.progress
            )
            self.tower_state = {k: v.detach().clone() for k, v in tower.state_dict().items()}
            atomic_write_json(
                Path(p.out) / TOWER_METRICS, {"metrics": self.tower_metrics, "provenance": provenance()}
            )
        info = {"preset": cfg.preset, "init": None, "pretrained_hub_weights": False}
        if self.tower_metrics is not None:
            info["tower_pretrain"] = self.tower_metrics
        info["parameters"] = int(sum(p.numel() for p in model.parameters()))
        info["trainable_parameters"] = info["parameters"]
        return model, VQACollator(processor), info

    def save(self, model, collator, path, extra, state_dict=None) -> None:
        from rosa.model import save_model

        save_model(model, collator.processor, path, extra=extra)

    def loss_fn(self, collator, bin_sigma: float, token_noise: float = 0.0):
        # The VQA answers (words, and *where* bins) keep one-hot CE and clean inputs: the bundled VLM's recipe was
        # measured so.
        return lambda model, batch: model(**batch).loss

    def accumulate(self, acc, collator, outputs, batch, targets, keep, **_) -> None:
        import torch.nn.functional as F

        lg, lb = outputs.logits.float()[:, :-1], batch["labels"][:, 1:]
        sup = lb != -100
        ce = F.cross_entropy(lg.transpose(1, 2), lb.clamp(min=0), reduction="none") * sup
        per_sample = (ce.sum(1) / sup.sum(1).clamp(min=1)).cpu().numpy()
        correct = ((lg.argmax(-1) == lb) & sup).sum(1).cpu().numpy()
        exact = (((lg.argmax(-1) == lb) | ~sup).all(1)).cpu().numpy()
        acc.loss_sum += float(per_sample[keep].sum())
        acc.loss_batches += len(keep)
        acc.tok_correct += int(correct[keep].sum())
        acc.tok_total += int(sup.sum(1).cpu().numpy()[keep].sum())
        acc.exact_correct += int(exact[keep].sum())
        acc.n += len(keep)


WHERE_METRICS = "where_error.json"


def where_pixel_error(checkpoint: str | Path, data: VQAData, rows: np.ndarray, batch_size: int = 64) -> dict:
    """How far the VLM's own decoded answers to ``where is the X in the image?`` are from the truth, in pixels
    of its input image (mean, median, n): the end-to-end check that the LM reads positions off the tokens."""
    from rosa.policy import load_policy

    idx, names, uv = where_rows(data, rows)
    if len(idx) == 0:
        return {"n": 0, "mean_px": None, "median_px": None}
    pol = load_policy(checkpoint)
    questions = [where_question(n) for n in names]
    images = data.table.images[torch.from_numpy(idx)].numpy()
    bins = np.concatenate(
        [
            pol.predict_bins(list(images[i : i + batch_size]), questions[i : i + batch_size])
            for i in range(0, len(idx), batch_size)
        ]
    )
    pred = (bins[:, :2] + 0.5) / 256 * 2 - 1  # the first two answer tokens are <act_u><act_v>
    e = np.linalg.norm(pred - uv, axis=1) * pol.processor.image.size / 2
    return {"n": int(len(e)), "mean_px": float(e.mean()), "median_px": float(np.median(e))}


def where_errors(checkpoint: str | Path, data: VQAData) -> dict[str, dict]:
    """:func:`where_pixel_error` on the validation scenes: all ``where`` questions, and the gripper's apart from
    the objects' where the set asks about the gripper (the arm moves, so it is the harder one to point at)."""
    idx, names, _ = where_rows(data, data.val_actions)
    out = {"val": where_pixel_error(checkpoint, data, idx)}
    gripper = np.array([n == GRIPPER for n in names], dtype=bool)
    if gripper.any():
        out["val_objects"] = where_pixel_error(checkpoint, data, idx[~gripper])
        out["val_gripper"] = where_pixel_error(checkpoint, data, idx[gripper])
    return out


BUNDLED_DIR = Path(__file__).parent / "bundled"
"""Pretrained tiny VLMs shipped in the package: ``bundled/<preset>/`` holds a ``rosa pretrain`` checkpoint
(``final/``) beside ``recipe.json`` (the PretrainConfig fields that fix its content) and the run's
``tower_pretrain.json`` and ``metrics.jsonl``. Regenerate one with the command in its ``recipe.json``."""

RECIPE_EXCLUDE = ("out", "workers", "progress")  # where and how a run executes, not what it produces


def recipe_of(cfg: PretrainConfig) -> dict[str, Any]:
    """The fields of ``cfg`` that determine the checkpoint (the key a cached or bundled VLM must match)."""
    recipe = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in RECIPE_EXCLUDE}
    if not recipe["arm_near_fraction"] or not recipe["arm_fraction"]:  # likewise; no posed scenes: no effect
        del recipe["arm_near_fraction"]
    if not recipe["arm_fraction"]:  # recipes from before the field keep their key
        del recipe["arm_fraction"]
    if tuple(recipe["tasks"]) == VQA_TASKS:  # recipes from before the field keep their key
        del recipe["tasks"]
    else:
        recipe["tasks"] = list(recipe["tasks"])  # as recipe.json holds it
    return recipe


def bundled_checkpoint(recipe: dict[str, Any]) -> Path | None:
    """The bundled checkpoint made by exactly ``recipe``, or None (a changed recipe never reuses a stale one)."""
    d = BUNDLED_DIR / str(recipe.get("preset", ""))
    f = d / "recipe.json"
    if not f.is_file() or not (d / "final" / "model.safetensors").is_file():
        return None
    return d / "final" if json.loads(f.read_text()).get("recipe") == recipe else None


def pretrain(cfg: PretrainConfig) -> Path:
    """Generate (or reuse) the VQA set under ``cfg.out/data`` and train ``cfg.out`` on it; returns the
    checkpoint directory ``cfg.out/final``."""
    from rosa.model import get_preset
    from rosa.train import TrainConfig, train

    mcfg = get_preset(cfg.preset)
    out = Path(cfg.out)
    data_dir = generate_vqa(out / DATA_DIR, cfg.data_plan(mcfg.image_size), cfg.workers, cfg.progress)
    data = load_vqa(data_dir, cfg.seed, cfg.val_fraction)
    adapter = _VQAAdapter(data.table.instructions, data.table.answers, cfg)
    tcfg = TrainConfig(
        data=(str(data_dir),),
        out=str(out),
        preset=cfg.preset,
        epochs=cfg.epochs,
        max_steps=cfg.max_steps,
        lr=cfg.lr,
        bin_sigma=0.0,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        val_fraction=cfg.val_fraction,
        save_epoch_checkpoints=False,
        progress=cfg.progress,
    )
    atomic_write_json(
        out / "pretrain_config.json", {"config": dataclasses.asdict(cfg), "provenance": provenance()}
    )
    train(
        tcfg,
        data=data,
        adapter=adapter,
        foreign_ok=(DATA_DIR, "pretrain_config.json", TOWER_METRICS, WHERE_METRICS),
    )
    atomic_write_json(
        out / WHERE_METRICS, {"metrics": where_errors(out / "final", data), "provenance": provenance()}
    )
    return out / "final"
