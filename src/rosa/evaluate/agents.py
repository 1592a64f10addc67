"""Who acts in an episode: a learned policy (image and instruction only), or one of the two references, the
scripted expert (:data:`~rosa.evaluate.config.ORACLE`) and uniform random keyframes
(:data:`~rosa.evaluate.config.RANDOM`). Each agent has ``reset(env, seed)`` and ``act(env, obs)``; ``act``
returns None only when the scripted expert is done."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from rosa.data.episodes import keyframe_plan
from rosa.evaluate.config import ORACLE, RANDOM, EvalConfig


class _PolicyAgent:
    """Acts with a learned Policy: only the front image and the instruction, never privileged state."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def reset(self, env: Any, seed: int) -> None:
        pass

    def act(self, env: Any, obs: dict) -> np.ndarray | None:
        return np.asarray(self.policy.predict(obs["image"], obs["instruction"]), dtype=np.float32)


class _OracleAgent:
    """The task's scripted expert. Uses privileged state, so it bounds what the protocol can score."""

    def reset(self, env: Any, seed: int) -> None:
        self.expert = env.expert()
        self.plan: list[np.ndarray] | None = None

    def act(self, env: Any, obs: dict) -> np.ndarray | None:
        if not getattr(self.expert, "dense", False):
            return self.expert.next_action(env)
        # A dense expert (Meta-World's) acts every control step: replay its rollout's keyframes instead.
        if self.plan is None:
            self.plan = keyframe_plan(env, self.expert)
        return self.plan.pop(0) if self.plan else None


class _RandomAgent:
    """Uniform random keyframes in a box around the table: the floor of the protocol."""

    LOW = np.array([0.3, -0.3, 0.0, -0.5, -0.5, -np.pi, 0.0])
    HIGH = np.array([0.75, 0.3, 0.4, 0.5, 0.5, np.pi, 1.0])

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def reset(self, env: Any, seed: int) -> None:
        self.rng = np.random.default_rng([self.seed, seed])

    def act(self, env: Any, obs: dict) -> np.ndarray:
        a = self.rng.uniform(self.LOW, self.HIGH)
        a[6] = float(a[6] > 0.5)
        return a.astype(np.float32)


def make_agent(cfg: EvalConfig) -> Any:
    """The agent of ``cfg.policy``: a reference, or the policy loaded from its run or checkpoint directory."""
    if cfg.policy == ORACLE:
        return _OracleAgent()
    if cfg.policy == RANDOM:
        return _RandomAgent(cfg.seed)
    from rosa.policy import load_policy  # torch and the model: only for a learned policy

    return _PolicyAgent(load_policy(cfg.policy))


def policy_image_size(policy_spec: str, default: int = 128) -> int:
    if policy_spec in (ORACLE, RANDOM):
        return default
    # Read the checkpoint's image config instead of loading its weights (a 7B policy would take minutes).
    from rosa.model.checkpoint import resolve_checkpoint
    from rosa.model.processor import PROCESSOR_FILE

    cfg = json.loads((resolve_checkpoint(policy_spec) / PROCESSOR_FILE).read_text())
    return int(cfg["image"]["size"])
