"""Build ROSA models: ``build_vla`` / ``build_imagebc`` / ``build_model`` -> ``(model, processor)``.

A VLA is a ``transformers.LlavaForConditionalGeneration``: vision tower -> 2-layer GELU MLP projector ->
Qwen2 causal LM (paper Sec. 3.2-3.3). Its three parts are made separately and assembled in one way:

* vision tower: ``ModelConfig.vision_id`` (hub id, local dir or ``bundled:<name>``, loaded with
  ``from_pretrained``; a full CLIP/SigLIP checkpoint contributes its vision half) or, without one, from config --
  the keypoint CNN (:mod:`rosa.model.tower`) or a tiny CLIP/SigLIP ViT;
* language model: ``ModelConfig.lm_id`` (its tokenizer comes along, ROSA tokens are appended and the
  embeddings resized, :mod:`rosa.model.vocab`) or a from-config Qwen2 with a BPE tokenizer trained on the
  instruction corpus;
* projector: always new.

``ModelConfig.llava_id`` loads a whole VLM checkpoint (and its tokenizer) instead: a LLaVA, or another
family registered in :mod:`rosa.model.families` (Idefics3, Qwen2-VL), whose own architecture, processor
settings and chat template are kept. The training options (frozen tower, LoRA, a quantised base) are applied
here too; saving and loading checkpoints is :mod:`rosa.model.checkpoint`.

Which model a name refers to (a ``bundled:<name>`` VLM of the package, a local directory, or a hub id) is decided by
:func:`rosa.model.locate.locate` for every loader here, so a path that does not exist fails at once, naming it, and
never goes to the network.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from peft import LoraConfig, get_peft_model
from torch import nn
from transformers import (
    AutoConfig,
    AutoModel,
    AutoModelForCausalLM,
    AutoTokenizer,
    CLIPVisionConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
    PretrainedConfig,
    PreTrainedModel,
    PreTrainedTokenizerBase,
    Qwen2Config,
    Qwen2ForCausalLM,
    SiglipVisionConfig,
)
from transformers.models.llava.modeling_llava import LlavaMultiModalProjector

from rosa.core import Bounds
from rosa.model.checkpoint import load_vlm_checkpoint
from rosa.model.checkpoint_files import checkpoint_chat_template, image_processor_config
from rosa.model.config import FoveaSettings, ModelConfig
from rosa.model.families import LLAVA, family_of
from rosa.model.imagebc import ImageBCConfig, ImageBCModel
from rosa.model.images import CLIP_MEAN, CLIP_STD, HALF, ImageConfig, triple
from rosa.model.locate import resolve
from rosa.model.memory import (
    KEEP_FULL_PRECISION,
    check_load_in,
    prepare_for_kbit_training,
    quantization_config,
)
from rosa.model.processor import ImageBCProcessor, RosaProcessor
from rosa.model.prompt import PromptTemplate
from rosa.model.text import SpecialIds, build_tiny_tokenizer, instruction_corpus
from rosa.model.tower import KeypointVisionConfig, KeypointVisionModel, num_image_tokens
from rosa.model.vocab import extend_vocab, init_action_rows

_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


# --------------------------------------------------------------------------- parts
def _vision_from_config(cfg: ModelConfig) -> PreTrainedModel:
    if cfg.tower == "keypoint":
        k = cfg.keypoint
        vc: PretrainedConfig = KeypointVisionConfig(
            image_size=cfg.image_size,
            channels=list(k.channels),
            strides=list(k.strides),
            num_keypoints=k.num_keypoints,
            hidden_size=k.hidden_size,
            fourier_bands=k.fourier_bands,
            coord_gain=k.coord_gain,
            center_features=k.center_features,
            **(cfg.fovea.tower_fields() if cfg.fovea is not None else {}),
        )
    else:
        v = cfg.vit
        klass = CLIPVisionConfig if cfg.tower == "clip" else SiglipVisionConfig
        vc = klass(
            image_size=cfg.image_size,
            patch_size=v.patch_size,
            hidden_size=v.hidden_size,
            num_hidden_layers=v.num_layers,
            num_attention_heads=v.num_heads,
            intermediate_size=v.intermediate_size,
        )
    return AutoModel.from_config(vc)


def load_vision_tower(name_or_path: str, dtype: torch.dtype = torch.float32) -> PreTrainedModel:
    """A vision tower from a hub id, local dir or bundled name; for a dual-encoder (CLIP/SigLIP) checkpoint, its
    vision half."""
    source = resolve(name_or_path)
    full = AutoConfig.from_pretrained(source)
    vc = getattr(full, "vision_config", None) or full
    klass = AutoModel._model_mapping[type(vc)]
    return klass.from_pretrained(source, dtype=dtype)


def _image_config(vision: PreTrainedModel, cfg: ModelConfig) -> ImageConfig:
    """Image size from the tower's own config; normalisation from the checkpoint's processor if it has one."""
    size = int(vision.config.image_size)
    if isinstance(vision.config, KeypointVisionConfig):
        return ImageConfig(vision.config.input_resolution, HALF, HALF)
    source = cfg.llava_id or cfg.vision_id
    if source is not None:
        pre = image_processor_config(source)
        if pre and "image_mean" in pre and "image_std" in pre:
            return ImageConfig(size, triple(pre["image_mean"]), triple(pre["image_std"]))
    return ImageConfig(size, CLIP_MEAN, CLIP_STD) if "clip" in vision.config.model_type else ImageConfig(size)


def _tiny_lm(cfg: ModelConfig, tokenizer: PreTrainedTokenizerBase) -> Qwen2ForCausalLM:
    m = cfg.lm
    qc = Qwen2Config(
        vocab_size=len(tokenizer),
        hidden_size=m.hidden_size,
        intermediate_size=m.intermediate_size,
        num_hidden_layers=m.num_layers,
        num_attention_heads=m.num_heads,
        num_key_value_heads=m.num_kv_heads,
        max_position_embeddings=m.max_position_embeddings,
        tie_word_embeddings=m.tie_word_embeddings,
        pad_token_id=tokenizer.pad_token_id,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
    )
    return Qwen2ForCausalLM(qc)


def _assemble(
    cfg: ModelConfig, vision: PreTrainedModel, lm: PreTrainedModel, image_token_id: int
) -> LlavaForConditionalGeneration:
    lc = LlavaConfig(
        vision_config=vision.config.to_dict(),
        text_config=lm.config.to_dict(),
        image_token_index=image_token_id,
        image_seq_length=num_image_tokens(vision.config, cfg.vision_feature_select_strategy),
        projector_hidden_act=cfg.projector_act,
        vision_feature_layer=cfg.vision_feature_layer,
        vision_feature_select_strategy=cfg.vision_feature_select_strategy,
        tie_word_embeddings=bool(lm.config.tie_word_embeddings),
    )
    # Build the shell without allocating or initialising weights, then plug in the (loaded or fresh) parts.
    with torch.device("meta"):
        model = LlavaForConditionalGeneration(lc)
    model.model.vision_tower = vision
    model.model.language_model = lm.model
    model.lm_head = lm.lm_head
    projector = LlavaMultiModalProjector(lc)
    model.model.multi_modal_projector = projector.to(next(lm.parameters()).dtype)
    if lm.config.tie_word_embeddings:
        model.lm_head.weight = model.model.language_model.embed_tokens.weight
    meta = [n for n, p in [*model.named_parameters(), *model.named_buffers()] if p.is_meta]
    if meta:
        raise RuntimeError(f"build_vla: parameters left uninitialised: {meta[:5]}")
    return model


def add_fovea(model: PreTrainedModel, fovea: FoveaSettings) -> bool:
    """Give a built or loaded LLaVA's keypoint tower the fovea ``fovea``
    (:class:`~rosa.model.config.FoveaSettings`) unless it has one: the tower is rebuilt with the fovea fields, every
    existing weight copied over, the fovea's own parameters freshly initialised. True when the tower changed (the
    caller's processor then needs the new ``num_image_tokens`` and input size)."""
    if not isinstance(model, LlavaForConditionalGeneration):  # Image-BC's head is sized by the token count
        raise ValueError(f"add_fovea: expected a LLaVA model, got {type(model).__name__}")
    tower = model.model.vision_tower
    if not isinstance(tower, KeypointVisionModel):
        raise ValueError(f"add_fovea: only the keypoint tower has a fovea, got {type(tower).__name__}")
    if tower.config.fovea_tokens > 0:
        return False
    vc = KeypointVisionConfig(**{**tower.config.to_dict(), **fovea.tower_fields()})
    new = KeypointVisionModel(vc).to(dtype=next(tower.parameters()).dtype)
    missing, unexpected = new.load_state_dict(tower.state_dict(), strict=False)
    if unexpected or any(not k.startswith("fovea_") for k in missing):
        raise RuntimeError(f"add_fovea: weights do not match (missing {missing}, unexpected {unexpected})")
    new.train(tower.training)
    model.model.vision_tower = new
    model.config.vision_config = vc
    model.config.image_seq_length = vc.num_image_tokens
    return True


