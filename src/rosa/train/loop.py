"""The training loop: one next-token cross-entropy over action and state samples (paper Sec. 3.3).

:func:`train` reads in the order a run goes: the run directory (:mod:`rosa.train.run_dir`), the model and its
optimizer (:mod:`rosa.train.optim`), the recorded summary, a resume (:mod:`rosa.train.resume`), the epochs with
their logging (:mod:`rosa.train.log`) and validation (:mod:`rosa.train.validation`), and the final checkpoint.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import set_seed

from rosa.atomic import atomic_write_json
from rosa.data.table import TrainingData
from rosa.faults import fault_point
from rosa.model.memory import enable_gradient_checkpointing
from rosa.train.accelerator import is_sharded, make_accelerator
from rosa.train.adapters import ModelAdapter, adapter_for, check_quantised_load
from rosa.train.batches import micro_batches_per_epoch, shard, to_device
from rosa.train.config import TrainConfig
from rosa.train.data import prepare_data, tcp_pixel_labels
from rosa.train.log import LossWindow, MetricsLog, say, train_progress
from rosa.train.loss import with_tcp_heatmap
from rosa.train.optim import build_optimizer, cosine_schedule, resolve_lr
from rosa.train.resume import CRASH_ENV, load_resume_state, save_resume
from rosa.train.run_dir import (
    CONFIG_FILE,
    DATA_FILE,
    FINAL_DIR,
    METRICS_FILE,
    RESUME_DIR,
    data_record,
    epoch_dir,
    prepare_run_dir,
    run_summary,
    save_checkpoint,
)
from rosa.train.tower_cache import attach_tower_cache
from rosa.train.trackers import TRACKER_PROJECT, check_trackers, flat_scalars, tracker_kwargs
from rosa.train.validation import validate_and_log, validates_after


@dataclass
class _Parts:
    """What one run trains, built before accelerate wraps the model and the optimizer."""

    data: TrainingData
    adapter: ModelAdapter
    model: torch.nn.Module
    processor: Any
    model_info: dict[str, Any]
    lr: float
    loss_of: Callable[[torch.nn.Module, dict[str, Any]], torch.Tensor]
    tcp_labels: tuple[np.ndarray, np.ndarray] | None
    optimizer: torch.optim.Optimizer
    tower_cache: Any


def train(
    cfg: TrainConfig,
    overwrite: bool = False,
    data: TrainingData | None = None,
    adapter: ModelAdapter | None = None,
    foreign_ok: tuple[str, ...] = (),
) -> Path:
    """Train one run into ``cfg.out`` and return it; a run already started there with the same config resumes.

    The run directory holds ``train_config.json``, ``metrics.jsonl``, ``checkpoint-epoch-{k}/`` per epoch,
    ``final/`` at the end (each a self-contained policy) and ``resume/`` (optimizer, scheduler, RNG state and
    position, every ``save_every_steps`` optimizer steps).

    ``data`` and ``adapter`` replace the action/state datasets and the model family (the pretrain stage trains
    on VQA this way); by default they come from ``cfg``. ``foreign_ok`` names entries that may already be in
    ``cfg.out`` before the run starts (the pretrain stage keeps its data there).
    """
    run = Path(cfg.out)
    check_quantised_load(cfg)  # a quantised load that cannot work here is refused before anything is loaded
    trackers = check_trackers(cfg.trackers)
    acc = make_accelerator(cfg, run, trackers)
    if acc.is_main_process:
        prepare_run_dir(run, cfg, overwrite, foreign_ok)
    acc.wait_for_everyone()
    if (run / FINAL_DIR).is_dir():
        say(acc, f"{run}: already trained ({run / FINAL_DIR} exists); nothing to do")
        return run

    p = _build(acc, cfg, run, data, adapter)
    steps_per_epoch = math.ceil(micro_batches_per_epoch(p.data, cfg, acc.num_processes) / cfg.grad_accum)
    total_steps = cfg.max_steps if cfg.max_steps > 0 else cfg.epochs * steps_per_epoch
    n_epochs = math.ceil(total_steps / steps_per_epoch)
    scheduler = cosine_schedule(p.optimizer, cfg, total_steps)
    p.model, p.optimizer = acc.prepare(p.model, p.optimizer)
    # Not prepared: accelerate would step it once per process, but our step counts are already per process.
    # Nor registered for checkpointing: accelerate unpickles registered objects with weights_only=False, so the
    # scheduler's state is kept as JSON beside the resume state instead (see rosa.train.resume).

    summary = run_summary(
        acc,
        cfg,
        p.data,
        p.lr,
        p.model_info,
        steps_per_epoch,
        total_steps,
        n_epochs,
        p.tower_cache is not None,
    )
    if acc.is_main_process:
        atomic_write_json(run / CONFIG_FILE, summary)
        atomic_write_json(run / DATA_FILE, data_record(p.data, n_epochs))
    say(
        acc,
        f"training on {p.data.describe()}; {total_steps} steps, lr {p.lr:g}, {acc.num_processes} process(es), "
        f"{acc.device}, mixed precision {acc.mixed_precision}",
    )

    state = {"global_step": 0, "epoch": 0, "micro_done": 0, "metrics_offset": 0}
    if (run / RESUME_DIR / "trainer_state.json").is_file():
        state = load_resume_state(acc, run / RESUME_DIR, scheduler)
        say(
            acc,
            f"resuming from step {state['global_step']} (epoch {state['epoch']}, batch {state['micro_done']})",
        )
    if trackers:
        acc.init_trackers(TRACKER_PROJECT, config=flat_scalars(summary), init_kwargs=tracker_kwargs(run))
    log = MetricsLog(
        run / METRICS_FILE, acc.is_main_process, state["metrics_offset"], acc if trackers else None
    )

    _run_epochs(acc, cfg, run, p, scheduler, log, state, total_steps, n_epochs)
    _finish(acc, run, p, log)
    return run


def _build(
    acc: Accelerator,
    cfg: TrainConfig,
    run: Path,
    data: TrainingData | None,
    adapter: ModelAdapter | None,
) -> _Parts:
    """The data, the model, its loss and its optimizer, in the order (and so with the random draws) of every run."""
    if data is None:
        data = prepare_data(
            cfg.data,
            cfg.states,
            cfg.ratio,
            cfg.redraw_states,
            cfg.val_fraction,
            cfg.seed,
            progress=cfg.progress,
            bounds=cfg.bounds,
            bounds_margin=cfg.bounds_margin,
            shuffle_state_labels=cfg.shuffle_state_labels,
            bounds_from=cfg.bounds_from,
        )
    adapter = adapter or adapter_for(cfg)
    set_seed(cfg.seed)  # every rank builds identical weights
    model, processor, model_info = adapter.build(cfg, data)
    if cfg.gradient_checkpointing:
        model_info["gradient_checkpointing"] = enable_gradient_checkpointing(model)
    # Adapters are duck-typed (the pretrain stage has its own); only ModelAdapter's LoRA runs keep a base.
    if acc.is_main_process and hasattr(adapter, "write_lora_base"):
        adapter.write_lora_base(model, processor, run)
    acc.wait_for_everyone()
    lr = resolve_lr(cfg, model_info)
    loss_of = adapter.loss_fn(processor, cfg.bin_sigma, cfg.token_noise)
    tcp_labels = None
    if cfg.tcp_heatmap_weight > 0:
        tcp_labels = tcp_pixel_labels(data)
        if not tcp_labels[1].any():
            raise ValueError(
                "tcp_heatmap_weight: no training sample has a TCP pixel (state samples from a dataset whose "
                "meta.json records the camera)"
            )
        loss_of = with_tcp_heatmap(loss_of, cfg.tcp_heatmap_weight)
    if cfg.vision_dropout > 0:
        adapter.add_vision_dropout(model, cfg.vision_dropout)
    optimizer = build_optimizer(model, lr, cfg)
    # Exact (same features), so not a config field; FSDP / ZeRO-3 shard the tower's weights and call it their own way.
    tower_cache = None if is_sharded(acc) else attach_tower_cache(model)
    return _Parts(
        data, adapter, model, processor, model_info, lr, loss_of, tcp_labels, optimizer, tower_cache
    )


def _run_epochs(
    acc: Accelerator,
    cfg: TrainConfig,
    run: Path,
    p: _Parts,
    scheduler: Any,
    log: MetricsLog,
    state: dict[str, int],
    total_steps: int,
    n_epochs: int,
) -> None:
    """The epochs from the resumed position on: each a permutation fixed by ``(seed, epoch)``, the batches already
    trained skipped, resume state saved every ``save_every_steps`` steps and at every epoch end."""
    crash_at = int(os.environ.get(CRASH_ENV, "0") or 0)
    bar = train_progress(acc, cfg, total_steps, state["global_step"])
    # A bf16 model (the paper preset) takes bf16 pixels; float32 tiny models stay float32.
    dtype = next(acc.unwrap_model(p.model).parameters()).dtype
    step = state["global_step"]
    window = LossWindow()
    p.model.train()
    for epoch in range(state["epoch"], n_epochs):
        batches = shard(p.data.epoch_indices(epoch), acc.num_processes, acc.process_index, cfg.batch_size)
        start = state["micro_done"] if epoch == state["epoch"] else 0
        if start == 0:
            log.write({"event": "epoch_data", "epoch": epoch, **p.data.counts(epoch)})
        for g0 in range(start, len(batches), cfg.grad_accum):
            if step >= total_steps:
                break
            group = batches[g0 : g0 + cfg.grad_accum]
            _step(acc, cfg, p, scheduler, group, window, dtype)
            step += 1
            micro_done = g0 + len(group)
            if step % cfg.log_every_steps == 0 or step == total_steps:
                rec = window.flush(acc, step, epoch + micro_done / len(batches), scheduler.get_last_lr()[0])
                log.write(rec)
                if bar is not None:
                    bar.set_postfix(
                        epoch=f"{rec['epoch']:.1f}/{n_epochs}",
                        loss=f"{rec['loss']:.4f}",
                        sps=f"{rec['samples_per_s']:.1f}",
                    )
            if bar is not None:
                bar.update(1)
            if step % cfg.save_every_steps == 0 and step < total_steps:
                position = dict(state, global_step=step, epoch=epoch, micro_done=micro_done)
                save_resume(acc, run, position, log, scheduler)
                window.restart()
            if crash_at and step == crash_at:
                os.kill(os.getpid(), signal.SIGKILL)
            fault_point(f"train-step:{run.name}:{step}")  # a testing hook (rosa.faults)
        else:
            # A complete epoch: validate, keep a policy checkpoint, and mark the next epoch's start as resumable.
            _end_of_epoch(acc, cfg, run, p, log, step, epoch, n_epochs)
            if epoch + 1 < n_epochs:
                save_resume(
                    acc, run, dict(state, global_step=step, epoch=epoch + 1, micro_done=0), log, scheduler
                )
            window.restart()
            continue
        # max_steps reached mid-epoch.
        validate_and_log(acc, cfg, p.adapter, p.model, p.processor, p.data, log, step, epoch)
        break
    if bar is not None:
        bar.close()


def _step(
    acc: Accelerator,
    cfg: TrainConfig,
    p: _Parts,
    scheduler: Any,
    group: list[np.ndarray],
    window: LossWindow,
    dtype: torch.dtype,
) -> None:
    """One optimizer step over the micro-batches of ``group`` (gradients synchronised on the last one only)."""
    loss_sum = torch.zeros((), device=acc.device)
    for j, idx in enumerate(group):
        batch = p.processor(p.data.table.rows(idx))
        if p.tcp_labels is not None:
            batch["tcp_uv"] = torch.from_numpy(p.tcp_labels[0][idx])
            batch["tcp_valid"] = torch.from_numpy(p.tcp_labels[1][idx])
        batch = to_device(batch, acc.device, dtype)
        sync = j == len(group) - 1
        with contextlib.nullcontext() if sync else acc.no_sync(p.model):
            loss = p.loss_of(p.model, batch)
            acc.backward(loss / len(group))
        loss_sum += loss.detach() / len(group)
        window.samples += len(idx) * acc.num_processes
    grad_norm = (
        acc.clip_grad_norm_(p.model.parameters(), cfg.max_grad_norm) if cfg.max_grad_norm > 0 else None
    )
    p.optimizer.step()
    if not getattr(p.optimizer, "step_was_skipped", False):
        scheduler.step()
    p.optimizer.zero_grad(set_to_none=True)
    window.add(loss_sum, grad_norm)


def _end_of_epoch(
    acc: Accelerator,
    cfg: TrainConfig,
    run: Path,
    p: _Parts,
    log: MetricsLog,
    step: int,
    epoch: int,
    n_epochs: int,
) -> None:
    if validates_after(epoch, n_epochs):
        validate_and_log(acc, cfg, p.adapter, p.model, p.processor, p.data, log, step, epoch + 1)
    if cfg.save_epoch_checkpoints:
        save_checkpoint(acc, run / epoch_dir(epoch + 1), p.adapter, p.model, p.processor, run)


def _finish(acc: Accelerator, run: Path, p: _Parts, log: MetricsLog) -> None:
    """The final checkpoint; the resume state goes, since a finished run never resumes."""
    if p.tower_cache is not None:
        c = p.tower_cache.summary()
        say(acc, f"frozen-tower cache: {c['images']} images, {c['hits']} hits, {c['misses']} computed")
        p.tower_cache.detach()
    save_checkpoint(acc, run / FINAL_DIR, p.adapter, p.model, p.processor, run)
    acc.wait_for_everyone()
    if acc.is_main_process:
        shutil.rmtree(run / RESUME_DIR, ignore_errors=True)
    log.close()
    acc.end_training()
    say(acc, f"done: {run / FINAL_DIR}")
