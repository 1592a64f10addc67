"""The training loop: one next-token cross-entropy over action and state samples (paper Sec. 3.3)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rosa.atomic import atomic_dir, atomic_write_json, names_disk_full, restore_interrupted
from rosa.faults import fault_point
from rosa.provenance import provenance
from rosa.train.adapters import LORA_BASE_DIR, ModelAdapter, adapter_for
from rosa.train.config import TrainConfig
from rosa.train.data import TrainingData, prepare_data
from rosa.train.metrics import KindAccumulator
from rosa.train.tower_cache import attach_tower_cache


class _TiedWeightsNotice(logging.Filter):
    """Drop accelerate's "Removed shared tensor {'lm_head.weight'}" line, printed at every save_state.

    The LM head is tied to the input embeddings, so the copy is dropped on save and re-tied on load (the
    kill-and-resume test checks the resumed weights bit for bit); the line only buried the progress output.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        return "Removed shared tensor" not in record.getMessage()


logging.getLogger("accelerate.utils.other").addFilter(_TiedWeightsNotice())

RESUME_DIR = "resume"
FINAL_DIR = "final"
METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "train_config.json"
DATA_FILE = "data.json"
CRASH_ENV = "ROSA_TRAIN_CRASH_AFTER_STEP"
"""Debug hook for the resume test: SIGKILL this process right after that optimizer step (and its saves)."""

# Config fields that may differ between a killed run and its restart without changing the result
# (gradient checkpointing recomputes the same activations: a run that ran out of memory can resume with it).
_VOLATILE = ("progress", "tensorboard", "report_to", "gradient_checkpointing", "save_epoch_checkpoints")
TRACKER_PROJECT = "rosa"
"""The project name runs report under (wandb / trackio project; RUN/tensorboard/rosa for tensorboard)."""
_TRACKER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "trackio": "trackio"}
MAX_VALIDATIONS = 50
"""Epoch-end validations per run at most (the last epoch's always runs): a one-shot run's 400 one-step epochs
spent most of their time validating. Runs of up to this many epochs validate after every epoch."""


