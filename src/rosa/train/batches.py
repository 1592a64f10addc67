"""How an epoch becomes micro-batches on each rank, and a batch reaches the device."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from rosa.data.table import TrainingData
from rosa.train.config import TrainConfig


def micro_batches_per_epoch(data: TrainingData, cfg: TrainConfig, world: int) -> int:
    n = len(data.epoch_indices(0))
    if n == 0:
        raise ValueError("no training samples after the validation split; lower --val-fraction")
    return math.ceil(math.ceil(n / world) / cfg.batch_size)


def shard(order: np.ndarray, world: int, rank: int, batch_size: int) -> list[np.ndarray]:
    """This rank's micro-batches of one epoch. Padded by wrap-around so every rank runs the same count."""
    per_rank = math.ceil(len(order) / world)
    if per_rank * world > len(order):
        order = np.concatenate([order, order[: per_rank * world - len(order)]])
    mine = order[rank::world]
    return [mine[i : i + batch_size] for i in range(0, len(mine), batch_size)]


def to_device(batch: dict[str, Any], device: torch.device, dtype: torch.dtype) -> dict[str, Any]:
    out = {}
    for k, v in batch.items():
        if torch.is_tensor(v):
            v = v.to(device, dtype=dtype if k == "pixel_values" else None, non_blocking=True)
        out[k] = v
    return out
