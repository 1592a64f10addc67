"""Expert demonstrations -> action samples: run the scripted experts, record dense trajectories, cut keyframes.

An :class:`Episode` is one expert run recorded per control step (TCP pose + commanded gripper, joint
velocities; images at every step or only where needed). Its keyframes (paper Alg. 1, :mod:`rosa.data.keyframes`)
turn it into samples: the image at keyframe ``k_j``, the task instruction, and as target the 7-DoF pose of the
next keyframe ``k_{j+1}`` (``kind="action"``). With ``augment_every = m > 0`` every m-th frame between two
keyframes is an extra sample with the same target (PerAct's "demo augmentation"). ``augment_span = f < 1``
keeps only those in the first fraction ``f`` of each move's frames: a frame just before a keyframe, paired with
that keyframe, shows the arm already (nearly) there and so teaches "stay where you are" (measured with ``f = 1``,
``m = 40``: docs/research/2026-12-17-fold-gripper-and-augmentation.md), which is how closed-loop episodes stall.
Frames early in a move are the arm slightly past the last keyframe: what a policy sees when it arrives off target.

Algorithm 1's keyframes are cleaned up first (each step on by default, see :mod:`rosa.data.keyframes`):
``merge_duplicates`` merges keyframes at the same pose, ``settle_gripper`` moves the one after a gripper change to
where the fingers have moved, ``fold_gripper`` folds a gripper-only keyframe into the move before it.

Collection (:func:`collect_demos`) is one unit per (task, episode slot). A slot tries seeds derived from
(base seed, task, slot, attempt) until the expert succeeds (at most ``max_attempts``); failed attempts are
dropped and counted. The result does not depend on the number of worker processes, and a killed collection
resumes where it stopped (:mod:`rosa.data.store`). (mujoco, the simulator and the store load inside the
functions that need them: ``rosa --help`` imports :class:`DemoCollectionConfig` and must stay light.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from rosa.core import GRIPPER_DIM, Sample
from rosa.data.collection import check_out_and_size, collection_plan, derive_seed, process_env
from rosa.data.keyframes import (
    DEFAULT_EPS,
    PERACT_DELTA,
    extract_keyframes,
    extract_keyframes_peract,
    fold_gripper_keyframes,
    merge_duplicate_keyframes,
    settle_gripper_keyframes,
)

KEYFRAME_METHODS = ("alg1", "peract")


@dataclass
class Episode:
    """One recorded expert episode: ``T`` frames, frame 0 = the state right after reset."""

    task: str
    variation: str
    instruction: str
    index: int
    seed: int
    poses: np.ndarray  # float32 (T, 7): TCP pose read back + commanded gripper, per control step
    joint_velocities: np.ndarray  # float32 (T, 7)
    images: dict[int, np.ndarray] = field(default_factory=dict)  # frame -> uint8 (H, W, 3)
    success: bool = False

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=np.float32).reshape(-1, 7)
        self.joint_velocities = np.asarray(self.joint_velocities, dtype=np.float32)
        if len(self.joint_velocities) != len(self.poses):
            raise ValueError(
                f"Episode: {len(self.poses)} poses but {len(self.joint_velocities)} joint velocity rows"
            )

    def __len__(self) -> int:
        return len(self.poses)


def episode_keyframes(
    ep: Episode, method: str = "alg1", eps: float = DEFAULT_EPS, delta: float = PERACT_DELTA
) -> list[int]:
    """Keyframes of an episode by Algorithm 1 (positions + gripper) or PerAct (joint velocities + gripper)."""
    if method == "alg1":
        return extract_keyframes(ep.poses[:, :3], ep.poses[:, GRIPPER_DIM], eps=eps)
    if method == "peract":
        return extract_keyframes_peract(ep.joint_velocities, ep.poses[:, GRIPPER_DIM], delta=delta)
    raise ValueError(f"keyframe method: expected one of {KEYFRAME_METHODS}, got {method!r}")


def sample_frames(
    keyframes: list[int], augment_every: int = 0, augment_span: float = 1.0
) -> list[tuple[int, int]]:
    """(observation frame, target keyframe) pairs: each keyframe but the last, plus augmentation frames: every
    ``augment_every``-th frame of a move ``a -> b`` that lies within its first ``augment_span`` (``i - a <=
    augment_span * (b - a)``, and always before ``b``)."""
    if augment_every < 0:
        raise ValueError(f"augment_every must be >= 0, got {augment_every}")
    if not 0.0 < augment_span <= 1.0:
        raise ValueError(f"augment_span must be in (0, 1] (a fraction of each move), got {augment_span}")
    pairs = []
    for a, b in zip(keyframes[:-1], keyframes[1:], strict=True):
        pairs.append((a, b))
        if augment_every:
            last = a + augment_span * (b - a)
            pairs.extend((i, b) for i in range(a + augment_every, b, augment_every) if i <= last)
    return pairs


def samples_from_episode(
    ep: Episode, keyframes: list[int], augment_every: int = 0, augment_span: float = 1.0
) -> list[Sample]:
    """Action samples of an episode (see the module docstring); needs ``ep.images`` at every observation frame."""
    out = []
    for obs, tgt in sample_frames(keyframes, augment_every, augment_span):
        if obs not in ep.images:
            raise KeyError(f"episode {ep.index} of {ep.task!r}: no image recorded at frame {obs}")
        out.append(
            Sample(
                image=ep.images[obs],
                instruction=ep.instruction,
                target=ep.poses[tgt],
                kind="action",
                task=ep.task,
                variation=ep.variation,
                episode=ep.index,
                step=obs,
                scene=f"{ep.task}/seed{ep.seed}",
            )
        )
    return out


# --------------------------------------------------------------------------- collection
@dataclass(frozen=True)
class DemoCollectionConfig:
    """Everything that determines a demo dataset (``workers`` and ``out`` do not change its content)."""

    tasks: tuple[str, ...]
    """Comma-separated task names."""
    episodes_per_task: int = field(default=10, metadata={"range": (1, 1_000_000)})
    """Successful episodes kept per task."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """Base seed; every episode's seed derives from it."""
    out: str = field(default="", metadata={"path": True})
    """Dataset directory (resumable: rerun the same command)."""
    image_size: int = field(default=128, metadata={"range": (96, 336)})
    """Square image size in px."""
    dense_images: bool = False  # render every control step (slow) instead of only the sample frames
    """Render every control step, or keyframes only."""
    augment_every: int = field(default=0, metadata={"range": (0, 10_000)})
    """Also use every k-th frame between keyframes (0 = off)."""
    # augmentation frames only from this first fraction of each move (see above)
    augment_span: float = field(default=1.0, metadata={"range": (1e-06, 1.0)})
    """Augmentation frames only from this first fraction of each move (1 = anywhere)."""
    keyframe_method: str = "alg1"
    eps: float = DEFAULT_EPS
    merge_duplicates: bool = True
    settle_gripper: bool = True
    fold_gripper: bool = True
    """Fold gripper-only keyframes into the move before them (one action: move, then open/close)."""
    max_attempts: int = 5  # seeds tried per episode slot before giving up on it
    variation: str | None = None  # None: the task's variations at random per episode
    split: str = "train"
    workers: int = field(default=1, metadata={"range": (1, 256)})
    """Parallel worker processes (output does not depend on it)."""

    def plan(self) -> dict[str, Any]:
        from rosa.sim.tasks.base import EXPERT_VERSION

        # A changed expert records other demos: the plan (a cached set's key, a collection's resume check) says so.
        # Version 1 (the experts before the field existed) stays out, so its recorded sets and runs keep their names.
        plan = collection_plan(self, "demos")
        return plan if EXPERT_VERSION == 1 else {**plan, "expert_version": EXPERT_VERSION}


