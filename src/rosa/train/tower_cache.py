"""Reuse a frozen vision tower's features across a training run.

Why: with the tower frozen (``rosa demo``'s default) every epoch recomputes the same features of the same
images: ``benchmarks/train.py --freeze-vision`` runs 1.2-1.3x faster with the cache (xs, CPU). The cache keys each
image by its pixel bytes, so it returns exactly what the tower would for any image, validation's included, and
it is only attached when the tower cannot change or draw at random: every parameter frozen, no active dropout.

It keeps only the hidden states LLaVA reads (``vision_feature_layer``): of a CLIP ViT-L's 25, one per image.
Past ``max_bytes`` new images are computed as usual and not kept.
"""

from __future__ import annotations

import hashlib
from typing import Any

import torch
from torch import nn
from transformers.modeling_outputs import BaseModelOutputWithPooling
from transformers.models.llava.modeling_llava import LlavaModel

DEFAULT_MAX_BYTES = 2 * 1024**3


class TowerCache:
    """Replaces ``tower.forward`` (an instance attribute: the module, its weights and checkpoints are unchanged)
    until :meth:`detach`."""

    def __init__(self, tower: nn.Module, layers: int | list[int], max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        self.tower = tower
        self.layers = [layers] if isinstance(layers, int) else [int(x) for x in layers]
        self.max_bytes = int(max_bytes)
        self.store: dict[bytes, tuple[torch.Tensor, ...]] = {}
        self.num_layers: int | None = None  # len(hidden_states), known after the first forward
        self.hits = 0
        self.misses = 0
        self.bytes = 0
        self._forward = tower.forward
        tower.forward = self.forward

    def detach(self) -> None:
        """Give the tower its own forward back and free the stored features."""
        if self.tower.__dict__.get("forward") == self.forward:
            del self.tower.forward
        self.store.clear()
        self.bytes = 0

    def summary(self) -> dict[str, Any]:
        return {"images": len(self.store), "hits": self.hits, "misses": self.misses, "bytes": self.bytes}

    @staticmethod
    def _keys(pixel_values: torch.Tensor) -> list[bytes]:
        raw = pixel_values.detach().cpu().contiguous()
        if raw.dtype in (
            torch.bfloat16,
            torch.float16,
        ):  # numpy has no bfloat16: hash the same bytes as int16
            raw = raw.view(torch.int16)
        return [hashlib.blake2b(img.numpy().tobytes(), digest_size=16).digest() for img in raw]

    def forward(self, pixel_values: torch.Tensor, *args: Any, **kwargs: Any) -> BaseModelOutputWithPooling:
        keys = self._keys(pixel_values)
        todo: list[int] = []  # the first position of each image not stored yet
        seen: set[bytes] = set()
        for i, k in enumerate(keys):
            if k not in self.store and k not in seen:
                seen.add(k)
                todo.append(i)
        fresh: dict[bytes, tuple[torch.Tensor, ...]] = {}
        if todo:
            with torch.no_grad():
                out = self._forward(pixel_values[todo], *args, **{**kwargs, "return_dict": True})
            if out.hidden_states is None:
                raise RuntimeError(
                    f"TowerCache: {type(self.tower).__name__} returned no hidden_states; LLaVA reads them, so the "
                    "cache cannot stand in for it"
                )
            self.num_layers = len(out.hidden_states)
            for j, i in enumerate(todo):
                # clone: a view would keep the whole batch's tensor alive, past what max_bytes counts
                fresh[keys[i]] = tuple(out.hidden_states[layer][j].detach().clone() for layer in self.layers)
        self.misses += len(todo)
        self.hits += len(keys) - len(todo)
        for k, feats in fresh.items():
            size = sum(t.numel() * t.element_size() for t in feats)
            if self.bytes + size <= self.max_bytes:
                self.store[k] = feats
                self.bytes += size
        assert self.num_layers is not None
        per_image = [self.store[k] if k in self.store else fresh[k] for k in keys]
        hidden: list[torch.Tensor | None] = [None] * self.num_layers
        for n, layer in enumerate(self.layers):
            hidden[layer] = torch.stack([feats[n] for feats in per_image])
        last = hidden[-1] if hidden[-1] is not None else hidden[self.layers[-1]]
        # Only the selected layers are filled: LLaVA's get_image_features reads hidden_states[vision_feature_layer].
        return BaseModelOutputWithPooling(last_hidden_state=last, hidden_states=tuple(hidden))


def attach_tower_cache(model: nn.Module, max_bytes: int = DEFAULT_MAX_BYTES) -> TowerCache | None:
    """A :class:`TowerCache` on ``model``'s LLaVA vision tower, or None where it would not be exact: no LLaVA
    (Image-BC), a tower parameter that trains (unfrozen, or LoRA on it), or dropout inside the tower."""
    llavas = [m for m in model.modules() if isinstance(m, LlavaModel)]
    if len(llavas) != 1:
        return None
    llava = llavas[0]
    tower = llava.vision_tower
    if any(p.requires_grad for p in tower.parameters()):
        return None
    if any(isinstance(m, nn.Dropout) and m.p > 0 for m in tower.modules()):
        return None
    if float(getattr(tower.config, "attention_dropout", 0.0) or 0.0) > 0:
        return None
    return TowerCache(tower, llava.config.vision_feature_layer, max_bytes)