def epoch_dir(k: int) -> str:
    return f"checkpoint-epoch-{k}"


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
    from accelerate import Accelerator
    from accelerate.utils import (
        DistributedDataParallelKwargs,
        DistributedType,
        ProjectConfiguration,
        set_seed,
    )

    run = Path(cfg.out)
    _check_load_in(cfg)  # a quantised load that cannot work here is refused before anything is loaded
    trackers = _check_trackers(cfg.trackers)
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
    if acc.is_main_process:
        _prepare_run_dir(run, cfg, overwrite, foreign_ok)
    acc.wait_for_everyone()
    if (run / FINAL_DIR).is_dir():
        _say(acc, f"{run}: already trained ({run / FINAL_DIR} exists); nothing to do")
        return run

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
        from rosa.model.memory import enable_gradient_checkpointing

        model_info["gradient_checkpointing"] = enable_gradient_checkpointing(model)
    # Adapters are duck-typed (the pretrain stage has its own); only ModelAdapter's LoRA runs keep a base.
    if acc.is_main_process and hasattr(adapter, "write_lora_base"):
        adapter.write_lora_base(model, processor, run)
    acc.wait_for_everyone()
    lr = _resolve_lr(cfg, model_info)
    loss_of = adapter.loss_fn(processor, cfg.bin_sigma, cfg.token_noise)
    tcp_labels = None
    if cfg.tcp_heatmap_weight > 0:
        from rosa.train.data import tcp_pixel_labels
        from rosa.train.loss import with_tcp_heatmap

        tcp_labels = tcp_pixel_labels(data)
        if not tcp_labels[1].any():
            raise ValueError(
                "tcp_heatmap_weight: no training sample has a TCP pixel (state samples from a dataset whose "
                "meta.json records the camera)"
            )
        loss_of = with_tcp_heatmap(loss_of, cfg.tcp_heatmap_weight)
    if cfg.vision_dropout > 0:
        adapter.add_vision_dropout(model, cfg.vision_dropout)
    optimizer = _optimizer(model, lr, cfg)
    # Exact (same features), so not a config field; FSDP / ZeRO-3 shard the tower's weights and call it their own way.
    sharded = acc.distributed_type in (DistributedType.FSDP, DistributedType.DEEPSPEED)
    tower_cache = None if sharded else attach_tower_cache(model)

    world, rank = acc.num_processes, acc.process_index
    n_micro = _micro_batches_per_epoch(data, cfg, world)
    steps_per_epoch = math.ceil(n_micro / cfg.grad_accum)
    total_steps = cfg.max_steps if cfg.max_steps > 0 else cfg.epochs * steps_per_epoch
    n_epochs = math.ceil(total_steps / steps_per_epoch)
    from transformers import get_cosine_schedule_with_warmup

    scheduler = get_cosine_schedule_with_warmup(
        optimizer, math.ceil(cfg.warmup_ratio * total_steps), total_steps
    )
    model, optimizer = acc.prepare(model, optimizer)
    # Not prepared: accelerate would step it once per process, but our step counts are already per process.
    # Nor registered for checkpointing: accelerate unpickles registered objects with weights_only=False, so the
    # scheduler's state is kept as JSON beside the resume state instead (see _save_resume / load_resume_state).

    summary = {
        "config": cfg.to_dict(),
        "resolved": {
            "lr": lr,
            "bin_sigma": cfg.bin_sigma,
            "token_noise": cfg.token_noise,
            "vision_dropout": cfg.vision_dropout,
            "mixed_precision": acc.mixed_precision,
            "distributed_type": str(acc.distributed_type),
            "num_processes": world,
            "global_batch_size": cfg.batch_size * world * cfg.grad_accum,
            "steps_per_epoch": steps_per_epoch,
            "total_steps": total_steps,
            "epochs": n_epochs,
            "warmup_steps": math.ceil(cfg.warmup_ratio * total_steps),
            "model": model_info,
            "state_selection": "re-drawn each epoch" if cfg.redraw_states else "drawn once",
            "tower_cache": tower_cache is not None,
            # Float sums may round differently at another intra-op thread count: part of what reproduces a run.
            "torch_threads": torch.get_num_threads(),
            # The input paths as absolute paths: a resume compares these, however --data or --out is spelled.
            "paths": _resolved_paths(cfg.to_dict()),
        },
        "counts": data.counts(0),
        "provenance": provenance(),
    }
    if acc.is_main_process:
        atomic_write_json(run / CONFIG_FILE, summary)
        atomic_write_json(run / DATA_FILE, _data_record(data, n_epochs))
    _say(
        acc,
        f"training on {data.describe()}; {total_steps} steps, lr {lr:g}, {world} process(es), {acc.device}, "
        f"mixed precision {acc.mixed_precision}",
    )

    state = {"global_step": 0, "epoch": 0, "micro_done": 0, "metrics_offset": 0}
    if (run / RESUME_DIR / "trainer_state.json").is_file():
        state = load_resume_state(acc, run / RESUME_DIR, scheduler)
        _say(
            acc,
            f"resuming from step {state['global_step']} (epoch {state['epoch']}, batch {state['micro_done']})",
        )
    if trackers:
        acc.init_trackers(TRACKER_PROJECT, config=_flat_scalars(summary), init_kwargs=_tracker_kwargs(run))
    log = _MetricsLog(
        run / METRICS_FILE, acc.is_main_process, state["metrics_offset"], acc if trackers else None
    )

    crash_at = int(os.environ.get(CRASH_ENV, "0") or 0)
    bar = _progress(acc, cfg, total_steps, state["global_step"])
    device = acc.device
    # A bf16 model (the paper preset) takes bf16 pixels; float32 tiny models stay float32.
    dtype = next(acc.unwrap_model(model).parameters()).dtype
    step = state["global_step"]
    window = _Window()
    model.train()
    for epoch in range(state["epoch"], n_epochs):
        order = data.epoch_indices(epoch)
        batches = _shard(order, world, rank, cfg.batch_size)
        start = state["micro_done"] if epoch == state["epoch"] else 0
        if start == 0:
            log.write({"event": "epoch_data", "epoch": epoch, **data.counts(epoch)})
        for g0 in range(start, len(batches), cfg.grad_accum):
            if step >= total_steps:
                break
            group = batches[g0 : g0 + cfg.grad_accum]
            loss_sum = torch.zeros((), device=device)
            for j, idx in enumerate(group):
                batch = processor(data.table.rows(idx))
                if tcp_labels is not None:
                    batch["tcp_uv"] = torch.from_numpy(tcp_labels[0][idx])
                    batch["tcp_valid"] = torch.from_numpy(tcp_labels[1][idx])
                batch = _to_device(batch, device, dtype)
                sync = j == len(group) - 1
                with contextlib.nullcontext() if sync else acc.no_sync(model):
                    loss = loss_of(model, batch)
                    acc.backward(loss / len(group))
                loss_sum += loss.detach() / len(group)
                window.samples += len(idx) * world
            grad_norm = (
                acc.clip_grad_norm_(model.parameters(), cfg.max_grad_norm) if cfg.max_grad_norm > 0 else None
            )
            optimizer.step()
            if not getattr(optimizer, "step_was_skipped", False):
                scheduler.step()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            window.add(loss_sum, grad_norm)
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
                _save_resume(
                    acc,
                    run,
                    dict(state, global_step=step, epoch=epoch, micro_done=micro_done),
                    log,
                    scheduler,
                )
                window.restart()
            if crash_at and step == crash_at:
                os.kill(os.getpid(), signal.SIGKILL)
            fault_point(f"train-step:{run.name}:{step}")  # a testing hook (rosa.faults)
        else:
            # A complete epoch: validate, keep a policy checkpoint, and mark the next epoch's start as resumable.
            _end_of_epoch(acc, cfg, run, adapter, model, processor, data, log, step, epoch, n_epochs)
            if epoch + 1 < n_epochs:
                _save_resume(
                    acc, run, dict(state, global_step=step, epoch=epoch + 1, micro_done=0), log, scheduler
                )
            window.restart()
            continue
        # max_steps reached mid-epoch.
        _validate_and_log(acc, cfg, adapter, model, processor, data, log, step, epoch)
        break

    if bar is not None:
        bar.close()
    if tower_cache is not None:
        c = tower_cache.summary()
        _say(acc, f"frozen-tower cache: {c['images']} images, {c['hits']} hits, {c['misses']} computed")
        tower_cache.detach()
    _save_checkpoint(acc, run / FINAL_DIR, adapter, model, processor, run)
    acc.wait_for_everyone()
    if acc.is_main_process:
        shutil.rmtree(run / RESUME_DIR, ignore_errors=True)
    log.close()
    acc.end_training()
    _say(acc, f"done: {run / FINAL_DIR}")
    return run


