"""Memory options for big models: gradient checkpointing, and a 4-/8-bit quantised base for LoRA (QLoRA).

Gradient checkpointing (:func:`enable_gradient_checkpointing`) is HF transformers' own: every submodule that
supports it (the LM's decoder layers; a hub vision tower's encoder layers; not our keypoint CNN) recomputes its
activations in the backward pass instead of keeping them, so the loss and gradients are those of a plain run.

Quantised loading (``load_in`` "8bit" or "4bit") passes a ``BitsAndBytesConfig`` to ``from_pretrained`` of the
pretrained LM (or the whole LLaVA checkpoint, its vision tower and projector kept in full precision) and prepares
the result with peft's ``prepare_model_for_kbit_training``; only LoRA adapters (and the projector) then train.
bitsandbytes needs a CUDA GPU, so :func:`check_load_in` refuses before anything is loaded where there is none.
"""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where it is used: rosa.train.config reads LOAD_IN_CHOICES from here
    import torch
    from torch import nn

LOAD_IN_CHOICES = ("full", "8bit", "4bit")
# Modules of a LLaVA checkpoint kept unquantised: the tower is small next to the LM, and the projector trains.
KEEP_FULL_PRECISION = ("vision_tower", "multi_modal_projector", "lm_head")


def check_load_in(load_in: str, lora: bool) -> None:
    """Refuse a quantised load that cannot work here, naming what is missing (before anything is loaded)."""
    if load_in not in LOAD_IN_CHOICES:
        raise ValueError(f"load_in: expected one of {list(LOAD_IN_CHOICES)}, got {load_in!r}")
    if load_in == "full":
        return
    if not lora:
        raise ValueError(
            f"load_in {load_in}: a quantised base model stays frozen, so only LoRA adapters can train on it; "
            "add lora (--lora)"
        )
    import torch

    cuda = torch.cuda.is_available()
    bnb = importlib.util.find_spec("bitsandbytes") is not None
    if not (cuda and bnb):
        has = (
            "none"
            if not cuda and not bnb
            else ("no CUDA GPU" if not cuda else "no bitsandbytes (pip install bitsandbytes)")
        )
        raise ValueError(
            f"{load_in[0]}-bit loading needs a CUDA GPU and bitsandbytes; this machine has {has}"
        )


def quantization_config(load_in: str, compute_dtype: torch.dtype, skip: tuple[str, ...] = ()) -> Any:
    """The ``BitsAndBytesConfig`` for ``load_in`` ("8bit" or "4bit"; None for "full"). 4-bit is QLoRA's
    recipe: NF4 weights, double quantisation, matmuls in ``compute_dtype``. ``skip``: module names left
    unquantised."""
    if load_in == "full":
        return None
    import torch
    from transformers import BitsAndBytesConfig

    if load_in == "8bit":
        return BitsAndBytesConfig(load_in_8bit=True, llm_int8_skip_modules=list(skip) or None)
    return BitsAndBytesConfig(
        load_in_4bit=True,
        bnb_4bit_quant_type="nf4",
        bnb_4bit_use_double_quant=True,
        # float32 compute would undo most of the saving in activations; bf16 is what the paper preset runs in.
        bnb_4bit_compute_dtype=torch.bfloat16 if compute_dtype == torch.float32 else compute_dtype,
        llm_int8_skip_modules=list(skip) or None,
    )


def prepare_for_kbit_training(model: nn.Module) -> nn.Module:
    """peft's preparation of a quantised model (every base weight frozen, norms in float32); gradient
    checkpointing is left to :func:`enable_gradient_checkpointing`, which the training config turns on."""
    from peft import prepare_model_for_kbit_training

    return prepare_model_for_kbit_training(model, use_gradient_checkpointing=False)


def enable_gradient_checkpointing(model: nn.Module) -> list[str]:
    """Turn on HF gradient checkpointing in every submodule that supports it; returns their class names.

    Non-reentrant checkpointing: it needs no input that requires grad, so it works with a frozen embedding
    (LoRA) and a frozen tower alike. The KV cache is off, as it must be when activations are recomputed.
    """
    base = model.get_base_model() if hasattr(model, "get_base_model") else model  # a peft model: the LLaVA
    if not getattr(base, "supports_gradient_checkpointing", False):
        raise ValueError(
            f"gradient_checkpointing: {type(base).__name__} does not support it; expected a transformers model"
        )
    kwargs = {"use_reentrant": False}
    if hasattr(base, "activation_checkpointing_enable"):  # the name from transformers 5.x on
        base.activation_checkpointing_enable(activation_checkpointing_kwargs=kwargs)
    else:
        base.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)
    enabled = checkpointed_modules(base)
    if not enabled:
        raise ValueError(f"gradient_checkpointing: no submodule of {type(base).__name__} supports it")
    config = getattr(base, "config", None)
    for c in (config, getattr(config, "text_config", None)):
        if c is not None and hasattr(c, "use_cache"):
            c.use_cache = False
    return enabled


def checkpointed_modules(model: nn.Module) -> list[str]:
    """Class names of the submodules whose layers recompute activations (``gradient_checkpointing`` set)."""
    return sorted(
        {type(m).__name__ for m in model.modules() if getattr(m, "gradient_checkpointing", False) is True}
    )
