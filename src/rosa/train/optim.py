"""The optimizer and its schedule: the learning rate a run resolves to, AdamW's parameter groups, warmup + cosine."""

from __future__ import annotations

import math
from typing import Any

import torch
from transformers import get_cosine_schedule_with_warmup

from rosa.model.families import family_of
from rosa.train.config import PAPER_LR, TINY_FINETUNE_LR, TINY_RANDOM_INIT_LR, TrainConfig


def resolve_lr(cfg: TrainConfig, model_info: dict[str, Any]) -> float:
    if cfg.lr is not None:
        return float(cfg.lr)
    if model_info.get("pretrained_hub_weights"):
        return PAPER_LR
    return TINY_FINETUNE_LR if model_info.get("init") else TINY_RANDOM_INIT_LR


def build_optimizer(model: torch.nn.Module, lr: float, cfg: TrainConfig) -> torch.optim.Optimizer:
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
    inner = model.get_base_model() if hasattr(model, "get_base_model") else model
    try:
        family = family_of(inner)
    except ValueError:
        return {id(p) for name, p in model.named_parameters() if "vision_tower" in name}
    return {id(p) for p in family.vision_parameters(inner)}


def cosine_schedule(optimizer: torch.optim.Optimizer, cfg: TrainConfig, total_steps: int) -> Any:
    """Linear warmup over ``warmup_ratio`` of the steps, then cosine decay to zero at ``total_steps``."""
    return get_cosine_schedule_with_warmup(optimizer, warmup_steps(cfg, total_steps), total_steps)


def warmup_steps(cfg: TrainConfig, total_steps: int) -> int:
    return math.ceil(cfg.warmup_ratio * total_steps)
