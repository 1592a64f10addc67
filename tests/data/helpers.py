"""Synthetic samples for the storage / mix / export tests (no simulator needed)."""

from __future__ import annotations

import numpy as np

from rosa.core import STATE_INSTRUCTION, Sample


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