@dataclass(frozen=True)
class DemoUnit:
    index: int
    task: str
    slot: int


def _check_demo_config(cfg: DemoCollectionConfig) -> None:
    from rosa.sim import list_tasks, metaworld

    known = list_tasks("benchmark")
    if not cfg.tasks:
        raise ValueError("collect demos: no tasks given")
    unknown = [t for t in cfg.tasks if t not in known]
    if unknown:
        raise KeyError(
            f"collect demos: unknown task(s) {unknown}; known tasks: {sorted(known)}{metaworld.left_out(unknown)}"
        )
    if len(set(cfg.tasks)) != len(cfg.tasks):
        raise ValueError(f"collect demos: tasks repeated in {list(cfg.tasks)}")
    if cfg.variation is not None:
        bad = [t for t in cfg.tasks if cfg.variation not in known[t]]
        if bad:
            raise KeyError(f"collect demos: variation {cfg.variation!r} does not exist for {bad}")
    if cfg.episodes_per_task < 1:
        raise ValueError(f"collect demos: episodes_per_task must be >= 1, got {cfg.episodes_per_task}")
    if cfg.keyframe_method not in KEYFRAME_METHODS:
        raise ValueError(
            f"collect demos: keyframe_method must be one of {KEYFRAME_METHODS}, got {cfg.keyframe_method!r}"
        )
    if cfg.max_attempts < 1 or cfg.augment_every < 0 or cfg.eps <= 0:
        raise ValueError("collect demos: max_attempts >= 1, augment_every >= 0 and eps > 0 required")
    if not 0.0 < cfg.augment_span <= 1.0:
        raise ValueError(
            f"collect demos: augment_span must be in (0, 1] (a fraction of each move), got {cfg.augment_span}"
        )
    if cfg.workers < 1:
        raise ValueError(f"collect demos: workers must be >= 1, got {cfg.workers}")
    if not cfg.out:
        raise ValueError("collect demos: no output directory (out) given")
    check_out_and_size(cfg.out, cfg.image_size, "collect demos")


