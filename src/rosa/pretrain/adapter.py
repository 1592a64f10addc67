"""Phase 2 through the rosa trainer: the adapter that builds the tiny VLA with the VQA words (after phase 1)
and validates by answer-token accuracy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from rosa.atomic import atomic_write_json
from rosa.model import build_vla, get_preset, save_model
from rosa.pretrain.config import PretrainConfig
from rosa.pretrain.dataset import PLACEHOLDER_BOUNDS, VQACollator
from rosa.pretrain.tower_phase import TOWER_METRICS, pretrain_tower
from rosa.pretrain.vqa import WHERE_TEXT_CORPUS, where_form
from rosa.provenance import provenance

# The trainer's resume position (rosa.train.run_dir.RESUME_DIR, one layer up): when it exists the trainer resumes
# or refuses, never starts afresh, so the tower phase 1 trained is already in the state it loads.
RESUME_POSITION = ("resume", "trainer_state.json")


class VQAAdapter:
    """Builds the tiny VLA with a tokenizer that knows the VQA words (after phase 1 has trained its tower);
    validates by answer-token accuracy."""

    arch = "llava"

    def __init__(self, questions: list[str], answers: list[str], pcfg: PretrainConfig | None = None) -> None:
        corpus = set(questions) | {a for a in answers if "<act_" not in a}
        # Text where answers: every per-cent number becomes a whole token, not only those the scenes happen to
        # hold. Only then, so a "tokens" set keeps its tokenizer (and the bundled VLMs their recipe's model).
        if any(where_form(a) == "text" for a in answers):
            corpus |= set(WHERE_TEXT_CORPUS)
        self.corpus = sorted(corpus)
        self.pcfg = pcfg
        self.tower_metrics: dict[str, Any] | None = None
        self.tower_state: dict[str, torch.Tensor] | None = None  # phase-1 tower weights, for checks

    def build(self, cfg, data):
        mcfg = get_preset(cfg.preset)
        if mcfg.arch != "llava" or mcfg.pretrained:
            raise ValueError(
                f"pretrain: expected a tiny VLA preset (xs, s, xs-clip, xs-vit), got {cfg.preset!r}"
            )
        model, processor = build_vla(mcfg, PLACEHOLDER_BOUNDS, self.corpus)
        p = self.pcfg
        if p is not None and p.tower_steps > 0:
            self.tower_metrics = _phase1_resumed(Path(p.out))
        if p is not None and p.tower_steps > 0 and self.tower_metrics is None:
            tower = model.model.vision_tower  # trained in place: phase 2 starts from exactly these weights
            self.tower_metrics = pretrain_tower(
                tower, processor, data, p.tower_steps, p.tower_lr, p.tower_batch_size, p.seed, p.progress,
                model.config.vision_feature_layer, model.config.vision_feature_select_strategy,
            )  # fmt: skip
            self.tower_state = {k: v.detach().clone() for k, v in tower.state_dict().items()}
            atomic_write_json(
                Path(p.out) / TOWER_METRICS, {"metrics": self.tower_metrics, "provenance": provenance()}
            )
        info = {"preset": cfg.preset, "init": None, "pretrained_hub_weights": False}
        if self.tower_metrics is not None:
            info["tower_pretrain"] = self.tower_metrics
        info["parameters"] = int(sum(p.numel() for p in model.parameters()))
        info["trainable_parameters"] = info["parameters"]
        return model, VQACollator(processor), info

    def save(self, model, collator, path, extra, state_dict=None) -> None:
        save_model(model, collator.processor, path, extra=extra)

    def loss_fn(self, collator, bin_sigma: float, token_noise: float = 0.0):
        # The VQA answers (words, and *where* bins) keep one-hot CE and clean inputs: the bundled VLM's recipe was
        # measured so.
        return lambda model, batch: model(**batch).loss

    def accumulate(self, acc, collator, outputs, batch, targets, keep, **_) -> None:
        lg, lb = outputs.logits.float()[:, :-1], batch["labels"][:, 1:]
        sup = lb != -100
        ce = F.cross_entropy(lg.transpose(1, 2), lb.clamp(min=0), reduction="none") * sup
        per_sample = (ce.sum(1) / sup.sum(1).clamp(min=1)).cpu().numpy()
        correct = ((lg.argmax(-1) == lb) & sup).sum(1).cpu().numpy()
        exact = (((lg.argmax(-1) == lb) | ~sup).all(1)).cpu().numpy()
        acc.loss_sum += float(per_sample[keep].sum())
        acc.loss_batches += len(keep)
        acc.tok_correct += int(correct[keep].sum())
        acc.tok_total += int(sup.sum(1).cpu().numpy()[keep].sum())
        acc.exact_correct += int(exact[keep].sum())
        acc.n += len(keep)


def _phase1_resumed(out: Path) -> dict[str, Any] | None:
    """Phase 1's recorded metrics when a killed run resumes past it (its tower weights then come from the resume
    state, so phase 1 is not redone); None when phase 1 must run (a fresh run, or no readable record)."""
    if not Path(out, *RESUME_POSITION).is_file():
        return None
    try:
        metrics = json.loads((out / TOWER_METRICS).read_text())["metrics"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return metrics if isinstance(metrics, dict) else None
