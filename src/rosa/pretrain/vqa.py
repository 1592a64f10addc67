"""The VQA set: render task scenes (the arm at home, posed anywhere safe, or near an object) and ask about
them from privileged simulator state; stored like the data stage's datasets under the format name ``rosa-vqa``.

A *where* answer (``where is the X in the image?``) takes one of two forms (``PretrainConfig.where_answer``):

* ``"tokens"`` (the default): ``<act_u><act_v>``, the projected centre quantised to 256 bins over the image
  width and height -- the action tokens, which thus reach fine-tuning with image positions attached;
* ``"text"``: ``"37 52"``, two integers 0-99 in per cent of the image width (from the left) and height (from the
  top), floored, so ``37`` covers [37 %, 38 %) -- digits as a web VLM writes a point; the action tokens appear in
  no answer and mean nothing before fine-tuning.

:func:`format_where` writes either form, :func:`parse_where` reads either back (None where neither parses).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import re
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import datasets
import numpy as np

from rosa.atomic import atomic_dir, atomic_write_json, to_jsonable
from rosa.core import EVAL_SEED_START
from rosa.data.collection import derive_seed
from rosa.data.states import (
    StateCollectionConfig,
    moved_objects,
    next_state_sample,
    reset_scene,
    teleport,
)
from rosa.data.workspace import SafetyChecker
from rosa.pretrain.config import VQA_TASKS, WHERE_ANSWERS
from rosa.progress import progress_bar
from rosa.provenance import provenance
from rosa.sim import make_env
from rosa.sim.tasks import load_all
from rosa.sim.tasks.base import top_down

VQA_FORMAT = "rosa-vqa"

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


TOKEN_BINS = 256  # bins of a "tokens" where answer over the image width and height (the action tokens')
TEXT_BINS = 100  # of a "text" one: per cent
_TOKEN_WHERE = re.compile(r"<act_(\d+)>")
_TEXT_WHERE = re.compile(r"^\s*(\d{1,2})\s+(\d{1,2})\s*$")
# Every number a text answer may hold, in the first place and after a space, for the tiny tokenizer's corpus: each
# becomes a whole token even where no scene put an object at that per cent (the answers alone leave gaps).
WHERE_TEXT_CORPUS = tuple(f"{i} {i}" for i in range(TEXT_BINS))


def format_where(uv: np.ndarray, image_size: int, form: str = "tokens") -> str:
    """The answer to a where question whose thing projects to pixel ``uv``, in ``form`` (see the module doc)."""
    if form not in WHERE_ANSWERS:
        raise ValueError(f"where answer form: expected one of {', '.join(WHERE_ANSWERS)}, got {form!r}")
    bins = TEXT_BINS if form == "text" else TOKEN_BINS
    u, v = _bin(uv[0], image_size, bins), _bin(uv[1], image_size, bins)
    return f"{u} {v}" if form == "text" else f"<act_{u}><act_{v}>"


def where_form(answer: str) -> str | None:
    """``"tokens"`` or ``"text"``: the form of a where answer, or None where it is neither."""
    bins = _TOKEN_WHERE.findall(answer)
    if len(bins) == 2 and all(int(b) < TOKEN_BINS for b in bins):
        return "tokens"
    return "text" if _TEXT_WHERE.match(answer) else None


def parse_where(answer: str) -> tuple[float, float] | None:
    """A where answer in either form as ``(u, v)``, fractions of the image width and height at its bin's centre,
    or None where it parses as neither (a VLM's free answer may be anything)."""
    form = where_form(answer)
    if form == "tokens":
        u, v = (int(b) for b in _TOKEN_WHERE.findall(answer))
        return (u + 0.5) / TOKEN_BINS, (v + 0.5) / TOKEN_BINS
    if form == "text":
        m = _TEXT_WHERE.match(answer)
        assert m is not None  # where_form matched it
        return (int(m.group(1)) + 0.5) / TEXT_BINS, (int(m.group(2)) + 0.5) / TEXT_BINS
    return None


def where_question(name: str) -> str:
    """The one spelling of the localisation question (parsed back by :func:`rosa.pretrain.dataset.where_rows`)."""
    return f"where is the {name} in the image?"


GRIPPER = "gripper"  # the name the "where" question uses for the robot's fingertips


NEAR_HEIGHT = (-0.01, 0.16)  # m of the TCP above a body's origin for near-object poses: grasp to lift height
NEAR_JITTER = 0.015  # m (std) of the TCP's horizontal offset from the body


def _pose_arm(env, seed: int, near: bool = False) -> np.ndarray | None:
    """Move the arm to a random safe pose in view, as the robot-state collector does, or with ``near`` to a
    pose above a random scene object; return the TCP's image position (u, v), or None where no safe pose was
    found. The scene is reset to ``seed`` if the arm pushed something."""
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
    task: str,
    seed: int,
    image_size: int,
    pose_arm: bool = False,
    near: bool = False,
    variant: str | None = None,
    where_answer: str = "tokens",
) -> list[dict[str, Any]]:
    """Render one scene and ask about it: a list of {image, question, answer, task, scene, kind}. With
    ``pose_arm`` the arm stands at a random safe pose (with ``near`` above a scene object) and one more
    question asks where the gripper is. ``variant``: one of the task's held-out variants instead of its
    training variations. ``where_answer``: the where answers' form, ``"tokens"`` or ``"text"``."""
    if where_answer not in WHERE_ANSWERS:  # before the scene renders
        raise ValueError(f"where_answer: expected one of {', '.join(WHERE_ANSWERS)}, got {where_answer!r}")

    if variant is None:
        env = make_env(task, image_size=image_size)
    else:
        env = make_env(task, image_size=image_size, split="unseen", variant=variant)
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
    scene = f"{task}/seed{seed}" + (f"/{variant}" if variant else "")
    scene += "/arm-near" if pose_arm and near else "/arm" if pose_arm else ""
    qa: list[tuple[str, str, str]] = []
    names = sorted(o["name"] for o in objs)
    qa.append(("objects", "what objects are on the table?", " and ".join(f"the {n}" for n in names)))
    for o in objs:
        qa.append(("colour", f"what colour is the {o['name']}?", o["colour"]))
        qa.append(("where", where_question(o["name"]), format_where(o["uv"], image_size, where_answer)))
    if len(objs) >= 2:
        a, b = (objs[i] for i in rng.choice(len(objs), size=2, replace=False))
        side = "left" if a["uv"][0] < b["uv"][0] else "right"
        qa.append(("side", f"is the {a['name']} left or right of the {b['name']}?", side))
    if gripper_uv is not None:
        qa.append(("where", where_question(GRIPPER), format_where(gripper_uv, image_size, where_answer)))
    return [
        {"image": image, "question": q, "answer": ans, "kind": k, "task": task, "scene": scene}
        for k, q, ans in qa
    ]


