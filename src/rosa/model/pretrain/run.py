"""``rosa pretrain``: generate (or reuse) the VQA set, run phase 1 and phase 2, score the *where* answers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rosa.atomic import atomic_write_json
from rosa.model.pretrain.adapter import _VQAAdapter
from rosa.model.pretrain.config import PretrainConfig
from rosa.model.pretrain.dataset import load_vqa
from rosa.model.pretrain.tower_phase import TOWER_METRICS
from rosa.model.pretrain.vqa import generate_vqa
from rosa.model.pretrain.where_eval import WHERE_METRICS, where_errors
from rosa.provenance import provenance

DATA_DIR = "data"


def pretrain(cfg: PretrainConfig) -> Path:
    """Generate (or reuse) the VQA set under ``cfg.out/data`` and train ``cfg.out`` on it; returns the
    checkpoint directory ``cfg.out/final``."""
    from rosa.model import get_preset
    from rosa.train import TrainConfig, train

    mcfg = get_preset(cfg.preset)
    out = Path(cfg.out)
    data_dir = generate_vqa(out / DATA_DIR, cfg.data_plan(mcfg.image_size), cfg.workers, cfg.progress)
    data = load_vqa(data_dir, cfg.seed, cfg.val_fraction)
    adapter = _VQAAdapter(data.table.instructions, data.table.answers, cfg)
    tcfg = TrainConfig(
        data=(str(data_dir),),
        out=str(out),
        preset=cfg.preset,
        epochs=cfg.epochs,
        max_steps=cfg.max_steps,
        lr=cfg.lr,
        bin_sigma=0.0,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        val_fraction=cfg.val_fraction,
        save_epoch_checkpoints=False,
        progress=cfg.progress,
    )
    atomic_write_json(
        out / "pretrain_config.json", {"config": dataclasses.asdict(cfg), "provenance": provenance()}
    )
    train(
        tcfg,
        data=data,
        adapter=adapter,
        foreign_ok=(DATA_DIR, "pretrain_config.json", TOWER_METRICS, WHERE_METRICS),
    )
    atomic_write_json(
        out / WHERE_METRICS, {"metrics": where_errors(out / "final", data), "provenance": provenance()}
    )
    return out / "final"
