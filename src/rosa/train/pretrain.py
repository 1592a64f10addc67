"""``rosa pretrain`` end to end: generate (or reuse) the VQA set, run phase 1 and phase 2, score the *where* answers.

The stage's parts live in :mod:`rosa.pretrain`, below the trainer; phase 2 is an ordinary run of the rosa
trainer (:func:`rosa.train.train`) and the final check decodes through the policy, so the run that joins them
sits here, above both.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rosa.atomic import atomic_write_json
from rosa.model import get_preset
from rosa.pretrain.adapter import VQAAdapter
from rosa.pretrain.config import PretrainConfig
from rosa.pretrain.dataset import load_vqa
from rosa.pretrain.tower_phase import TOWER_METRICS
from rosa.pretrain.vqa import generate_vqa
from rosa.provenance import provenance
from rosa.train.config import TrainConfig
from rosa.train.loop import train
from rosa.train.where_eval import WHERE_METRICS, where_errors

DATA_DIR = "data"


def pretrain(cfg: PretrainConfig) -> Path:
    """Generate (or reuse) the VQA set under ``cfg.out/data`` and train ``cfg.out`` on it; returns the
    checkpoint directory ``cfg.out/final``."""
    mcfg = get_preset(cfg.preset)
    out = Path(cfg.out)
    data_dir = generate_vqa(out / DATA_DIR, cfg.data_plan(mcfg.image_size), cfg.workers, cfg.progress)
    data = load_vqa(data_dir, cfg.seed, cfg.val_fraction)
    adapter = VQAAdapter(data.table.instructions, data.table.answers, cfg)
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