def _check_load_in(cfg: TrainConfig) -> None:
    """Refuse ``load_in`` 8bit/4bit where it cannot work: no CUDA GPU or bitsandbytes, or no pretrained LM to
    quantise (a tiny preset builds its LM from config; a rosa checkpoint loads unquantised)."""
    if cfg.load_in == "full":
        return
    from rosa.model.memory import check_load_in
    from rosa.train.adapters import _is_rosa_start

    check_load_in(cfg.load_in, cfg.lora)
    if cfg.init is not None and _is_rosa_start(cfg.init):
        raise ValueError(
            f"load_in {cfg.load_in}: --init {cfg.init} is a rosa checkpoint, which loads unquantised; expected "
            "a LLaVA-family model (hub id or save_pretrained directory) or a preset with a pretrained LM"
        )
    if cfg.init is None:
        mc = adapter_for(cfg).model_config(cfg)  # the preset with TrainConfig.extra applied
        if not (mc.lm_id or mc.llava_id):
            raise ValueError(
                f"load_in {cfg.load_in}: preset {cfg.preset!r} builds its LM from config, so there are no "
                "pretrained weights to quantise; expected a preset with lm_id or llava_id"
            )


# --------------------------------------------------------------------------- run directory


_PATH_FIELDS = ("data", "states", "init")


def _resolved_paths(d: dict[str, Any], base: Path | None = None) -> dict[str, Any]:
    """The path-valued config fields as absolute paths (``init`` only when it names an existing path: it may
    also name a pretrain recipe)."""
    base = Path.cwd() if base is None else base

    def absolute(p: str) -> str:
        return str((base / p).resolve()) if not Path(p).is_absolute() else str(Path(p).resolve())

    out: dict[str, Any] = {}
    for k in _PATH_FIELDS:
        v = d.get(k)
        if isinstance(v, (list, tuple)):
            out[k] = [absolute(str(p)) for p in v]
        elif isinstance(v, str) and (base / v).exists():
            out[k] = absolute(v)
        else:
            out[k] = v
    return out