def _arm_posed(seed: int, index: int, fraction: float) -> bool:
    return fraction > 0 and zlib.crc32(f"rosa-pretrain-arm/{seed}/{index}".encode()) / 2**32 < fraction


def _arm_near(seed: int, index: int, fraction: float) -> bool:
    return fraction > 0 and zlib.crc32(f"rosa-pretrain-arm-near/{seed}/{index}".encode()) / 2**32 < fraction


def scene_variant(task: str, seed: int, index: int, fraction: float) -> str | None:
    """The held-out variant scene ``index`` shows (None: a training variation): a ``fraction`` of the scenes of
    every task that has held-out variants, each variant equally often."""
    variants = load_all()[task].unseen_variants
    # blake2b, not crc32: crc32 is linear, and over consecutive indices its values are far from uniform.
    digest = hashlib.blake2b(f"rosa-pretrain-unseen/{seed}/{index}".encode(), digest_size=8).digest()
    h = int.from_bytes(digest, "big") / 2**64
    if not variants or fraction <= 0 or h >= fraction:
        return None
    return variants[min(int(h / fraction * len(variants)), len(variants) - 1)]


def _unit(args: tuple[int, int, int, float, tuple[str, ...], float, float, str]) -> list[dict[str, Any]]:
    seed, index, image_size, arm_fraction, tasks, near_fraction, unseen_fraction, where_answer = args
    task = tasks[index % len(tasks)]
    posed = _arm_posed(seed, index, arm_fraction)
    return scene_questions(
        task,
        _scene_seed(seed, index),
        image_size,
        posed,
        posed and _arm_near(seed, index, near_fraction),
        scene_variant(task, seed, index, unseen_fraction),
        where_answer,
    )


def generate_vqa(out_dir: str | Path, plan: dict[str, Any], workers: int = 1, progress: bool = True) -> Path:
    """Write the VQA set of ``plan`` to ``out_dir`` (reused if it exists with the same plan)."""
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
            plan.get("unseen_fraction", 0.0),
            plan.get("where_answer", "tokens"),
        )
        for i in range(plan["scenes"])
    ]
    rows: list[dict[str, Any]] = []
    bar = progress_bar(total=len(jobs), desc="vqa scenes", unit="scene", disable=not progress)
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            # imap keeps the order: output independent of workers
            for r in pool.imap(_unit, jobs, chunksize=4):
                rows.extend(r)
                bar.update(1)
            pool.close()  # workers exit by themselves (rosa.evaluate.workers.run_pending says why)
            pool.join()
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
