"""rosa.model: presets, builders and checkpoints for the ROSA VLA (LLaVA) and the Image-BC reference.

    cfg = get_preset("xs")
    model, processor = build_vla(cfg, bounds, instructions)   # or build_model / build_imagebc
    loss = model(**processor(rows)).loss
    save_vla(model, processor, "runs/x/final");  model, processor = load_vla("runs/x/final")

Names resolve lazily so that ``import rosa`` (which imports :mod:`rosa.model.tower` to register the vision
tower) does not pull in the builders, tokenizers or peft.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ModelConfig": "rosa.model.config",
    "LoraSettings": "rosa.model.config",
    "KeypointTowerSettings": "rosa.model.config",
    "FoveaSettings": "rosa.model.config",
    "ViTTowerSettings": "rosa.model.config",
    "LMSettings": "rosa.model.config",
    "get_preset": "rosa.model.presets",
    "preset_names": "rosa.model.presets",
    "build_vla": "rosa.model.build",
    "build_imagebc": "rosa.model.build",
    "build_model": "rosa.model.build",
    "save_vla": "rosa.model.checkpoint",
    "save_model": "rosa.model.checkpoint",
    "load_vla": "rosa.model.checkpoint",
    "load_model": "rosa.model.checkpoint",
    "checkpoint_arch": "rosa.model.checkpoint",
    "apply_training_options": "rosa.model.build",
    "add_fovea": "rosa.model.build",
    "Checkpoint": "rosa.model.checkpoint",
    "resolve_checkpoint": "rosa.model.checkpoint",
    "RosaProcessor": "rosa.model.processor",
    "ImageBCProcessor": "rosa.model.processor",
    "PromptTemplate": "rosa.model.prompt",
    "KeypointVisionConfig": "rosa.model.tower",
    "KeypointVisionModel": "rosa.model.tower",
    "ImageBCConfig": "rosa.model.imagebc",
    "ImageBCModel": "rosa.model.imagebc",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rosa.model' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