def apply_training_options(model: nn.Module, cfg: ModelConfig, kbit: bool = False) -> nn.Module:
    """Apply ``cfg.freeze_vision`` and ``cfg.lora`` to a built or loaded VLA (returns the model to train);
    ``kbit``: its LM was loaded quantised, so it is prepared for LoRA on a k-bit base first."""
    family = family_of(model)
    if kbit:
        model = prepare_for_kbit_training(model)
    if cfg.freeze_vision:
        for p in family.vision_parameters(model):
            p.requires_grad_(False)
    if cfg.lora is None:
        return model
    names = "|".join(cfg.lora.target_modules)
    lora = LoraConfig(
        r=cfg.lora.r,
        lora_alpha=cfg.lora.alpha,
        lora_dropout=cfg.lora.dropout,
        # Only the language model's projections (not the vision tower's q/k/v).
        target_modules=rf".*{family.language_model_attr}.*\.({names})",
        # The projector trains fully; as a module to save, its trained copy is part of the adapter files, so
        # base + adapter is the whole trained model.
        modules_to_save=[family.projector_attr],
    )
    return get_peft_model(model, lora)


def _from_vlm_checkpoint(
    cfg: ModelConfig, dtype: torch.dtype, quant: Any
) -> tuple[PreTrainedModel, PreTrainedTokenizerBase, ImageConfig, PromptTemplate, ModelConfig]:
    """``cfg.llava_id``'s model and tokenizer with ROSA's tokens, its image settings and chat template, and
    ``cfg`` with the checkpoint's feature selection (a LLaVA's projector was trained on those features)."""
    model, tokenizer, family = load_vlm_checkpoint(cfg.llava_id, dtype, quant)
    extend_vocab(model, tokenizer, cfg.bins, cfg.action_embedding_init, family)
    ids = SpecialIds.of(tokenizer, cfg.bins, family.image_token)
    template = PromptTemplate.from_chat_template(
        tokenizer, checkpoint_chat_template(cfg.llava_id, tokenizer), image_token=family.image_token
    )
    if family is LLAVA:
        model.config.image_token_id = ids.image
        cfg = cfg.replace(
            vision_feature_layer=int(model.config.vision_feature_layer),
            vision_feature_select_strategy=model.config.vision_feature_select_strategy,
        )
        vision = model.model.vision_tower
        model.config.image_seq_length = num_image_tokens(vision.config, cfg.vision_feature_select_strategy)
        image = _image_config(vision, cfg)
    else:
        # The family's own placeholder keeps its id; its processor says how many tokens an image takes.
        image, n_tokens = family.checkpoint_image(resolve(cfg.llava_id), model, cfg.image_size)
        model.config.image_seq_length = n_tokens
    return model, tokenizer, image, template, cfg