def _recording_env_class():
    from rosa.sim import RosaEnv

    class RecordingEnv(RosaEnv):
        """Adds the full ``qpos`` to every dense frame, so any frame can be rendered after the episode."""

        def current_frame(self, image: bool | None = None) -> dict:
            f = super().current_frame(image)
            f["sim_qpos"] = self.sim.data.qpos.copy()
            return f

    return RecordingEnv


def cached_env(task: str, image_size: int, split: str, dense_images: bool, variation: str | None = None):
    """One recording env per (task, size, split, ...) per process: building a world costs far more than a reset."""
    from rosa.sim import metaworld

    def build() -> Any:
        # A Meta-World env's frames carry sim_qpos already.
        env_class = metaworld.MetaWorldEnv if task in metaworld.ml10_tasks() else _recording_env_class()
        return env_class(
            task,
            variation=variation,
            image_size=image_size,
            split=split,
            record_dense=True,
            dense_images=dense_images,
        )

    return process_env(("recording", task, image_size, split, dense_images, variation), build)


def render_qpos(env, qpos: np.ndarray) -> np.ndarray:
    """Render the scene at a recorded ``qpos``. Only between an episode's end and the next reset: it moves the
    env's own state there. (The image is one physics substep, 2 ms, ahead of the frame's recorded pose -- the
    pose is read from kinematics computed before the substep's integration -- a sub-millimetre difference
    at the keyframes, where the arm is at rest.)"""
    import mujoco

    env.sim.data.qpos[:] = qpos
    mujoco.mj_forward(env.sim.model, env.sim.data)
    return env.render()


def keyframe_plan(env: Any, expert: Any) -> list[np.ndarray]:
    """A dense expert's rollout (``expert.rollout(env)``, e.g. Meta-World's scripted policies) cut into keyframes as
    ``rosa collect demos`` cuts it, then ``env`` reset to the episode's seed (the same layout): the poses a
    keyframe oracle replays, and what results/metaworld/replay.md measures."""
    start = env.current_frame(image=False)
    frames, _ = expert.rollout(env)
    poses = np.stack([start["pose"], *(f["pose"] for f in frames)])
    keys = extract_keyframes(poses[:, :3], poses[:, GRIPPER_DIM])
    keys = fold_gripper_keyframes(
        poses, settle_gripper_keyframes(poses, merge_duplicate_keyframes(poses, keys))
    )
    env.reset(seed=env.episode_seed)
    return [poses[k] for k in keys[1:]]


