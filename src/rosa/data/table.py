"""Samples in memory for training: the decoded table, the episode-wise split, and a run's per-epoch plan.

Shared by the training loop (:mod:`rosa.train.data` fills these from datasets on disk) and the VQA pretraining
stage (:mod:`rosa.pretrain.dataset` from its VQA set), so neither reaches into the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from rosa.core import Bounds
from rosa.data.mix import select_state_indices


@dataclass
class SampleTable:
    """All samples of the given datasets, decoded: images as one uint8 tensor, the rest as arrays."""

    images: torch.Tensor  # uint8 (N, H, W, 3)
    instructions: list[str]
    targets: np.ndarray  # float32 (N, 7)
    is_state: np.ndarray  # bool (N,)
    episode_keys: list[tuple]  # (source index, kind, task, variation, episode)
    sources: list[str]  # dataset directory per source index

    def __len__(self) -> int:
        return len(self.instructions)

    def rows(self, idx: np.ndarray | list[int]) -> list[dict[str, Any]]:
        """The processor's input: one dict per sample (image as uint8 numpy ``(H, W, 3)``)."""
        imgs = self.images[torch.as_tensor(np.asarray(idx, dtype=np.int64))].numpy()
        return [
            {
                "image": imgs[j],
                "instruction": self.instructions[i],
                "target": self.targets[i],
                "kind": "state" if self.is_state[i] else "action",
            }
            for j, i in enumerate(int(k) for k in idx)
        ]


def split_episodes(keys: list[tuple], idx: np.ndarray, val_fraction: float, rng: np.random.Generator):
    """Split sample indices ``idx`` into (train, val) by episode; returns them and the episode order used."""
    groups: dict[tuple, list[int]] = {}
    for i in idx:
        groups.setdefault(keys[int(i)], []).append(int(i))
    order = sorted(groups)  # sorted first: the shuffle must not depend on file order quirks
    perm = rng.permutation(len(order))
    order = [order[p] for p in perm]
    n_val = 0
    if val_fraction > 0 and len(order) >= 2:  # at least one episode on each side
        n_val = min(max(int(round(val_fraction * len(order))), 1), len(order) - 1)
    val = [i for k in order[:n_val] for i in groups[k]]
    train = [i for k in order[n_val:] for i in groups[k]]
    return np.asarray(sorted(train), dtype=np.int64), np.asarray(sorted(val), dtype=np.int64), order, groups


@dataclass
class TrainingData:
    """The split and mixing plan of one run: which samples train in which epoch, and which validate."""

    table: SampleTable
    train_actions: np.ndarray
    train_states_pool: np.ndarray  # on the fly: the pool; pre-mixed: exactly the training states
    val_actions: np.ndarray
    val_states: np.ndarray
    on_the_fly: bool
    ratio: float | None  # states per action (None: no states at all)
    redraw_states: bool
    seed: int
    bounds: Bounds
    provenance: dict[str, Any]

    def epoch_indices(self, epoch: int) -> np.ndarray:
        """The samples of ``epoch`` in training order (a permutation fixed by ``(seed, epoch)``)."""
        states = self.epoch_states(epoch)
        idx = np.concatenate([self.train_actions, states])
        g = torch.Generator().manual_seed(mix_seed(self.seed, 0xE90C, epoch))
        return idx[torch.randperm(len(idx), generator=g).numpy()]

    def epoch_states(self, epoch: int) -> np.ndarray:
        if not self.on_the_fly:
            return self.train_states_pool
        draw = epoch if self.redraw_states else 0
        sel = select_state_indices(
            len(self.train_actions),
            len(self.train_states_pool),
            self.ratio,
            mix_seed(self.seed, 0x57A7, draw),
        )
        return self.train_states_pool[np.asarray(sel, dtype=np.int64)]

    def val_sets(self) -> list[tuple[str, np.ndarray]]:
        """Held-out samples per kind: metrics are reported separately for each."""
        return [("action", self.val_actions), ("state", self.val_states)]

    def describe(self) -> str:
        c = self.counts(0)
        ratio = c["realised_ratio"] if c["realised_ratio"] is not None else 0.0
        return (
            f"{c['train_actions']} actions + {c['train_states']} states (state:action = {ratio:.4f}), "
            f"validating on {c['val_actions']} actions + {c['val_states']} states"
        )

    def counts(self, epoch: int = 0) -> dict[str, Any]:
        n_a, n_s = len(self.train_actions), len(self.epoch_states(epoch))
        return {
            "train_actions": n_a,
            "train_states": n_s,
            "realised_ratio": (n_s / n_a) if n_a else None,
            "requested_ratio": self.ratio,
            "on_the_fly": self.on_the_fly,
            "redraw_states": self.redraw_states if self.on_the_fly else None,
            "state_pool": len(self.train_states_pool) if self.on_the_fly else None,
            "val_actions": len(self.val_actions),
            "val_states": len(self.val_states),
        }


def mix_seed(*parts: int) -> int:
    """One seed from several integers (a run's seed and a purpose tag, an epoch...): independent streams per use."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])