def _from_parts(
    cfg: ModelConfig, instructions: Sequence[str], dtype: torch.dtype, quant: Any
) -> tuple[LlavaForConditionalGeneration, PreTrainedTokenizerBase, ImageConfig]:
    """A LLaVA assembled from a vision tower and an LM (each pretrained or from config), and its image settings."""
    vision = load_vision_tower(cfg.vision_id, dtype) if cfg.vision_id else _vision_from_config(cfg).to(dtype)
    if cfg.lm_id:
        lm_source = resolve(cfg.lm_id)
        lm = AutoModelForCausalLM.from_pretrained(
            lm_source, dtype=dtype, **({} if quant is None else {"quantization_config": quant})
        )
        tokenizer = AutoTokenizer.from_pretrained(lm_source)
    else:
        tokenizer = build_tiny_tokenizer(instruction_corpus(instructions), bins=cfg.bins)
        lm = _tiny_lm(cfg, tokenizer).to(dtype)
    ids_before = len(tokenizer)
    model = _assemble(cfg, vision, lm, image_token_id=0)
    if cfg.lm_id:
        extend_vocab(model, tokenizer, cfg.bins, cfg.action_embedding_init)
    elif len(tokenizer) != ids_before:
        raise RuntimeError("build_vla: tiny tokenizer changed size during assembly")
    elif cfg.action_embedding_init == "ordinal":
        init_action_rows(model, SpecialIds.of(tokenizer, cfg.bins).actions.tolist(), "ordinal")
    model.config.image_token_id = SpecialIds.of(tokenizer, cfg.bins).image
    return model, tokenizer, _image_config(vision, cfg)


