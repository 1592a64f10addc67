"""Checkpoints on disk: writing a self-contained one, finding one, telling its architecture, and loading it.

A checkpoint written by :func:`save_model` holds safetensors weights and config, the tokenizer, bounds.json and
rosa_processor.json (prompt template and image preprocessing); a LoRA model is saved merged, with peft's adapter
files in ``adapter/`` beside it (:func:`load_lora_adapter` opens that form). It reloads with :func:`load_model` --
or, for the model alone, with ``AutoModelForImageTextToText.from_pretrained`` after ``import rosa``.

What a policy, an evaluation or ``--init`` names -- a checkpoint directory, a run directory (its ``final/``, else
its latest ``checkpoint-epoch-<k>`` or ``checkpoint-<step>``), a bundled VLM (``bundled:xs``) or a LoRA
checkpoint's ``adapter/`` -- is resolved here once, by :meth:`Checkpoint.find`. :func:`load_vlm_checkpoint`
opens a pretrained VLM of a supported family (:mod:`rosa.model.families`) to build from.
"""

from __future__ import annotations

import copy
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from peft import PeftModel
from torch import nn
from transformers import (
    AutoConfig,
    AutoTokenizer,
    LlavaForConditionalGeneration,
    PreTrainedModel,
    PreTrainedTokenizerBase,
)

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.model.families import LLAVA, Family, family_for_model_type
from rosa.model.imagebc import MODEL_TYPE as IMAGEBC_TYPE
from rosa.model.imagebc import ImageBCModel
from rosa.model.locate import locate
from rosa.model.processor import PROCESSOR_FILE, RosaProcessor
from rosa.model.text import SpecialIds
from rosa.model.vocab import extend_vocab

# The trainer writes checkpoint-epoch-<k>; step-numbered checkpoint-<n> (other trainers) are accepted too.
_CHECKPOINT_RE = re.compile(r"^checkpoint-(?:epoch-)?(\d+)$")

ADAPTER_DIR = "adapter"
"""A LoRA checkpoint's adapter files (peft ``save_pretrained``), beside the merged weights."""
ADAPTER_BASE_FILE = "rosa_base.json"
"""In the adapter directory: where its base model is (see :func:`load_lora_adapter`)."""


# --------------------------------------------------------------------------- pretrained VLMs
def load_vlm_checkpoint(
    name_or_path: str, dtype: torch.dtype = torch.float32, quantization_config: Any = None
) -> tuple[PreTrainedModel, PreTrainedTokenizerBase, Family]:
    """A VLM checkpoint of a supported family (:mod:`rosa.model.families`: LLaVA-1.5 style such as
    llava-hf/llava-1.5-7b-hf, Idefics3, Qwen2-VL), its tokenizer and its family, from a local directory, a bundled
    VLM (``bundled:xs``) or a hub id (told apart by :func:`rosa.model.locate.locate`); clear errors for a path that
    does not exist (at once, without the network), a directory that is not a checkpoint, a model type that is not a
    supported family (a text-only LM, an unknown ``model_type``), and a hub id that cannot be reached (or is not in
    the local cache). ``quantization_config``: a ``BitsAndBytesConfig`` (rosa.model.memory) to load it quantised."""
    ref = locate(name_or_path).require()
    source = ref.source
    if ref.path is not None:
        if not (ref.path / "config.json").is_file():
            raise FileNotFoundError(f"{name_or_path}: not a model checkpoint (no config.json)")
        # Before AutoConfig, which refuses a model_type it does not know without naming what would do.
        family_for_model_type(
            json.loads((ref.path / "config.json").read_text()).get("model_type"), name_or_path
        )
    try:
        config = AutoConfig.from_pretrained(source)
    except OSError as e:
        if ref.kind != "hub":
            raise FileNotFoundError(
                f"{name_or_path}: not a loadable checkpoint ({str(e).splitlines()[0]})"
            ) from None
        raise FileNotFoundError(
            f"{name_or_path}: no such local directory, and a Hugging Face hub model that could not be loaded "
            f"(no network, or not in the local cache: {str(e).splitlines()[0]}); download it first "
            f"(`hf download <id>`) or pass a local save_pretrained directory (one not made yet: ./{name_or_path})"
        ) from None
    family = family_for_model_type(config.model_type, name_or_path)
    quant = {} if quantization_config is None else {"quantization_config": quantization_config}
    model = family.model_class().from_pretrained(source, dtype=dtype, **quant)
    tokenizer = AutoTokenizer.from_pretrained(source)
    return model, tokenizer, family


