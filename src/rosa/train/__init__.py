"""Training (paper Sec. 3.3): one next-token cross-entropy on action *and* state tokens, AdamW, warmup + cosine.

Usage::

    rosa train --data DEMOS --states STATES --ratio 0.25 --preset xs --out RUN     # mix on the fly, 1:4
    rosa train --data MIXED --preset xs --out RUN                                  # a dataset mixed beforehand
    rosa train --data DEMOS --preset imagebc --out RUN_BC                          # the Image-BC baseline
    rosa train --data DEMOS --init PRETRAINED/checkpoint --out RUN                  # start from `rosa pretrain`

or ``rosa.train.train(TrainConfig(data=(...,), out=...))``. ``TrainConfig`` holds the paper's defaults:
6 epochs, lr 2e-5 for fully fine-tuning a pretrained VLM (:data:`~rosa.train.config.PAPER_LR`) and a higher
documented default for the tiny random-init presets (:data:`~rosa.train.config.TINY_RANDOM_INIT_LR`) and for
tiny presets fine-tuned from a checkpoint (:data:`~rosa.train.config.TINY_FINETUNE_LR`), 3 %
linear warmup then cosine decay, gradient clipping at 1.0, bf16 autocast on a GPU that supports it (never on
CPU unless asked).

The run directory
-----------------
``RUN/train_config.json`` (the full config, the resolved values, counts, provenance), ``RUN/data.json``
(dataset dirs with their meta.json, bounds, per-epoch counts, validation episodes), ``RUN/metrics.jsonl``
(step, epoch, loss, lr, samples/s; ``event: val`` lines with the held-out metrics; ``event: epoch_data`` lines
with the realised state:action counts), ``RUN/checkpoint-epoch-{k}/`` and ``RUN/final/`` -- each a
self-contained policy written through the model stage's ``save_vla`` (weights as safetensors, tokenizer,
bounds, prompt template) plus ``train_config.json`` and ``data.json`` -- so ``rosa.policy.load_policy(RUN)``
works. Every save is atomic (:func:`rosa.atomic.atomic_dir`).

Exact resume
------------
Every ``save_every_steps`` optimizer steps, and at every epoch end, ``RUN/resume/`` receives accelerate's
``save_state`` (model, optimizer, scheduler, the RNG states of every process) and the position (epoch, batches
done in it, step, metrics.jsonl length). Rerunning the same command finds it, loads it, rebuilds the epoch's
permutation from ``(seed, epoch)``, skips the batches already done and cuts metrics.jsonl back to where it was,
so a run killed at any point ends with bit-identical weights to an uninterrupted one (tested on CPU). A run
whose ``final/`` exists is not retrained; a different config at the same ``--out`` is refused
(``--overwrite`` replaces it).

Mixing (see :mod:`rosa.train.data`)
------------------------------------
A dataset mixed beforehand (``rosa data mix``) is used as it is. With ``--states`` the trainer mixes on the
fly with the data stage's one rule (:func:`rosa.data.mix.select_state_indices`): exactly
``round(ratio * n_train_actions)`` distinct states per epoch, **re-drawn every epoch** from the training state
pool (``--no-redraw-states`` draws once), so over the epochs the model sees more of the pool at the same ratio.
The realised counts are logged per epoch.

Validation (see :mod:`rosa.train.metrics`)
-------------------------------------------
Each epoch, on episodes held out by episode (``--val-fraction``, fixed by the seed): loss and token accuracy
(teacher forced), and MAE per dimension in metres / degrees, position error and gripper accuracy of the
policy's own free-running constrained decoding, separately for action and state samples; the teacher-forced
position error is logged beside it as a diagnostic (``tf_pos_err_m``).

Hardware: accelerate
--------------------
The loop is accelerate's; pick the hardware with the launcher, not with code changes:

* one CPU or one GPU: ``rosa train ...``;
* several GPUs, DDP: ``accelerate launch --multi_gpu --num_processes 8 -m rosa.train ARGS`` (``python -m
  rosa.train ARGS`` is ``rosa train ARGS``), or ``--config_file configs/accelerate/ddp.yaml``;
* several CPU processes (gloo): ``torchrun --nproc_per_node 2 -m rosa.train ARGS``;
* FSDP or DeepSpeed ZeRO-3 for the 7B ``paper`` preset: ``accelerate launch --config_file
  configs/accelerate/fsdp.yaml -m rosa.train --preset paper ARGS`` (or ``configs/accelerate/zero3.yaml``;
  DeepSpeed must be installed). Checkpoints gather the full state dict (``Accelerator.get_state_dict``).

``--batch-size`` is per process; the global batch is ``batch_size * processes * grad_accum``. DDP runs with
``find_unused_parameters=True`` because not every parameter gets a gradient on every batch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rosa.train.config import (
    DEFAULT_STATE_RATIO,
    PAPER_LR,
    TINY_FINETUNE_LR,
    TINY_RANDOM_INIT_LR,
    TrainConfig,
)

if TYPE_CHECKING:  # what type checkers and the API docs read; at run time __getattr__ below imports them
    from rosa.train.loop import train
    from rosa.train.run_dir import FINAL_DIR, METRICS_FILE, RESUME_DIR, epoch_dir
    from rosa.train.validation import validate

# The loop (torch, accelerate, transformers) loads on first use, so that reading TrainConfig's defaults, as the
# CLI's options do, costs no more than the dataclass.
_LAZY = {
    **dict.fromkeys(("FINAL_DIR", "METRICS_FILE", "RESUME_DIR", "epoch_dir"), "run_dir"),
    "train": "loop",
    "validate": "validation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f"rosa.train.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rosa.train' has no attribute {name!r}")


__all__ = [
    "DEFAULT_STATE_RATIO",
    "FINAL_DIR",
    "METRICS_FILE",
    "PAPER_LR",
    "RESUME_DIR",
    "TINY_FINETUNE_LR",
    "TINY_RANDOM_INIT_LR",
    "TrainConfig",
    "epoch_dir",
    "train",
    "validate",
]
