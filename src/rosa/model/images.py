"""Image preprocessing settings and the LLaVA pixel path: uint8 frames -> normalised model inputs.

uint8 ``(H, W, 3)`` (numpy, PIL or torch) -> float in [0, 1] -> resize to the tower's ``S x S`` (bilinear,
antialiased; simulator frames are square so no crop) -> ``(x - mean) / std``. Other VLM families
(:mod:`rosa.model.families`) put images through their checkpoint's own image processor;
:attr:`ImageConfig.family` names the family and :attr:`ImageConfig.processor` holds its settings.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
HALF = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class ImageConfig:
    """How an image becomes model inputs: its size and normalisation, and the VLM family whose mechanics apply
    (``processor``: that family's transformers image processor settings, None for LLaVA's own preprocessing)."""

    size: int = 96
    mean: tuple[float, float, float] = HALF
    std: tuple[float, float, float] = HALF
    family: str = "llava"
    processor: dict[str, Any] | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ImageConfig:
        settings = d.get("processor")
        return cls(
            int(d["size"]),
            triple(d["mean"]),
            triple(d["std"]),
            family=str(d.get("family", "llava")),
            processor=None if settings is None else dict(settings),
        )


def triple(v: Any) -> tuple[float, float, float]:
    """An image processor's mean/std: three numbers, or one for every channel."""
    vals = [float(v)] * 3 if isinstance(v, (int, float)) else [float(x) for x in v]
    if len(vals) != 3:
        raise ValueError(f"image processor: expected 3 per-channel values for image_mean/std, got {v!r}")
    return vals[0], vals[1], vals[2]


def _as_uint8_hwc(img: Any, index: int) -> torch.Tensor:
    if isinstance(img, torch.Tensor):
        arr = img.detach().cpu()
    else:
        if hasattr(img, "convert") and hasattr(img, "size"):  # PIL image
            img = img.convert("RGB")
        a = np.ascontiguousarray(np.asarray(img))
        arr = torch.from_numpy(a if a.flags.writeable else a.copy())
    if arr.dtype != torch.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image {index}: expected uint8 (H, W, 3), got {arr.dtype} {tuple(arr.shape)}")
    return arr


def uint8_images(images: Any) -> list[torch.Tensor]:
    """A list of uint8 ``(H, W, 3)`` images (numpy, PIL or torch; or a ``(B, H, W, 3)`` array), checked, as
    tensors."""
    if isinstance(images, (np.ndarray, torch.Tensor)) and images.ndim == 4:
        images = list(images)
    tensors = [_as_uint8_hwc(im, i) for i, im in enumerate(images)]
    if not tensors:
        raise ValueError("images: expected at least one image")
    return tensors


def preprocess_images(images: Any, cfg: ImageConfig) -> torch.Tensor:
    """A list of uint8 ``(H, W, 3)`` images (or a ``(B, H, W, 3)`` array) -> ``(B, 3, S, S)`` float32."""
    if isinstance(images, (np.ndarray, torch.Tensor)) and images.ndim == 4:
        batch = torch.as_tensor(images)
        if batch.dtype != torch.uint8 or batch.shape[-1] != 3:
            raise ValueError(f"images: expected uint8 (B, H, W, 3), got {batch.dtype} {tuple(batch.shape)}")
        groups = [batch]
    else:
        tensors = [_as_uint8_hwc(im, i) for i, im in enumerate(images)]
        if not tensors:
            raise ValueError("images: expected at least one image")
        shapes = {tuple(t.shape) for t in tensors}
        groups = [torch.stack(tensors)] if len(shapes) == 1 else [t[None] for t in tensors]
    out = []
    for g in groups:
        x = g.permute(0, 3, 1, 2).float().div_(255.0)
        if x.shape[-2:] != (cfg.size, cfg.size):
            x = F.interpolate(
                x, size=(cfg.size, cfg.size), mode="bilinear", align_corners=False, antialias=True
            )
        out.append(x)
    x = torch.cat(out) if len(out) > 1 else out[0]
    mean = torch.tensor(cfg.mean).view(1, 3, 1, 1)
    std = torch.tensor(cfg.std).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()
