"""Synthetic samples for the storage / mix / export tests (no simulator needed), and the collection tests' setup."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rosa.core import STATE_INSTRUCTION, Sample
from rosa.data.episodes import DemoCollectionConfig
from rosa.data.states import StateCollectionConfig

# Two tasks whose experts close and open the gripper, at the smallest image size: the collection tests' default.
COLLECT_TASKS = ("pick_place", "open_drawer")
COLLECT_SIZE = 96


def make_samples(
    n: int, kind: str = "action", seed: int = 0, task: str = "pick_cube", size: int = 16
) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        target = np.concatenate(
            [rng.uniform(0.2, 0.6, 3), rng.uniform(-0.5, 0.5, 3), [float(rng.integers(0, 2))]]
        )
        out.append(
            Sample(
                image=rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8),
                instruction=STATE_INSTRUCTION if kind == "state" else f"do {task}",
                target=target,
                kind=kind,
                task=task if kind == "action" else "",
                episode=i // 4,
                step=i % 4,
                scene="" if kind == "action" else f"scene{i // 4}",
            )
        )
    return out


def states_cfg(out: Path, **kw) -> StateCollectionConfig:
    """A small state collection over :data:`COLLECT_TASKS` into ``out`` (4 scenes x 3 samples), fields in ``kw``."""
    base = dict(
        tasks=COLLECT_TASKS, num_scenes=4, samples_per_scene=3, seed=5, out=str(out), image_size=COLLECT_SIZE
    )
    return StateCollectionConfig(**{**base, **kw})


def demos_cfg(out: Path, **kw) -> DemoCollectionConfig:
    """A small demo collection over :data:`COLLECT_TASKS` into ``out`` (1 episode per task), fields in ``kw``."""
    base = dict(tasks=COLLECT_TASKS, episodes_per_task=1, seed=3, out=str(out), image_size=COLLECT_SIZE)
    return DemoCollectionConfig(**{**base, **kw})
