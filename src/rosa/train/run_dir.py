"""The run directory: its file names, the check that a rerun continues the same run, and what it records.

``RUN/train_config.json`` (the config, the resolved values, counts, provenance), ``RUN/data.json`` (the data's
provenance and split), ``RUN/metrics.jsonl``, ``RUN/checkpoint-epoch-{k}/`` and ``RUN/final/`` (each a
self-contained policy) and ``RUN/resume/`` (:mod:`rosa.train.resume`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import DistributedType

from rosa.atomic import restore_interrupted
from rosa.data.table import TrainingData
from rosa.provenance import provenance
from rosa.train.adapters import LORA_BASE_DIR, ModelAdapter
from rosa.train.config import TrainConfig

RESUME_DIR = "resume"
FINAL_DIR = "final"
METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "train_config.json"
DATA_FILE = "data.json"

# Config fields that may differ between a killed run and its restart without changing the result
# (gradient checkpointing recomputes the same activations: a run that ran out of memory can resume with it).
_VOLATILE = ("progress", "tensorboard", "report_to", "gradient_checkpointing", "save_epoch_checkpoints")


def epoch_dir(k: int) -> str:
    return f"checkpoint-epoch-{k}"


_PATH_FIELDS = ("data", "states", "init")


def resolved_paths(d: dict[str, Any], base: Path | None = None) -> dict[str, Any]:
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


def comparable(d: dict[str, Any], paths: dict[str, Any] | None = None) -> dict[str, Any]:
    """The config fields that decide a run. A field missing from a run started before it existed counts as its
    default (what that run used), so such a run still resumes. ``out`` never counts (the run directory is the
    one being compared, however it is spelled) and path fields count as the absolute ``paths``."""
    defaults = {
        f.name: json.loads(json.dumps(f.default))
        for f in dataclasses.fields(TrainConfig)
        if f.default is not dataclasses.MISSING
    }
    merged = {**defaults, **d, **(paths if paths is not None else resolved_paths(d))}
    merged["init"] = _bundled_name(merged.get("init"))
    return {k: v for k, v in merged.items() if k not in _VOLATILE and k != "out"}


def _bundled_name(init: Any) -> Any:
    """A bundled VLM's directory in any checkout or install (``.../rosa/model/bundled/<name>/final``) as
    ``bundled:<name>``, so a run started from it resumes after the checkout moved; anything else as it is."""
    if not isinstance(init, str):
        return init
    parts = Path(init).parts
    if len(parts) >= 5 and parts[-1] == "final" and parts[-5:-2] == ("rosa", "model", "bundled"):
        return f"bundled:{parts[-2]}"
    return init


def _is_own_temp(p: Path, foreign_ok: tuple[str, ...]) -> bool:
    """A temp copy (rosa.atomic's ``.NAME.*.tmp``) of something this run writes (or its caller's ``foreign_ok``
    entries), left by a killed save. Others' (a ``rosa plot`` of the run) are left alone: they may be mid-write."""
    own = (RESUME_DIR, FINAL_DIR, CONFIG_FILE, DATA_FILE, LORA_BASE_DIR, "checkpoint-epoch-", *foreign_ok)
    return p.name.endswith(".tmp") and any(p.name.startswith(f".{n}") for n in own)


def prepare_run_dir(run: Path, cfg: TrainConfig, overwrite: bool, foreign_ok: tuple[str, ...] = ()) -> None:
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
        old_cmp = comparable(old, summary.get("resolved", {}).get("paths"))
        new = json.loads(json.dumps(cfg.to_dict()))
        new_cmp = comparable(new)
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


def data_record(data: TrainingData, n_epochs: int) -> dict[str, Any]:
    t = data.table
    return {
        **data.provenance,
        "bounds": data.bounds.to_dict(),
        "counts_per_epoch": [data.counts(e) for e in range(n_epochs)],
        "val_episodes": sorted(
            {str(t.episode_keys[i]) for i in np.concatenate([data.val_actions, data.val_states])}
        ),
    }


def save_checkpoint(acc: Accelerator, path: Path, adapter: ModelAdapter, model, processor, run: Path) -> None:
    """A self-contained policy: the model stage's save (weights, tokenizer, bounds, prompt) + config + data."""
    sharded = acc.distributed_type in (DistributedType.FSDP, DistributedType.DEEPSPEED)
    state_dict = acc.get_state_dict(model) if sharded else None  # a collective: every rank gathers
    if acc.is_main_process:
        extra = {name: json.loads((run / name).read_text()) for name in (CONFIG_FILE, DATA_FILE)}
        adapter.save(acc.unwrap_model(model), processor, path, extra, state_dict)
    acc.wait_for_everyone()


def run_summary(
    acc: Accelerator,
    cfg: TrainConfig,
    data: TrainingData,
    lr: float,
    model_info: dict[str, Any],
    steps_per_epoch: int,
    total_steps: int,
    n_epochs: int,
    tower_cache: bool,
) -> dict[str, Any]:
    """What ``train_config.json`` records: the config, the values it resolved to here, the counts, provenance."""
    world = acc.num_processes
    return {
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
            "tower_cache": tower_cache,
            # Float sums may round differently at another intra-op thread count: part of what reproduces a run.
            "torch_threads": torch.get_num_threads(),
            # The input paths as absolute paths: a resume compares these, however --data or --out is spelled.
            "paths": resolved_paths(cfg.to_dict()),
        },
        "counts": data.counts(0),
        "provenance": provenance(),
    }