# --------------------------------------------------------------------------- saving
def _plain_model(model: nn.Module) -> PreTrainedModel:
    """A LoRA model merged into a plain copy (the live one keeps training); others as they are."""
    if isinstance(model, PeftModel):
        return copy.deepcopy(model).merge_and_unload()
    if not isinstance(model, PreTrainedModel):
        raise TypeError(
            f"save: expected a transformers PreTrainedModel or peft model, got {type(model).__name__}"
        )
    return model


def save_model(
    model: nn.Module,
    processor: RosaProcessor,
    directory: str | os.PathLike,
    extra: Mapping[str, Any] | None = None,
    lora_base: str | None = None,
) -> Path:
    """Write a self-contained checkpoint atomically: safetensors weights + config, tokenizer, bounds.json,
    rosa_processor.json; ``extra`` maps more JSON file names to content (e.g. the training config).

    A LoRA model is saved merged and, in ``adapter/``, as peft's adapter files (LoRA weights and the trained
    projector). ``lora_base`` names the model those apply to: a rosa checkpoint directory (relative paths are
    from the adapter directory) or a LLaVA-family checkpoint (local or hub id) that ROSA's tokens are added to
    again when it is loaded."""
    directory = Path(directory)
    with atomic_dir(directory) as tmp:
        plain = _plain_model(model)
        plain.save_pretrained(tmp)
        processor.save_pretrained(tmp, vision_config=vision_config_of(plain))
        for name, obj in (extra or {}).items():
            atomic_write_json(tmp / name, obj)
        if isinstance(model, PeftModel):
            _save_adapter(model, tmp / ADAPTER_DIR, lora_base)
    return directory


def _save_adapter(model: nn.Module, directory: Path, base: str | None) -> None:
    model.save_pretrained(directory)
    if base is not None:
        # peft's own record of the base, for users loading the adapter with peft directly.
        cfg_path = directory / "adapter_config.json"
        cfg = json.loads(cfg_path.read_text())
        cfg["base_model_name_or_path"] = base
        atomic_write_json(cfg_path, cfg)
    atomic_write_json(directory / ADAPTER_BASE_FILE, {"base": base})


save_vla = save_model
"""The VLA's name for :func:`save_model` (the same function)."""


def vision_config_of(model: nn.Module) -> Any:
    """A LLaVA's vision config with its feature selection attached (what an HF processor needs); else None."""
    config = getattr(model, "config", None)
    vc = getattr(config, "vision_config", None)
    if vc is None or not hasattr(config, "vision_feature_select_strategy"):  # Image-BC: no LLaVA processor
        return None
    vc = copy.copy(vc)
    vc.vision_feature_select_strategy = config.vision_feature_select_strategy
    return vc


# --------------------------------------------------------------------------- finding
def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint directory itself, or the checkpoint to use inside a run directory (see module doc); a bundled
    VLM's name (``bundled:xs``) names its checkpoint."""
    ref = locate(path)
    p = ref.path if ref.path is not None else Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy: {p} does not exist")

    def is_checkpoint(d: Path) -> bool:
        return (d / "config.json").is_file() and (d / PROCESSOR_FILE).is_file()

    if is_checkpoint(p):
        return p
    if is_checkpoint(p / "final"):
        return p / "final"
    steps = [
        (int(m.group(1)), d)
        for d in p.iterdir()
        if d.is_dir() and (m := _CHECKPOINT_RE.match(d.name)) and is_checkpoint(d)
    ]
    if not steps:
        raise FileNotFoundError(
            f"policy: {p} is neither a checkpoint (config.json + {PROCESSOR_FILE}) nor a run directory with "
            "final/ or checkpoint-<step>/"
        )
    return max(steps)[1]