def _comparable(d: dict[str, Any], paths: dict[str, Any] | None = None) -> dict[str, Any]:
    """The config fields that decide a run. A field missing from a run started before it existed counts as its
    default (what that run used), so such a run still resumes. ``out`` never counts (the run directory is the
    one being compared, however it is spelled) and path fields count as the absolute ``paths``."""
    defaults = {
        f.name: json.loads(json.dumps(f.default))
        for f in dataclasses.fields(TrainConfig)
        if f.default is not dataclasses.MISSING
    }
    merged = {**defaults, **d, **(paths if paths is not None else _resolved_paths(d))}
    return {k: v for k, v in merged.items() if k not in _VOLATILE and k != "out"}


def _is_own_temp(p: Path, foreign_ok: tuple[str, ...]) -> bool:
    """A temp copy (rosa.atomic's ``.NAME.*.tmp``) of something this run writes (or its caller's ``foreign_ok``
    entries), left by a killed save. Others' (a ``rosa plot`` of the run) are left alone: they may be mid-write."""
    own = (RESUME_DIR, FINAL_DIR, CONFIG_FILE, DATA_FILE, LORA_BASE_DIR, "checkpoint-epoch-", *foreign_ok)
    return p.name.endswith(".tmp") and any(p.name.startswith(f".{n}") for n in own)


def _prepare_run_dir(run: Path, cfg: TrainConfig, overwrite: bool, foreign_ok: tuple[str, ...] = ()) -> None:
    if overwrite and run.exists():
        shutil.rmtree(run)
    if run.is_dir():
        # A killed save leaves its temp copy (a whole checkpoint, on a disk that may be full): no other trainer
        # writes this run, so it is garbage. A kill between the two renames of a resume save left the old state aside.
        for p in run.iterdir():
            if _is_own_temp(p, foreign_ok) and p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif _is_own_temp(p, foreign_ok):
                p.unlink(missing_ok=True)
        restore_interrupted(run / RESUME_DIR)
    if (run / CONFIG_FILE).is_file():
        summary = json.loads((run / CONFIG_FILE).read_text())
        old = summary.get("config", {})
        old_cmp = _comparable(old, summary.get("resolved", {}).get("paths"))
        new = json.loads(json.dumps(cfg.to_dict()))
        new_cmp = _comparable(new)
        diff = sorted(k for k in set(old_cmp) | set(new_cmp) if old_cmp.get(k) != new_cmp.get(k))
        if diff:
            shown = "; ".join(f"{k}: run has {old_cmp.get(k)!r}, now {new_cmp.get(k)!r}" for k in diff[:3])
            raise ValueError(
                f"{run}: holds a run started with a different config ({shown}). To resume it, rerun with the "
                f"settings recorded in {run / CONFIG_FILE}; to train this config, pick another --out. "
                "(--overwrite would delete that run and all its progress.)"
            )
    elif run.exists() and any(p.name not in foreign_ok for p in run.iterdir()):
        raise ValueError(
            f"{run}: exists and is not a training run; pick another --out "
            "(--overwrite would delete everything in it)"
        )
    run.mkdir(parents=True, exist_ok=True)


def _data_record(data: TrainingData, n_epochs: int) -> dict[str, Any]:
    t = data.table
    return {
        **data.provenance,
        "bounds": data.bounds.to_dict(),
        "counts_per_epoch": [data.counts(e) for e in range(n_epochs)],
        "val_episodes": sorted(
            {str(t.episode_keys[i]) for i in np.concatenate([data.val_actions, data.val_states])}
        ),
    }


# --------------------------------------------------------------------------- pieces of the loop


def _has_accelerator_device() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return torch.cuda.is_available() or bool(mps is not None and mps.is_available())


def _mixed_precision(choice: str) -> str:
    if choice != "auto":
        return choice
    # bf16 where the hardware has it; never on CPU (slow there, and it would change CPU results).
    return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "no"


def _resolve_lr(cfg: TrainConfig, model_info: dict[str, Any]) -> float:
    from rosa.train.config import PAPER_LR, TINY_FINETUNE_LR, TINY_RANDOM_INIT_LR

    if cfg.lr is not None:
        return float(cfg.lr)
    if model_info.get("pretrained_hub_weights"):
        return PAPER_LR
    return TINY_FINETUNE_LR if model_info.get("init") else TINY_RANDOM_INIT_LR


