"""Phase 1: the vision tower alone, trained by direct regression of the named object's image position.

A keypoint tower answers through :class:`TowerRegressor`, a ViT (patch-token) tower through :class:`PatchRegressor`;
:func:`regressor_for` picks by the tower's kind."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from rosa.data.table import mix_seed
from rosa.pretrain.dataset import VQAData, where_rows
from rosa.progress import progress_bar

TOWER_METRICS = "tower_pretrain.json"


class TowerRegressor(nn.Module):
    """Phase-1 model: the VLA's vision tower + a head reading the named object's (u, v) off its tokens.

    The object's name is a query that attends over the K output tokens, and the answer is the attention-weighted
    mean of the keypoints' own ``(x, y)``. To answer, some keypoint must sit on the object and its token must say
    which object it is -- the object-centric tokens a causal LM can read with one attention head (instruction
    word -> token -> its coordinates). The earlier head, an MLP on the flattened tokens, localised to ~6 px and
    spread positions over many tokens, which the LM then failed to decode
    (docs/research/2026-12-15-tiny-vlm-pretraining.md).
    """

    def __init__(self, tower: nn.Module, names: list[str]) -> None:
        super().__init__()
        self.tower = tower
        self.names = {n: i for i, n in enumerate(sorted(set(names)))}
        d = tower.config.hidden_size
        self.name_embed = nn.Embedding(len(self.names), d)
        self.key = nn.Linear(d, d)

    def forward(self, pixel_values: torch.Tensor, names: list[str]) -> torch.Tensor:
        ids = torch.tensor([self.names[n] for n in names], device=pixel_values.device)
        xy, pooled = self.tower.keypoints(pixel_values)
        _, tokens = self.tower.embed_keypoints(xy, pooled)
        q = self.name_embed(ids)  # (B, D)
        att = torch.softmax((self.key(tokens) @ q.unsqueeze(-1)).squeeze(-1) / q.shape[-1] ** 0.5, dim=-1)
        return (att.unsqueeze(-1) * xy).sum(1)  # (B, 2) in [-1, 1], like the targets


class PatchRegressor(nn.Module):
    """Phase-1 model for a ViT tower: the object's name attends over the patch tokens that LLaVA hands its projector
    (hidden layer ``feature_layer``; the CLS token, which has no position, left out whatever the strategy), and the
    answer is the attended patches' centres, each moved within its patch by an offset read off its own token.

    The analogue of :class:`TowerRegressor` for patch tokens: to answer, the object's patches must say which object
    they show, and where in the patch it sits -- what a causal LM can then read with one attention head. Patch
    positions come only from the ViT's one positional code, which every object's position shares.
    """

    def __init__(self, tower: nn.Module, names: list[str], feature_layer: int, strategy: str) -> None:
        super().__init__()
        if strategy not in ("default", "full"):
            raise ValueError(f"PatchRegressor: strategy must be 'default' or 'full', got {strategy!r}")
        self.tower, self.feature_layer, self.strategy = tower, feature_layer, strategy
        self.names = {n: i for i, n in enumerate(sorted(set(names)))}
        c = tower.config
        grid = int(c.image_size) // int(c.patch_size)
        centres = (torch.arange(grid, dtype=torch.float32) + 0.5) / grid * 2 - 1
        gy, gx = torch.meshgrid(centres, centres, indexing="ij")  # patches row by row, as the ViT orders them
        self.register_buffer("centres", torch.stack([gx.flatten(), gy.flatten()], -1), persistent=False)
        self.half_patch = 1.0 / grid
        d = c.hidden_size
        self.name_embed = nn.Embedding(len(self.names), d)
        self.key = nn.Linear(d, d)
        self.offset = nn.Linear(d, 2)

    def patch_tokens(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """The patch tokens of the layer LLaVA passes to its projector, without CLS: ``(B, grid*grid, D)``."""
        out = self.tower(pixel_values=pixel_values, output_hidden_states=True)
        tokens = out.hidden_states[self.feature_layer]
        return tokens[:, 1:] if tokens.shape[1] == self.centres.shape[0] + 1 else tokens

    def forward(self, pixel_values: torch.Tensor, names: list[str]) -> torch.Tensor:
        ids = torch.tensor([self.names[n] for n in names], device=pixel_values.device)
        tokens = self.patch_tokens(pixel_values)
        q = self.name_embed(ids)
        att = torch.softmax((self.key(tokens) @ q.unsqueeze(-1)).squeeze(-1) / q.shape[-1] ** 0.5, dim=-1)
        xy = self.centres + torch.tanh(self.offset(tokens)) * self.half_patch
        return (att.unsqueeze(-1) * xy).sum(1)  # (B, 2) in [-1, 1], like the targets


def regressor_for(
    tower: nn.Module, names: list[str], feature_layer: int = -1, strategy: str = "default"
) -> nn.Module:
    """The phase-1 model of ``tower``: :class:`TowerRegressor` for a keypoint tower, :class:`PatchRegressor` for a
    ViT (``feature_layer`` and ``strategy`` are the LLaVA config's ``vision_feature_*``)."""
    if hasattr(tower, "keypoints"):
        return TowerRegressor(tower, names)
    if hasattr(tower.config, "patch_size"):
        return PatchRegressor(tower, names, feature_layer, strategy)
    raise ValueError(
        f"pretrain: phase 1 has no head for a {type(tower).__name__} tower (keypoint or ViT expected)"
    )


def pretrain_tower(
    tower: nn.Module,
    processor,
    data: VQAData,
    steps: int,
    lr: float,
    batch_size: int,
    seed: int,
    progress: bool = True,
    feature_layer: int = -1,
    strategy: str = "default",
) -> dict[str, Any]:
    """Phase 1: train ``tower`` in place to regress the named object's image position; returns metrics
    (held-out mean/median pixel error, on the validation scenes, before and after)."""
    tr, tr_names, tr_uv = where_rows(data, data.train_actions)
    va, va_names, va_uv = where_rows(data, data.val_actions)
    if len(tr) == 0:
        raise ValueError("pretrain: phase 1 needs 'where' questions in the VQA training split; found none")
    net = regressor_for(tower, tr_names + va_names, feature_layer, strategy)
    size = float(processor.image.size)
    images = data.table.images
    dev = next(tower.parameters()).device

    def pixel_error() -> tuple[float, float] | None:
        if len(va) == 0:
            return None
        net.eval()
        preds = []
        with torch.no_grad():
            for s in range(0, len(va), 64):
                pix = processor.preprocess_images(images[torch.from_numpy(va[s : s + 64])]).to(dev)
                preds.append(net(pix, va_names[s : s + 64]).float().cpu().numpy())
        # [-1, 1] -> pixels
        e = np.linalg.norm((np.concatenate(preds) - va_uv) * size / 2, axis=1)
        return float(e.mean()), float(np.median(e))

    before = pixel_error()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=0.0)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps))
    )
    rng = np.random.default_rng(mix_seed(seed, 0x70E1))
    order: list[int] = []
    target = torch.from_numpy(tr_uv)
    losses = []
    net.train()
    for _ in progress_bar(range(steps), desc="tower pretrain", unit="step", disable=not progress):
        if len(order) < batch_size:
            order += rng.permutation(len(tr)).tolist()
        b, order = order[:batch_size], order[batch_size:]
        pix = processor.preprocess_images(images[torch.from_numpy(tr[b])]).to(dev)
        loss = torch.nn.functional.mse_loss(net(pix, [tr_names[i] for i in b]).float(), target[b].to(dev))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        net.train()
    after = pixel_error()
    return {
        "steps": steps,
        "train_where": len(tr),
        "val_where": len(va),
        "first_loss": losses[0] if losses else None,
        "last_loss": float(np.mean(losses[-10:])) if losses else None,
        "val_pixel_error_before": before,  # (mean, median) pixels at the tower's input size
        "val_pixel_error_after": after,
    }