# --------------------------------------------------------------------------- public API
def build_vla(
    cfg: ModelConfig, bounds: Bounds, instructions: Sequence[str] = (), load_in: str = "full"
) -> tuple[nn.Module, RosaProcessor]:
    """A LLaVA VLA and its processor; ``instructions`` feed the tiny tokenizer's corpus (unused when pretrained).

    With ``cfg.lora`` the model is a peft ``PeftModel`` (LoRA on the LM, projector trainable);
    :func:`~rosa.model.checkpoint.save_vla` merges it into a plain LLaVA checkpoint. ``load_in`` "8bit"/"4bit":
    the pretrained LM (``lm_id``, or ``llava_id`` less its tower and projector) is loaded quantised
    (rosa.model.memory).
    """
    if cfg.arch != "llava":
        raise ValueError(
            f"build_vla: expected a config with arch='llava', got {cfg.arch!r} (use build_imagebc)"
        )
    if not isinstance(bounds, Bounds):
        raise TypeError(f"build_vla: expected rosa.core.Bounds, got {type(bounds).__name__}")
    dtype = _DTYPES[cfg.dtype]
    quant = _quantization(cfg, load_in, dtype)
    template: PromptTemplate | None = None
    if cfg.llava_id is not None:
        model, tokenizer, image, template, cfg = _from_vlm_checkpoint(cfg, dtype, quant)
    else:
        model, tokenizer, image = _from_parts(cfg, instructions, dtype, quant)
    if model.get_input_embeddings().weight.shape[0] < len(tokenizer):
        raise RuntimeError("build_vla: embedding matrix smaller than the tokenizer")
    model.config.get_text_config().vocab_size = model.get_input_embeddings().weight.shape[0]
    processor = RosaProcessor(
        tokenizer=tokenizer,
        bounds=bounds,
        image=image,
        num_image_tokens=int(model.config.image_seq_length),
        template=template,
        bins=cfg.bins,
        model_config=cfg.to_dict(),
    )
    return apply_training_options(model, cfg, kbit=quant is not None), processor


def _quantization(cfg: ModelConfig, load_in: str, dtype: torch.dtype) -> Any:
    """The ``BitsAndBytesConfig`` for ``load_in`` (None for "full"), checked against what the config loads."""
    if load_in == "full":
        return None
    check_load_in(load_in, cfg.lora is not None)
    if not (cfg.lm_id or cfg.llava_id):
        raise ValueError(
            f"load_in {load_in}: preset {cfg.name!r} builds its LM from config, so there are no pretrained "
            "weights to quantise; expected a config with lm_id or llava_id"
        )
    return quantization_config(load_in, dtype, skip=KEEP_FULL_PRECISION if cfg.llava_id else ())


def build_imagebc(
    cfg: ModelConfig, bounds: Bounds, instructions: Sequence[str] = ()
) -> tuple[nn.Module, ImageBCProcessor]:
    """The Image-BC reference model and its processor (same data and policy API as the VLA)."""
    if cfg.arch != "imagebc":
        raise ValueError(f"build_imagebc: expected a config with arch='imagebc', got {cfg.arch!r}")
    tokenizer = build_tiny_tokenizer(instruction_corpus(instructions), bins=cfg.bins)
    vision = _vision_from_config(cfg)
    bc = ImageBCConfig(
        vision_config=vision.config.to_dict(),
        vocab_size=len(tokenizer),
        pad_token_id=tokenizer.pad_token_id,
        text_hidden_size=cfg.lm.hidden_size,
        head_hidden=cfg.head_hidden,
        gripper_loss_weight=cfg.gripper_loss_weight,
    )
    model = ImageBCModel(bc)
    processor = ImageBCProcessor(
        tokenizer=tokenizer,
        bounds=bounds,
        image=_image_config(vision, cfg),
        num_image_tokens=0,
        bins=cfg.bins,
        model_config=cfg.to_dict(),
    )
    return model, processor


def build_model(
    cfg: ModelConfig, bounds: Bounds, instructions: Sequence[str] = (), load_in: str = "full"
) -> tuple[nn.Module, RosaProcessor]:
    """``build_vla`` or ``build_imagebc`` according to ``cfg.arch`` (``load_in``: the VLA's, see build_vla)."""
    if cfg.arch == "llava":
        return build_vla(cfg, bounds, instructions, load_in)
    if load_in != "full":
        raise ValueError(f"load_in {load_in}: Image-BC has no pretrained LM to quantise; expected 'full'")
    return build_imagebc(cfg, bounds, instructions)