def _optimizer(model: torch.nn.Module, lr: float, cfg: TrainConfig) -> torch.optim.Optimizer:
    # As in HF Trainer (LLaVA): no weight decay on biases and norm weights; the tower may get its own lr.
    vision = _vision_parameter_ids(model)
    buckets: dict[tuple[bool, bool], list[torch.nn.Parameter]] = {}
    for p in model.parameters():
        if p.requires_grad:
            buckets.setdefault((id(p) in vision, p.ndim >= 2), []).append(p)
    groups = [
        {
            "params": ps,
            "weight_decay": cfg.weight_decay if decay else 0.0,
            "lr": lr * (cfg.vision_lr_scale if vision else 1.0),
        }
        for (vision, decay), ps in sorted(buckets.items())
    ]
    return torch.optim.AdamW(groups, lr=lr, betas=tuple(cfg.adam_betas))


def _vision_parameter_ids(model: torch.nn.Module) -> set[int]:
    """The vision encoder's parameters: its VLM family's (rosa.model.families; the projector excluded even where
    it lives inside the encoder), or, for another model, those named ``vision_tower``."""
    from rosa.model.families import family_of

    inner = model.get_base_model() if hasattr(model, "get_base_model") else model
    try:
        family = family_of(inner)
    except ValueError:
        return {id(p) for name, p in model.named_parameters() if "vision_tower" in name}
    return {id(p) for p in family.vision_parameters(inner)}


def _micro_batches_per_epoch(data: TrainingData, cfg: TrainConfig, world: int) -> int:
    n = len(data.epoch_indices(0))
    if n == 0:
        raise ValueError("no training samples after the validation split; lower --val-fraction")
    return math.ceil(math.ceil(n / world) / cfg.batch_size)


def _shard(order: np.ndarray, world: int, rank: int, batch_size: int) -> list[np.ndarray]:
    """This rank's micro-batches of one epoch. Padded by wrap-around so every rank runs the same count."""
    per_rank = math.ceil(len(order) / world)
    if per_rank * world > len(order):
        order = np.concatenate([order, order[: per_rank * world - len(order)]])
    mine = order[rank::world]
    return [mine[i : i + batch_size] for i in range(0, len(mine), batch_size)]


def _to_device(batch: dict[str, Any], device: torch.device, dtype: torch.dtype) -> dict[str, Any]:
    out = {}
    for k, v in batch.items():
        if torch.is_tensor(v):
            v = v.to(device, dtype=dtype if k == "pixel_values" else None, non_blocking=True)
        out[k] = v
    return out


class _Window:
    """Loss and throughput over the steps since the last log line."""

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        self.samples = 0
        self.loss = None
        self.grad = None
        self.steps = 0

    def add(self, loss: torch.Tensor, grad_norm) -> None:
        self.loss = loss if self.loss is None else self.loss + loss
        if grad_norm is not None:
            g = torch.as_tensor(grad_norm, dtype=torch.float32).detach()
            self.grad = g if self.grad is None else torch.maximum(self.grad, g)
        self.steps += 1

    def flush(self, acc, step: int, epoch: float, lr: float) -> dict[str, Any]:
        loss = acc.reduce(self.loss / self.steps, reduction="mean").item()
        dt = max(time.perf_counter() - self.t0, 1e-9)
        cpu = max(time.process_time() - self.c0, 1e-9)
        rec = {
            "step": step,
            "epoch": round(epoch, 4),
            "loss": loss,
            "lr": lr,
            "samples_per_s": self.samples / dt,
            # Per CPU-second of this process (all its threads): robust to other load on a shared machine.
            "samples_per_cpu_s": self.samples / cpu,
        }
        if self.grad is not None:
            rec["grad_norm_max"] = float(self.grad)
        self.restart()
        return rec


def _check_trackers(names: tuple[str, ...]) -> tuple[str, ...]:
    """The trackers, each importable (a clear error naming the missing package otherwise)."""
    import importlib.util

    for name in names:
        package = _TRACKER_PACKAGES[name]
        if importlib.util.find_spec(package) is None:
            raise ImportError(
                f"--report-to {name}: the {package!r} package is not installed; "
                f"pip install {package} (or rosa-vla[tracking]), or pick another tracker"
            )
    return names