def is_adapter_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` is the adapter form of a LoRA checkpoint (peft's files plus where its base is)."""
    return (Path(path) / "adapter_config.json").is_file() and (Path(path) / ADAPTER_BASE_FILE).is_file()


def _checkpoint_dir(directory: str | os.PathLike) -> Path:
    """A rosa checkpoint's directory: ``directory`` itself, or a bundled VLM's (``bundled:xs``)."""
    ref = locate(directory)
    return ref.path if ref.path is not None else Path(directory)


def checkpoint_arch(directory: str | os.PathLike) -> str:
    """``"llava"`` (a token-emitting VLA, of any supported VLM family) or ``"imagebc"`` for a checkpoint
    directory or bundled VLM name (a clear error otherwise)."""
    path = _checkpoint_dir(directory) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: not a model checkpoint (missing config.json)")
    model_type = json.loads(path.read_text()).get("model_type")
    if model_type == IMAGEBC_TYPE:
        return "imagebc"
    family_for_model_type(model_type, str(path))
    return "llava"


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint found once: its directory, its architecture (``"llava"`` or ``"imagebc"``) and whether it is
    the adapter form of a LoRA checkpoint (always a VLA)."""

    path: Path
    arch: str
    adapter: bool = False

    @classmethod
    def find(cls, path: str | os.PathLike) -> Checkpoint:
        """A LoRA checkpoint's ``adapter/``, a checkpoint or run directory (:func:`resolve_checkpoint`), or a
        bundled VLM; a clear error for anything else."""
        if is_adapter_dir(path):
            return cls(Path(path), "llava", adapter=True)
        directory = resolve_checkpoint(path)
        return cls(directory, checkpoint_arch(directory))

    def load(self, device: str | torch.device = "cpu") -> tuple[nn.Module, RosaProcessor]:
        """``(model, processor)`` in eval mode (the adapter form: its base model with the adapter on top)."""
        if self.adapter:
            return load_lora_adapter(self.path, device)
        return _load(self.path, self.arch, device)


# --------------------------------------------------------------------------- loading
def _load(
    directory: Path, arch: str, device: str | torch.device = "cpu", dtype: torch.dtype | None = None
) -> tuple[PreTrainedModel, RosaProcessor]:
    if arch == "imagebc":
        klass: type = ImageBCModel
    else:
        model_type = json.loads((directory / "config.json").read_text()).get("model_type")
        family = family_for_model_type(model_type, str(directory))
        klass = LlavaForConditionalGeneration if family is LLAVA else family.model_class()
    kwargs = {} if dtype is None else {"dtype": dtype}
    model = klass.from_pretrained(directory, **kwargs).to(device).eval()
    return model, RosaProcessor.from_pretrained(directory)


def load_model(
    directory: str | os.PathLike, device: str | torch.device = "cpu", dtype: torch.dtype | None = None
) -> tuple[PreTrainedModel, RosaProcessor]:
    """Reload a checkpoint written by :func:`save_model` (VLA or Image-BC), or a bundled VLM (``bundled:xs``), in
    eval mode."""
    path = _checkpoint_dir(directory)
    return _load(path, checkpoint_arch(path), device, dtype)


def load_vla(
    directory: str | os.PathLike, device: str | torch.device = "cpu", dtype: torch.dtype | None = None
):
    """Reload a VLA checkpoint -> ``(model, RosaProcessor)``; the model is a ``LlavaForConditionalGeneration`` or
    another family's ``*ForConditionalGeneration``."""
    if checkpoint_arch(directory) != "llava":
        raise ValueError(f"{directory}: an Image-BC checkpoint, not a VLA (use load_model)")
    return load_model(directory, device, dtype)


def load_lora_adapter(
    directory: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[nn.Module, RosaProcessor]:
    """A LoRA checkpoint's adapter form -> ``(PeftModel, RosaProcessor)`` in eval mode: its base model with the
    adapter files of ``directory`` (a checkpoint's ``adapter/``) on top; the processor is the checkpoint's.

    The base is a rosa checkpoint (used as it is) or a LLaVA-family checkpoint, to which ROSA's tokens are
    appended again exactly as training did; either way its vocabulary must be the checkpoint's."""
    directory = Path(directory)
    if not is_adapter_dir(directory):
        raise FileNotFoundError(
            f"{directory}: not a LoRA adapter directory (expected adapter_config.json and {ADAPTER_BASE_FILE})"
        )
    processor = RosaProcessor.from_pretrained(directory.parent)
    base = json.loads((directory / ADAPTER_BASE_FILE).read_text()).get("base")
    if base is None:
        raise FileNotFoundError(
            f"{directory}: the adapter names no base model; load the merged weights instead"
        )
    local = directory / base
    if local.exists():
        base = str(local.resolve())
    if (Path(base) / PROCESSOR_FILE).is_file():
        model, base_processor = load_model(base)
        tokenizer = base_processor.tokenizer
    else:
        model, tokenizer, family = load_vlm_checkpoint(base)
        mc = processor.model_config or {}
        extend_vocab(model, tokenizer, processor.bins, mc.get("action_embedding_init", "ordinal"), family)
        if family is LLAVA:
            model.config.image_token_id = SpecialIds.of(tokenizer, processor.bins).image
    if tokenizer.get_vocab() != processor.tokenizer.get_vocab():
        raise ValueError(
            f"{directory}: the base model {base} has another vocabulary than the checkpoint it was trained into"
        )
    model = PeftModel.from_pretrained(model, directory)
    return model.to(device).eval(), processor
