"""The VLA's training loss: next-token cross-entropy on the answer (7 action tokens + ``<eos>``), with optional
soft bin targets.

With ``sigma = 0`` this is exactly the paper's objective (one-hot next-token CE; LLaVA computes it from
``labels``). With ``sigma > 0`` each of the 6 pose-token labels becomes a discretised Gaussian over the 256 bin
tokens, centred on the true bin with a standard deviation of ``sigma`` bins (truncated at the ends and
renormalised); the gripper token and ``<eos>`` keep one-hot targets. It is still the cross-entropy of the model's
next-token distribution over the whole vocabulary, so mass outside the bin tokens is penalised as before.

Why: one-hot CE over 256 bins treats a bin one step off like one 200 steps off, and on a few hundred keyframes it
memorises the training bins instead of learning where things are. Soft targets alone cost the gripper token, which was being read off the exact
teacher-forced pose tokens; noise on those inputs (:func:`jitter_pose_inputs`, ``token_noise``) removes that.
Measurements: docs/research/2026-12-17-soft-bin-targets.md.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from rosa.core import GRIPPER_DIM
from rosa.model.tower import KeypointVisionModel, coordinate_grid

IGNORE = -100


def soft_bin_targets(bins: torch.Tensor, num_bins: int, sigma: float) -> torch.Tensor:
    """``(N,)`` bin indices -> ``(N, num_bins)`` target distributions (a truncated Gaussian of ``sigma`` bins)."""
    grid = torch.arange(num_bins, device=bins.device, dtype=torch.float32)
    logq = -0.5 * ((grid[None, :] - bins[:, None].float()) / sigma) ** 2
    return torch.softmax(logq, dim=-1)


def pose_positions(labels: torch.Tensor, action_ids: torch.Tensor) -> torch.Tensor:
    """``(B, T)`` bool: where ``labels`` (unshifted, ``-100`` = not supervised) hold one of an answer's first 6 bin
    tokens, the pose tokens (the 7th bin token is the gripper)."""
    is_bin = torch.isin(labels, action_ids.to(labels.device)) & (labels != IGNORE)
    return is_bin & (is_bin.cumsum(1) <= GRIPPER_DIM)


def jitter_pose_inputs(
    input_ids: torch.Tensor,
    labels: torch.Tensor,
    action_ids: torch.Tensor,
    std: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """A copy of ``input_ids`` whose teacher-forced pose tokens are moved by Gaussian noise of ``std`` bins
    (rounded, clamped to the bin range); the labels are not touched.

    Why: fed the true pose tokens, the tiny VLA reads the gripper token off their exact values instead of off
    the image. On the demo's 3 tasks (100 demos each, one-hot CE; 247 held-out keyframes) its gripper accuracy
    was 0.98 given the true 6 pose bins, 0.93 given its own greedy ones and 0.83 given the true bins moved by
    up to 8 (``benchmarks/diagnostics/decoding.py``). Any drift in its own pose tokens (soft targets make them drift more)
    then breaks the gripper. Trained with soft targets and noise of 8 bins, it scored 0.96 in all three cases.
    """
    ids = action_ids.to(input_ids.device)
    pose = pose_positions(labels, ids)  # labels are aligned with input_ids: the token itself sits there
    out = input_ids.clone()
    bins = torch.searchsorted(ids, input_ids[pose])
    noise = torch.randn(bins.shape, generator=generator, device=bins.device) * std
    moved = (bins + noise.round().long()).clamp(0, len(ids) - 1)
    out[pose] = ids[moved]
    return out


def answer_loss(
    logits: torch.Tensor, labels: torch.Tensor, action_ids: torch.Tensor, sigma: float
) -> torch.Tensor:
    """Mean next-token CE over the supervised positions (``labels != -100``), as LLaVA's own loss averages it.

    ``logits (B, T, V)`` and ``labels (B, T)`` are unshifted (position t predicts token t + 1); ``action_ids``
    are the bin tokens' ids in bin order. The soft targets cover the 6 pose tokens; the gripper token (the 7th
    bin token of an answer) is an open/close decision, not a quantity with near misses, and stays one-hot.
    Only the supervised rows are taken to float32, so a 150k-token vocabulary does not cost a float32 copy of
    the whole logits tensor.
    """
    lg, lb = logits[:, :-1], labels[:, 1:]
    sup = lb != IGNORE
    if sigma <= 0:
        return F.nll_loss(lg[sup].float().log_softmax(-1), lb[sup])
    ids = action_ids.to(lb.device)
    pose = pose_positions(lb, ids)
    rows = lg[sup].float().log_softmax(-1)  # (N, V)
    target = lb[sup]
    smooth = pose[sup]
    loss = torch.empty(len(target), device=rows.device, dtype=rows.dtype)
    hard = ~smooth
    if hard.any():
        loss[hard] = -rows[hard].gather(1, target[hard, None]).squeeze(1)
    if smooth.any():
        bins = torch.searchsorted(ids, target[smooth])
        q = soft_bin_targets(bins, len(ids), sigma)
        loss[smooth] = -(q * rows[smooth][:, ids]).sum(-1)
    return loss.mean()


# --------------------------------------------------------------------------- TCP heatmap (an option, not the paper's)
TCP_KEYS = ("tcp_uv", "tcp_valid")


def tcp_pixels(targets: np.ndarray, camera: np.ndarray, image_size: int) -> np.ndarray:
    """``(N, 2)`` image coordinates in ``[-1, 1]`` (x = column, y = row; pixel edges at -1 and 1, as
    :func:`rosa.model.tower.coordinate_grid` and ``grid_sample(align_corners=False)`` have them) of the TCP
    positions ``targets[:, :3]`` through the ``(3, 4)`` camera matrix of a ``image_size`` px render."""
    p = np.asarray(targets, dtype=np.float64)[:, :3]
    h = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ np.asarray(camera, dtype=np.float64).T
    uv = h[:, :2] / h[:, 2:3]
    return (uv / float(image_size) * 2.0 - 1.0).astype(np.float32)


def heatmap_loss(logits: torch.Tensor, uv: torch.Tensor, valid: torch.Tensor, sigma_cells: float = 1.0):
    """Cross-entropy of the ``(B, h, w)`` location logits against a Gaussian (``sigma_cells`` map cells) around
    ``uv (B, 2)`` in ``[-1, 1]``, over the rows where ``valid``; 0 (still part of the graph) when none is."""
    b, h, w = logits.shape
    grid = coordinate_grid(h, w, logits.device, torch.float32).flatten(1)  # (2, h*w)
    d2 = ((grid[None] - uv.float()[:, :, None]) ** 2).sum(1)  # (B, h*w)
    q = torch.softmax(-0.5 * d2 / (sigma_cells * 2.0 / h) ** 2, dim=-1)
    ce = -(q * logits.float().flatten(1).log_softmax(-1)).sum(-1)
    m = valid.to(ce.dtype)
    return (ce * m).sum() / m.sum().clamp(min=1.0)


def with_tcp_heatmap(loss_fn, weight: float):
    """``loss_fn`` plus ``weight`` x :func:`heatmap_loss` on the model's fovea (its ``last_fovea_logits`` of this
    forward pass), the labels taken out of the batch (``tcp_uv``, ``tcp_valid``) before the model sees it."""

    def loss(model: torch.nn.Module, batch: dict) -> torch.Tensor:
        batch = dict(batch)
        uv, valid = (batch.pop(k) for k in TCP_KEYS)
        towers = [m for m in model.modules() if isinstance(m, KeypointVisionModel) and m.config.fovea_tokens]
        if len(towers) != 1:
            raise ValueError(f"tcp_heatmap_weight: expected one tower with a fovea, found {len(towers)}")
        tower = towers[0]
        tower.keep_fovea_logits = True
        main = loss_fn(model, batch)
        logits, tower.last_fovea_logits = tower.last_fovea_logits, None
        return main + weight * heatmap_loss(logits, uv, valid)

    return loss