def _tracker_kwargs(run: Path) -> dict[str, dict[str, Any]]:
    # One tracker run per rosa run, named after its directory; wandb keeps its (offline) files in the run.
    return {"wandb": {"name": run.name, "dir": str(run)}, "trackio": {"name": run.name}}


def _flat_scalars(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested summary as ``a/b`` keys with int/float/str/bool values (what every tracker's config takes)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat_scalars(v, f"{key}/"))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = json.dumps(v)
    return out


class _MetricsLog:
    """RUN/metrics.jsonl, append-only. On resume it is cut back to the length it had at the saved state.

    With ``trackers`` (the Accelerator, whose trackers are started) every record with a step is also logged
    there: training records as ``train/<name>``, validation as ``val/<kind>/<name>``."""

    def __init__(self, path: Path, main: bool, offset: int, trackers: Any = None) -> None:
        self.path, self.main = path, main
        self.f = None
        self.trackers = trackers
        if not main:
            return
        with names_disk_full(path):
            if path.exists():
                with open(path, "r+b") as f:
                    f.truncate(offset)
            # Unbuffered: a write that fails on a full disk leaves no buffered tail to fail again at exit.
            self.f = open(path, "ab", buffering=0)  # noqa: SIM115 (kept open for the whole run)

    def write(self, rec: dict[str, Any]) -> None:
        if self.f is None:
            return
        line = memoryview((json.dumps(rec) + "\n").encode())
        with names_disk_full(self.path):  # a line torn by a full disk is cut off on resume (``offset``)
            while line:
                line = line[self.f.write(line) :]
        if self.trackers is not None and "step" in rec:
            group = "val" if rec.get("event") == "val" else "train"
            values = {
                f"{group}/{k}": v
                for k, v in rec.items()
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "step"
            }
            self.trackers.log(values, step=int(rec["step"]))

    def offset(self) -> int:
        return self.f.tell() if self.f is not None else 0

    def close(self) -> None:
        if self.f is not None:
            self.f.close()


SCHEDULER_FILE = "scheduler.json"


def _save_resume(acc, run: Path, state: dict[str, Any], log: _MetricsLog, scheduler) -> None:
    """Optimizer, model, RNG states (accelerate save_state: safetensors and weights-only torch files), the
    scheduler and the position as JSON, as one atomic directory."""
    from accelerate.utils import broadcast_object_list

    with contextlib.ExitStack() as stack:
        tmp = [None]
        if acc.is_main_process:
            tmp = [str(stack.enter_context(atomic_dir(run / RESUME_DIR)))]
        if acc.num_processes > 1:
            tmp = broadcast_object_list(tmp)
        acc.save_state(tmp[0])  # every rank writes its own RNG state into the same directory
        if acc.is_main_process:
            atomic_write_json(Path(tmp[0]) / SCHEDULER_FILE, scheduler.state_dict())
            atomic_write_json(Path(tmp[0]) / "trainer_state.json", dict(state, metrics_offset=log.offset()))
        acc.wait_for_everyone()
    acc.wait_for_everyone()


def load_resume_state(acc, directory: Path, scheduler) -> dict[str, Any]:
    """Load what :func:`_save_resume` wrote and return the position, never running code from the directory.

    accelerate loads the model from safetensors and the optimizer and RNG states with ``weights_only=True``
    (tensors, numbers and numpy arrays only); no object is registered with it, so it unpickles nothing else,
    and a ``custom_checkpoint_*.pkl`` is refused unopened. The scheduler comes from JSON. Anything that would
    need more than plain data is refused with a ValueError naming the file.
    """
    import pickle

    directory = Path(directory)
    aside = (
        f"if this run directory is yours and the file was damaged, move {directory} aside and rerun: the "
        "run restarts from its first step (its epoch checkpoints stay)"
    )
    legacy = sorted(p.name for p in directory.glob("custom_checkpoint_*.pkl"))
    if legacy:
        # Saved by an older rosa (scheduler registered with accelerate, which unpickles it with
        # weights_only=False), or planted: either way it is never opened.
        raise ValueError(
            f"{directory / legacy[0]}: a pickled object, which is never loaded (unpickling it could run code); "
            f"the scheduler's state is now kept in {SCHEDULER_FILE}. {aside}"
        )
    try:
        # accelerate swallows any failure to load the RNG states (the run would silently stop being
        # reproducible): load this rank's file first, the same weights-only way, so a failure is seen.
        from accelerate.utils.other import load as weights_only_load

        rng = directory / f"random_states_{acc.process_index}.pkl"
        if rng.is_file():
            weights_only_load(rng)
        acc.load_state(str(directory))
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, KeyError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if isinstance(e, pickle.UnpicklingError) or "weights_only" in str(e).lower():
            raise ValueError(
                f"{directory}: holds a pickled object that is not plain tensors or numbers ({first}); refusing to "
                f"load it, since unpickling it could run code. {aside}"
            ) from None
        raise ValueError(f"{directory}: the saved training state cannot be read ({first}); {aside}") from None
    try:
        scheduler.load_state_dict(json.loads((directory / SCHEDULER_FILE).read_text()))
        state = json.loads((directory / "trainer_state.json").read_text())
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as e:
        raise ValueError(
            f"{directory}: the saved scheduler or position cannot be read ({e}); {aside}"
        ) from None
    for k in ("global_step", "epoch", "micro_done", "metrics_offset"):
        if not isinstance(state.get(k), int) or state[k] < 0:
            raise ValueError(f"{directory / 'trainer_state.json'}: {k}: expected an integer >= 0; {aside}")
    return state


def _save_checkpoint(acc, path: Path, adapter: ModelAdapter, model, processor, run: Path) -> None:
    """A self-contained policy: the model stage's save (weights, tokenizer, bounds, prompt) + config + data."""
    from accelerate.utils import DistributedType

    sharded = acc.distributed_type in (DistributedType.FSDP, DistributedType.DEEPSPEED)
    state_dict = acc.get_state_dict(model) if sharded else None  # a collective: every rank gathers
    if acc.is_main_process:
        extra = {name: json.loads((run / name).read_text()) for name in (CONFIG_FILE, DATA_FILE)}
        adapter.save(acc.unwrap_model(model), processor, path, extra, state_dict)
    acc.wait_for_everyone()


def _end_of_epoch(acc, cfg, run, adapter, model, processor, data, log, step, epoch, n_epochs) -> None:
    every = math.ceil(n_epochs / MAX_VALIDATIONS)
    if (epoch + 1) % every == 0 or epoch + 1 == n_epochs:
        _validate_and_log(acc, cfg, adapter, model, processor, data, log, step, epoch + 1)
    if cfg.save_epoch_checkpoints:
        _save_checkpoint(acc, run / epoch_dir(epoch + 1), adapter, model, processor, run)


@torch.no_grad()
def _validate_and_log(acc, cfg, adapter, model, processor, data, log, step, epoch) -> None:
    res = validate(acc, cfg, adapter, model, processor, data)
    if res:
        log.write({"event": "val", "step": step, "epoch": epoch, **res})
        parts = [f"val step {step}:"]
        for kind in dict.fromkeys(k.split("/")[0] for k in res):
            if f"{kind}/pos_err_m" in res:
                parts.append(f"{kind} pos err {100 * res[f'{kind}/pos_err_m']:.2f} cm;")
            elif f"{kind}/token_acc" in res:
                parts.append(f"{kind} token acc {res[f'{kind}/token_acc']:.3f};")
        _say(acc, " ".join(parts))


@torch.no_grad()
def validate(
    acc, cfg: TrainConfig, adapter: ModelAdapter, model, processor, data: TrainingData
) -> dict[str, Any]:
    """Held-out metrics per kind, flattened as ``action/<name>`` and ``state/<name>`` (see rosa.train.metrics)."""
    was_training = model.training
    model.eval()
    out: dict[str, Any] = {}
    world, rank = acc.num_processes, acc.process_index
    dtype = next(acc.unwrap_model(model).parameters()).dtype
    from accelerate.utils import DistributedType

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
            batch = _to_device(processor(rows), acc.device, dtype)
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


def _progress(acc, cfg: TrainConfig, total: int, initial: int):
    if not (cfg.progress and acc.is_main_process):
        return None
    from rosa.progress import progress_bar

    return progress_bar(total=total, initial=initial, desc="train", unit="step", dynamic_ncols=True)


def _say(acc, msg: str) -> None:
    if acc.is_main_process:
        from tqdm.auto import tqdm

        tqdm.write(msg)