def run_expert_episode(cfg: DemoCollectionConfig, task: str, index: int, seed: int) -> tuple[Episode, list]:
    """Run the task's scripted expert once with ``seed``, recorded per control step.

    Returns the episode (images: frame 0, plus every frame with ``dense_images``) and the per-frame ``qpos``
    needed to render other frames afterwards with :func:`render_qpos`.
    """
    env = cached_env(task, cfg.image_size, cfg.split, cfg.dense_images, cfg.variation)
    obs, reset_info = env.reset(seed=seed)
    first = env.current_frame(image=False)
    poses = [np.asarray(obs["state"], dtype=np.float32)]
    qd = [np.asarray(first["qvel"], dtype=np.float32)]
    qpos = [first["sim_qpos"]]
    images: dict[int, np.ndarray] = {0: obs["image"]}
    expert = env.expert()
    success = False

    def keep(trajectory: list[dict]) -> None:
        for fr in trajectory:
            poses.append(np.asarray(fr["pose"], dtype=np.float32))
            qd.append(np.asarray(fr["qvel"], dtype=np.float32))
            qpos.append(fr["sim_qpos"])
            if "image" in fr:
                images[len(poses) - 1] = fr["image"]

    if getattr(
        expert, "dense", False
    ):  # Meta-World's scripted policies act every control step, not per keyframe
        trajectory, success = expert.rollout(env)
        keep(trajectory)
    else:
        while (action := expert.next_action(env)) is not None:
            obs, _, terminated, truncated, info = env.step(action)
            keep(info["trajectory"][1:])  # [0] repeats the state before the move
            success = bool(info["success"])
            if terminated or truncated:
                break
    ep = Episode(
        task=task,
        variation=str(reset_info.get("variation") or ""),
        instruction=str(reset_info["instruction"]),
        index=index,
        seed=seed,
        poses=np.stack(poses),
        joint_velocities=np.stack(qd),
        images=images,
        success=success,
    )
    return ep, qpos


def demo_unit_work(cfg: DemoCollectionConfig, unit: DemoUnit) -> tuple[list[Sample], dict]:
    """One episode slot: try derived seeds until the expert succeeds; return its samples and a record."""
    failed: list[int] = []
    for attempt in range(cfg.max_attempts):
        seed = derive_seed(cfg.seed, unit.task, unit.slot, attempt)
        ep, qpos = run_expert_episode(cfg, unit.task, unit.slot, seed)
        if not ep.success:
            failed.append(seed)
            continue
        keys = episode_keyframes(ep, cfg.keyframe_method, cfg.eps)
        raw_keys = len(keys)
        if cfg.merge_duplicates:
            keys = merge_duplicate_keyframes(ep.poses, keys)
        if cfg.settle_gripper:
            keys = settle_gripper_keyframes(ep.poses, keys)
        if cfg.fold_gripper:
            keys = fold_gripper_keyframes(ep.poses, keys)
        env = cached_env(unit.task, cfg.image_size, cfg.split, cfg.dense_images, cfg.variation)
        for obs_frame, _ in sample_frames(keys, cfg.augment_every, cfg.augment_span):
            if obs_frame not in ep.images:
                ep.images[obs_frame] = render_qpos(env, qpos[obs_frame])
        samples = samples_from_episode(ep, keys, cfg.augment_every, cfg.augment_span)
        return samples, {
            "task": unit.task,
            "slot": unit.slot,
            "seed": seed,
            "variation": ep.variation,
            "instruction": ep.instruction,
            "frames": len(ep),
            "keyframes": keys,
            "keyframes_before_merge": raw_keys,
            "failed_seeds": failed,
            "camera": np.asarray(env.camera_matrix()).tolist(),
        }
    return [], {"task": unit.task, "slot": unit.slot, "seed": None, "failed_seeds": failed, "camera": None}


def collect_demos(config: DemoCollectionConfig, progress: bool = True) -> Path:
    """Collect (or resume collecting) expert demos into ``config.out``; returns the dataset directory."""
    from rosa.data.store import ShardedWriter, run_units

    _check_demo_config(config)
    n = config.episodes_per_task
    units = [DemoUnit(j * n + k, task, k) for j, task in enumerate(config.tasks) for k in range(n)]
    writer = ShardedWriter(config.out, config.plan(), len(units))
    if writer.complete:
        return Path(config.out)
    run_units(writer, units, partial(demo_unit_work, config), config.workers, desc="demos", progress=progress)
    infos = writer.unit_infos()
    camera = next((r["camera"] for r in infos if r.get("camera") is not None), None)
    for r in infos:
        r.pop("camera", None)
    writer.finalize(
        {
            "collection": {
                "kind": "demos",
                "episodes_kept": sum(1 for r in infos if r["seed"] is not None),
                "episodes_dropped": sum(len(r["failed_seeds"]) for r in infos),
                "slots_without_success": sum(1 for r in infos if r["seed"] is None),
                "episodes": infos,
            },
            "seeds": {"base": config.seed, "episodes": [r["seed"] for r in infos]},
            "camera": {"matrix": camera, "image_size": config.image_size} if camera is not None else None,
        }
    )
    return Path(config.out)
