"""The accelerate ``Accelerator`` a run trains with: device, mixed precision, trackers and DDP settings."""

from __future__ import annotations

from pathlib import Path

import torch
from accelerate import Accelerator
from accelerate.utils import DistributedDataParallelKwargs, DistributedType, ProjectConfiguration

from rosa.train.config import TrainConfig


def make_accelerator(cfg: TrainConfig, run: Path, trackers: tuple[str, ...]) -> Accelerator:
    """The run's Accelerator, logging to ``trackers`` under ``run``; a DeepSpeed launch with ``grad_accum`` > 1 is
    refused (DeepSpeed steps inside backward)."""
    acc = Accelerator(
        log_with=list(trackers) or None,
        project_config=ProjectConfiguration(project_dir=str(run), logging_dir=str(run / "tensorboard")),
        # Without an accelerator device, say so: only then does accelerate pick gloo for torchrun on CPU.
        cpu=not _has_accelerator_device(),
        mixed_precision=_mixed_precision(cfg.mixed_precision),
        # Not every parameter gets a gradient on every batch (e.g. unused vision layers): DDP must be told.
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
    )
    if acc.distributed_type == DistributedType.DEEPSPEED and cfg.grad_accum != 1:
        raise ValueError(
            "--grad-accum: DeepSpeed steps inside backward; use 1 and set it in the DeepSpeed config"
        )
    return acc


def is_sharded(acc: Accelerator) -> bool:
    """FSDP or DeepSpeed: the model's weights are sharded over the ranks."""
    return acc.distributed_type in (DistributedType.FSDP, DistributedType.DEEPSPEED)


def _has_accelerator_device() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return torch.cuda.is_available() or bool(mps is not None and mps.is_available())


def _mixed_precision(choice: str) -> str:
    if choice != "auto":
        return choice
    # bf16 where the hardware has it; never on CPU (slow there, and it would change CPU results).
    return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "no"
