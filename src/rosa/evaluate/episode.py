"""One episode of the protocol: which episodes an evaluation runs (:func:`episode_specs`, on the fixed seeds of
:func:`rosa.core.eval_seed`), and running one of them to its end (:func:`run_episode`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rosa.core import eval_seed
from rosa.cycles import cycle_label, loop_period
from rosa.evaluate.config import EpisodeResult, EpisodeSpec, EvalConfig
from rosa.video import annotate_frame, write_episode_gif


def episode_specs(cfg: EvalConfig, variants_by_task: dict[str, list[str | None]]) -> list[EpisodeSpec]:
    specs = []
    for task in cfg.tasks:
        variants = variants_by_task[task]
        for r in range(cfg.repeats):
            for i in range(cfg.episodes):
                variant = variants[i % len(variants)]
                specs.append(
                    EpisodeSpec(
                        task, r, i, eval_seed(task, r, i), variant, record_video=(r == 0 and i < cfg.videos)
                    )
                )
    return specs


def heldout_variants(cfg: EvalConfig) -> dict[str, list[str | None]]:
    """Task -> the variants its episodes cycle through: None (the training distribution) for the train split, the
    task's held-out variants (or only ``cfg.variant``) for the unseen one."""
    from rosa.sim import list_variants  # the simulator (mujoco): not at `rosa --help`

    heldout = list_variants()
    out: dict[str, list[str | None]] = {}
    for task in cfg.tasks:
        if cfg.split == "train":
            out[task] = [None]
            continue
        available = list(heldout.get(task, []))
        if not available:
            raise ValueError(f"task {task!r} defines no held-out variants; use --split train")
        if cfg.variant is not None:
            if cfg.variant not in available:
                raise ValueError(f"task {task!r} has no held-out variant {cfg.variant!r}; valid: {available}")
            available = [cfg.variant]
        out[task] = available
    return out


def run_episode(
    spec: EpisodeSpec, cfg: EvalConfig, agent: Any, image_size: int, out_dir: Path
) -> EpisodeResult:
    from rosa.sim import make_env  # the simulator (mujoco): not at `rosa --help`

    # The env's own truncation is the protocol's step limit, not the task's expert-sized default.
    env = make_env(
        spec.task, image_size=image_size, split=cfg.split, variant=spec.variant, max_steps=cfg.max_steps
    )
    try:
        obs, _ = env.reset(seed=spec.seed)
        agent.reset(env, spec.seed)
        frames: list[np.ndarray] = []
        if spec.record_video:
            frames.append(annotate_frame(env, obs["instruction"], 0, cfg.video_size, ""))
        success, reason, steps = False, "max_steps", 0
        actions: list[np.ndarray] = []
        for step in range(1, cfg.max_steps + 1):
            action = agent.act(env, obs)
            if action is None:  # only the scripted expert says it is done
                reason = "policy_done"
                break
            actions.append(np.asarray(action, dtype=np.float32))
            obs, _, terminated, truncated, info = env.step(action)
            steps = step
            if spec.record_video:
                label = info.get("invalid") or ""
                frames.append(annotate_frame(env, obs["instruction"], step, cfg.video_size, label))
            if info.get("invalid"):
                reason = str(info["invalid"])
                break
            if info.get("success"):
                success, reason = True, "success"
                break
            if truncated:  # the env's step limit is the protocol's
                reason = cycle_label(loop_period(actions))
                break
            if terminated:
                reason = "terminated"
                break
        if not success and reason == "policy_done":
            success = bool(env.task.success(env.sim))
            reason = "success" if success else reason
        video = None
        if spec.record_video and frames:
            video = write_episode_gif(
                frames, out_dir / "videos" / f"{spec.task}_{spec.variant or 'train'}_{spec.index}.gif"
            )
        return EpisodeResult(
            spec.task,
            spec.repeat,
            spec.index,
            spec.seed,
            spec.variant,
            success,
            steps,
            reason,
            obs["instruction"],
            video,
        )
    finally:
        env.close()
