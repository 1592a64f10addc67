"""Held-out metrics during training: per kind of sample, on the episodes the split kept back."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import DistributedType

from rosa.data.table import TrainingData
from rosa.train.adapters import ModelAdapter
from rosa.train.batches import to_device
from rosa.train.config import TrainConfig
from rosa.train.log import MetricsLog, say
from rosa.train.metrics import KindAccumulator

MAX_VALIDATIONS = 50
"""Epoch-end validations per run at most (the last epoch's always runs): a one-shot run's 400 one-step epochs
spent most of their time validating. Runs of up to this many epochs validate after every epoch."""


def validates_after(epoch: int, n_epochs: int) -> bool:
    """Whether the end of epoch ``epoch`` (0-based) validates: every ``ceil(n_epochs / MAX_VALIDATIONS)``-th and the last."""
    every = math.ceil(n_epochs / MAX_VALIDATIONS)
    return (epoch + 1) % every == 0 or epoch + 1 == n_epochs


@torch.no_grad()
def validate_and_log(
    acc: Accelerator,
    cfg: TrainConfig,
    adapter: ModelAdapter,
    model: torch.nn.Module,
    processor: Any,
    data: TrainingData,
    log: MetricsLog,
    step: int,
    epoch: int,
) -> None:
    res = validate(acc, cfg, adapter, model, processor, data)
    if res:
        log.write({"event": "val", "step": step, "epoch": epoch, **res})
        parts = [f"val step {step}:"]
        for kind in dict.fromkeys(k.split("/")[0] for k in res):
            if f"{kind}/pos_err_m" in res:
                parts.append(f"{kind} pos err {100 * res[f'{kind}/pos_err_m']:.2f} cm;")
            elif f"{kind}/token_acc" in res:
                parts.append(f"{kind} token acc {res[f'{kind}/token_acc']:.3f};")
        say(acc, " ".join(parts))


@torch.no_grad()
def validate(
    acc: Accelerator,
    cfg: TrainConfig,
    adapter: ModelAdapter,
    model: torch.nn.Module,
    processor: Any,
    data: TrainingData,
) -> dict[str, Any]:
    """Held-out metrics per kind, flattened as ``action/<name>`` and ``state/<name>`` (see rosa.train.metrics)."""
    was_training = model.training
    model.eval()
    out: dict[str, Any] = {}
    world, rank = acc.num_processes, acc.process_index
    dtype = next(acc.unwrap_model(model).parameters()).dtype
    # Free-running decoding runs on the unwrapped model (no collectives); sharded models keep teacher forcing.
    sharded = acc.distributed_type in (DistributedType.FSDP, DistributedType.DEEPSPEED)
    net = None if sharded else acc.unwrap_model(model)
    for kind, idx in data.val_sets():
        idx = idx[: cfg.val_max_samples]
        if len(idx) == 0:
            continue
        accum = KindAccumulator()
        per_rank = math.ceil(len(idx) / world)
        mine = np.arange(per_rank * world)[rank::world]
        for b in range(0, len(mine), cfg.batch_size):
            pos = mine[b : b + cfg.batch_size]
            real = pos < len(idx)  # wrap-around padding keeps every rank at the same number of forwards
            sel = idx[pos % len(idx)]
            rows = data.table.rows(sel)
            batch = to_device(processor(rows), acc.device, dtype)
            outputs = model(**batch)
            keep = np.flatnonzero(real)
            if len(keep):
                adapter.accumulate(
                    accum, processor, outputs, batch, data.table.targets[sel], keep, rows=rows, net=net
                )
        total = acc.reduce(torch.as_tensor(accum.as_vector(), device=acc.device), reduction="sum")
        res = KindAccumulator.from_vector(total.cpu().numpy()).result()
        out.update({f"{kind}/{k}": v for k, v in res.items()})
    model.train(was_training)
    return out
