"""Vision-language model families: what differs between the VLMs a ROSA VLA can be fine-tuned from.

Every family is a ``*ForConditionalGeneration`` model of transformers (``model.model`` the multimodal base,
``model.lm_head`` the LM head) that ``AutoModelForImageTextToText`` opens, trained with the same next-token
cross-entropy on the 7 action tokens. What differs is kept here, one :class:`Family` per family:

* which ``config.model_type`` values it covers and the name of its image placeholder token;
* where its decoder, vision encoder and projector live (freezing, LoRA, constrained decoding);
* how an image becomes model inputs: pixel tensors and the ids that stand for it in the prompt (the *image
  block*), read off the checkpoint's own processor;
* the transformers processor a saved run is written with, so ``AutoProcessor`` opens it.

Registered families (see :data:`FAMILIES` and ``docs/families.md``):

* ``llava`` -- LLaVA-1.5 style (vision tower -> MLP projector -> causal LM), rosa's own models included. Its
  pixels are resized and normalised by rosa (:func:`rosa.model.images.preprocess_images`).
* ``idefics3`` -- Idefics3 (SigLIP -> pixel-shuffle connector -> Llama). Image splitting is disabled: one
  fixed-size image gives ``image_seq_len`` tokens between ``<fake_token_around_image><global-img>`` and
  ``<fake_token_around_image>``; pixels go through the checkpoint's own image processor.
* ``qwen2_vl`` -- Qwen2-VL and Qwen2.5-VL (patch ViT with a 2 x 2 merger -> Qwen2 with M-RoPE). Frames are resized
  to one fixed size, so ``image_grid_thw`` and the number of ``<|image_pad|>`` tokens are fixed; the model's
  3-D positions come from its own ``get_rope_index``.

Adding a family: subclass :class:`Family`, override what differs from LLaVA, and add an instance to
:data:`FAMILIES`; the build, processor, policy and server pick it up by ``model_type``.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn
from transformers import (
    AutoModelForImageTextToText,
    AutoProcessor,
    Idefics3ImageProcessorPil,
    Idefics3Processor,
    LlavaProcessor,
    PreTrainedTokenizerBase,
    Qwen2VLImageProcessorPil,
)

from rosa.model.checkpoint_files import image_processor_config
from rosa.model.images import ImageConfig, preprocess_images, triple, uint8_images
from rosa.model.text import IMAGE_TOKEN, SpecialIds

try:  # transformers 5 without torchvision: the PIL backend, named as such
    from transformers import CLIPImageProcessorPil as CLIPImageProcessor
except ImportError:
    from transformers import CLIPImageProcessor

if TYPE_CHECKING:  # the processor is built on the families, so it is only a type here
    from rosa.model.processor import RosaProcessor


@dataclass(frozen=True)
class Family:
    """One VLM family; the defaults are LLaVA's."""

    name: str = "llava"
    model_types: tuple[str, ...] = ("llava",)
    image_token: str = "<image>"
    # Attributes of the multimodal base model (``model.model``).
    language_model_attr: str = "language_model"
    vision_attr: str = "vision_tower"
    projector_attr: str = "multi_modal_projector"

    # ------------------------------------------------------------------ modules
    def base(self, model: nn.Module) -> nn.Module:
        """The multimodal base (hidden states, no LM head) of a ``*ForConditionalGeneration`` model."""
        return model.model

    def language_model(self, model: nn.Module) -> nn.Module:
        return getattr(self.base(model), self.language_model_attr)

    def vision_tower(self, model: nn.Module) -> nn.Module:
        return getattr(self.base(model), self.vision_attr)

    def vision_parameters(self, model: nn.Module) -> list[nn.Parameter]:
        """What ``freeze_vision`` freezes: the vision encoder's parameters, never the projector's (which trains,
        as in the paper, even where it lives inside the encoder module)."""
        return [
            p
            for name, p in self.vision_tower(model).named_parameters()
            if self.projector_attr not in name.split(".")
        ]

    def model_class(self) -> type:
        """The class checkpoints of this family are loaded with."""
        return AutoModelForImageTextToText

    # ------------------------------------------------------------------ inputs
    def checkpoint_image(self, source: str, model: nn.Module, image_size: int) -> tuple[ImageConfig, int]:
        """``(image config, tokens per image)`` of a checkpoint of this family, from its own processor;
        ``image_size``: the preset's, for a family whose images have no native size."""
        raise NotImplementedError(f"family {self.name!r}: reading a checkpoint's image settings")

    def image_block(
        self, tokenizer: PreTrainedTokenizerBase, ids: SpecialIds, num_image_tokens: int
    ) -> list[int]:
        """The prompt ids that stand for one image (LLaVA: the placeholder once per visual token)."""
        return [ids.image] * num_image_tokens

    def pixel_inputs(self, image: ImageConfig, images: Any) -> dict[str, torch.Tensor]:
        """uint8 ``(H, W, 3)`` images -> the model's pixel inputs (``pixel_values`` and family extras)."""
        return {"pixel_values": preprocess_images(images, image)}

    def num_images(self, pixels: dict[str, torch.Tensor]) -> int:
        """How many images :meth:`pixel_inputs` encoded."""
        return int(pixels["pixel_values"].shape[0])

    def text_inputs(self, batch: dict[str, torch.Tensor], ids: SpecialIds) -> dict[str, torch.Tensor]:
        """The left-padded ``input_ids``/``attention_mask``/``position_ids`` (+ ``labels``) as the model takes
        them (LLaVA: as they are)."""
        return batch

    def prompt_positions(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The prompt's position ids, ``(B, L)`` or ``(sections, B, L)``: decoding continues from the last one
        with ``+1`` per token."""
        return batch["position_ids"]

    def hf_processor(self, processor: RosaProcessor, vision_config: Any = None) -> Any:
        """The transformers processor a run of this family is saved with (see ``RosaProcessor.hf_processor``)."""
        return llava_hf_processor(processor, vision_config)

    def save_hf_processor(self, processor: RosaProcessor, directory: Path, vision_config: Any = None) -> None:
        """Write :meth:`hf_processor` (and with it the tokenizer) into a checkpoint directory."""
        self.hf_processor(processor, vision_config).save_pretrained(directory)


@dataclass(frozen=True)
class Idefics3Family(Family):
    """Idefics3: SigLIP encoder, pixel-shuffle connector, Llama decoder (``model.model.text_model``)."""

    name: str = "idefics3"
    model_types: tuple[str, ...] = ("idefics3",)
    language_model_attr: str = "text_model"
    vision_attr: str = "vision_model"
    projector_attr: str = "connector"

    def checkpoint_image(self, source: str, model: nn.Module, image_size: int) -> tuple[ImageConfig, int]:
        try:
            hf = AutoProcessor.from_pretrained(source)
        except (OSError, ValueError) as e:
            raise FileNotFoundError(
                f"{source}: an {self.name} checkpoint needs its processor (processor_config.json and tokenizer) to "
                f"place images in the prompt ({str(e).splitlines()[0]})"
            ) from None
        ip = hf.image_processor
        size = int(ip.max_image_size["longest_edge"])
        # One image of the encoder's own size, unsplit: a fixed number of tokens for every frame.
        settings = {
            **ip.to_dict(),
            "do_image_splitting": False,
            "size": {"longest_edge": size},
            "max_image_size": {"longest_edge": size},
        }
        settings = json.loads(json.dumps(settings))  # as rosa_processor.json will give it back
        n = int(hf.image_seq_len)
        image = ImageConfig(
            size, triple(ip.image_mean), triple(ip.image_std), family=self.name, processor=settings
        )
        return image, n

    def image_block(
        self, tokenizer: PreTrainedTokenizerBase, ids: SpecialIds, num_image_tokens: int
    ) -> list[int]:
        # Idefics3Processor's expansion of one unsplit image.
        fake, glob = tokenizer.convert_tokens_to_ids(["<fake_token_around_image>", "<global-img>"])
        return [fake, glob, *([ids.image] * num_image_tokens), fake]

    def _image_processor(self, image: ImageConfig) -> Any:
        return _cached(image, Idefics3ImageProcessorPil)

    def pixel_inputs(self, image: ImageConfig, images: Any) -> dict[str, torch.Tensor]:
        # One image per sample, each its own (unsplit) list, as Idefics3ImageProcessor batches them.
        batch = [[im.numpy()] for im in uint8_images(images)]
        out = self._image_processor(image)(images=batch, return_tensors="pt")
        return {"pixel_values": out["pixel_values"], "pixel_attention_mask": out["pixel_attention_mask"]}

    def hf_processor(self, processor: RosaProcessor, vision_config: Any = None) -> Any:
        # Idefics3Processor registers its special tokens on the tokenizer it is given: a copy keeps ours as is.
        tokenizer = copy.deepcopy(processor.tokenizer)
        return Idefics3Processor(
            image_processor=self._image_processor(processor.image),
            tokenizer=tokenizer,
            image_seq_len=processor.num_image_tokens,
            chat_template=processor.template.to_chat_template(bos_to_write(processor), self.image_token),
        )


@dataclass(frozen=True)
class Qwen2VLFamily(Family):
    """Qwen2-VL and Qwen2.5-VL: a ViT over 14 px patches (``model.model.visual``, its ``merger`` the projector)
    merging 2 x 2 patches per token, and a Qwen2 decoder with 3-D (M-RoPE) positions.

    Images have no native size: every frame is resized to ``S x S`` with ``S`` the preset's ``image_size`` rounded
    to a whole number of merged patches (28 px) and kept inside the checkpoint processor's pixel range, so each
    is ``(S / 28)^2`` tokens of ``<|image_pad|>`` (the chat template's ``<|vision_start|>``/``<|vision_end|>``
    around them are prompt text). The model computes its 3-D positions from ``mm_token_type_ids`` and
    ``image_grid_thw``; decoding asks it for the prompt's (``get_rope_index``) and continues them."""

    name: str = "qwen2_vl"
    model_types: tuple[str, ...] = ("qwen2_vl", "qwen2_5_vl")
    image_token: str = "<|image_pad|>"
    vision_attr: str = "visual"
    projector_attr: str = "merger"

    def checkpoint_image(self, source: str, model: nn.Module, image_size: int) -> tuple[ImageConfig, int]:
        pre = image_processor_config(source)
        if pre is None:
            raise FileNotFoundError(
                f"{source}: a {self.name} checkpoint needs its image processor settings "
                "(preprocessor_config.json or processor_config.json)"
            )
        patch, merge = int(pre.get("patch_size", 14)), int(pre.get("merge_size", 2))
        unit = patch * merge
        size_range = pre.get("size") or {}
        low = int(pre.get("min_pixels") or size_range.get("shortest_edge") or unit * unit)
        high = int(pre.get("max_pixels") or size_range.get("longest_edge") or 10**8)
        side = max(unit, round(image_size / unit) * unit)
        while side * side < low:
            side += unit
        while side * side > high and side > unit:
            side -= unit
        # min = max = S * S: the processor's smart resize then gives every square frame exactly S x S.
        settings = {k: v for k, v in pre.items() if k not in ("min_pixels", "max_pixels")}
        settings = json.loads(
            json.dumps({**settings, "size": {"shortest_edge": side**2, "longest_edge": side**2}})
        )
        mean, std = triple(pre.get("image_mean", 0.5)), triple(pre.get("image_std", 0.5))
        return ImageConfig(side, mean, std, family=self.name, processor=settings), (side // unit) ** 2

    def _image_processor(self, image: ImageConfig) -> Any:
        return _cached(image, Qwen2VLImageProcessorPil)

    def pixel_inputs(self, image: ImageConfig, images: Any) -> dict[str, torch.Tensor]:
        out = self._image_processor(image)(
            images=[im.numpy() for im in uint8_images(images)], return_tensors="pt"
        )
        return {"pixel_values": out["pixel_values"], "image_grid_thw": out["image_grid_thw"]}

    def num_images(self, pixels: dict[str, torch.Tensor]) -> int:
        return int(pixels["image_grid_thw"].shape[0])  # pixel_values are the patches of all images, flattened

    def text_inputs(self, batch: dict[str, torch.Tensor], ids: SpecialIds) -> dict[str, torch.Tensor]:
        out = {k: v for k, v in batch.items() if k != "position_ids"}  # 1-D positions would be wrong here
        out["mm_token_type_ids"] = (batch["input_ids"] == ids.image).to(torch.int32)
        return out

    def prompt_positions(self, model: nn.Module, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        positions, _ = self.base(model).get_rope_index(
            batch["input_ids"],
            mm_token_type_ids=batch["mm_token_type_ids"],
            image_grid_thw=batch["image_grid_thw"],
            attention_mask=batch["attention_mask"],
        )
        return positions

    def save_hf_processor(self, processor: RosaProcessor, directory: Path, vision_config: Any = None) -> None:
        # Qwen2VLProcessor needs a video processor, which transformers only builds with torchvision: the parts
        # are written as a hub Qwen2-VL checkpoint holds them, for AutoProcessor to assemble where it can.
        processor.tokenizer.save_pretrained(directory)
        self._image_processor(processor.image).save_pretrained(directory)
        path = Path(directory) / "preprocessor_config.json"
        settings = json.loads(path.read_text())
        path.write_text(json.dumps({**settings, "processor_class": "Qwen2VLProcessor"}, indent=2))
        chat = processor.template.to_chat_template(bos_to_write(processor), self.image_token)
        (Path(directory) / "chat_template.jinja").write_text(chat)


_IMAGE_PROCESSORS: dict[str, Any] = {}


def _cached(image: ImageConfig, klass: type) -> Any:
    """``klass(**image.processor)``, one per settings: the collate function asks for it at every batch."""
    key = f"{klass.__name__}:{sorted(image.processor.items())!r}"
    hit = _IMAGE_PROCESSORS.get(key)
    if hit is None:
        hit = klass(**{k: v for k, v in image.processor.items() if k != "image_processor_type"})
        _IMAGE_PROCESSORS[key] = hit
    return hit


LLAVA = Family()
FAMILIES: dict[str, Family] = {f.name: f for f in (LLAVA, Idefics3Family(), Qwen2VLFamily())}
"""The supported families by name; each covers the ``model_type`` values in its ``model_types``."""


def supported_families() -> str:
    """The registry in words, for error messages."""
    return ", ".join(f"{f.name} (model_type {' / '.join(f.model_types)})" for f in FAMILIES.values())


def get_family(name: str) -> Family:
    if name not in FAMILIES:
        raise ValueError(f"unknown VLM family {name!r}; supported: {supported_families()}")
    return FAMILIES[name]


def family_for_model_type(model_type: str | None, source: str = "checkpoint") -> Family:
    """The family covering ``model_type``, or a ValueError naming it and the supported families."""
    for f in FAMILIES.values():
        if model_type in f.model_types:
            return f
    raise ValueError(
        f"{source}: model_type {model_type!r} is not a supported vision-language family; expected a VLM "
        f"checkpoint of one of: {supported_families()}"
    )


def family_of(model: nn.Module) -> Family:
    """The family of a built or loaded model (a peft model: of its base model)."""
    inner = model.get_base_model() if hasattr(model, "get_base_model") else model
    return family_for_model_type(
        getattr(getattr(inner, "config", None), "model_type", None), type(inner).__name__
    )


def bos_to_write(processor: RosaProcessor) -> str | None:
    """The bos token a chat template must write itself: the tokenizer's, when encoding does not add it."""
    ids, tok = processor.ids, processor.tokenizer
    probe = tok("a", add_special_tokens=True)["input_ids"]
    adds_bos = ids.bos is not None and bool(probe) and probe[0] == ids.bos
    return tok.bos_token if ids.bos is not None and not adds_bos else None


def llava_hf_processor(processor: RosaProcessor, vision_config: Any = None) -> Any:
    """A transformers ``LlavaProcessor`` equivalent to ``processor`` for prompts: the same tokenizer (action tokens
    included), a chat template that renders its template, as many ``<image>`` tokens per image, and CLIP-style
    resizing to the same size with the same mean and std (PIL resampling, so pixels differ slightly from
    :func:`~rosa.model.images.preprocess_images`)."""
    size = processor.image.size
    image_processor = CLIPImageProcessor(
        size={"shortest_edge": size},
        crop_size={"height": size, "width": size},
        image_mean=list(processor.image.mean),
        image_std=list(processor.image.std),
    )
    patch = getattr(vision_config, "patch_size", None)
    strategy = (processor.model_config or {}).get("vision_feature_select_strategy", "full")
    if vision_config is not None and hasattr(vision_config, "vision_feature_select_strategy"):
        strategy = vision_config.vision_feature_select_strategy
    n_vit = None if not patch else (size // patch) ** 2 + 1 - (strategy == "default")
    if n_vit != processor.num_image_tokens:
        # A tower that is not a CLS + patches ViT (the keypoint CNN): one "patch" of the whole image plus
        # N - 1 extra tokens is LlavaProcessor's way of writing N tokens per image.
        patch, extra, strategy = size, processor.num_image_tokens - 1, "full"
    else:
        extra = 1
    bos = bos_to_write(processor)
    return LlavaProcessor(
        image_processor=image_processor,
        tokenizer=processor.tokenizer,
        patch_size=patch,
        vision_feature_select_strategy=strategy,
        chat_template=processor.template.to_chat_template(bos),
        image_token=IMAGE_TOKEN,
        num_additional_image_tokens=extra,
    )
