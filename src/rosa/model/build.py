"""Build, save and load ROSA models: ``build_vla`` / ``build_imagebc`` -> ``(model, processor)``.

A VLA is a ``transformers.LlavaForConditionalGeneration``: vision tower -> 2-layer GELU MLP projector ->
Qwen2 causal LM (paper Sec. 3.2-3.3). Its three parts are made separately and assembled in one way:

* vision tower: ``ModelConfig.vision_id`` (hub id, local dir or ``bundled:<name>``, loaded with
  ``from_pretrained``; a full CLIP/SigLIP checkpoint contributes its vision half) or, without one, from config --
  the keypoint CNN (:mod:`rosa.model.tower`) or a tiny CLIP/SigLIP ViT;
* language model: ``ModelConfig.lm_id`` (its tokenizer comes along, ROSA tokens are appended and the
  embeddings resized) or a from-config Qwen2 with a BPE tokenizer trained on the instruction corpus;
* projector: always new.

``ModelConfig.llava_id`` loads a whole VLM checkpoint (and its tokenizer) instead: a LLaVA, or another
family registered in :mod:`rosa.model.families` (Idefics3, Qwen2-VL), whose own architecture, processor
settings and chat template are kept. A checkpoint written by :func:`save_vla` is self-contained (weights,
tokenizer, bounds.json, rosa_processor.json with the prompt template and image preprocessing) and reloads with
:func:`load_vla` -- or, for the model alone, with ``AutoModelForImageTextToText.from_pretrained`` after
``import rosa``.

Which model a name refers to (a ``bundled:<name>`` VLM of the package, a local directory, or a hub id) is decided by
:func:`rosa.model.locate.locate` for every loader here, so a path that does not exist fails at once, naming it, and
never goes to the network.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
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

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.core import Bounds
from rosa.model.config import ModelConfig
from rosa.model.families import LLAVA, Family, family_for_model_type, family_of
from rosa.model.locate import locate, resolve
from rosa.model.processor import (
    CLIP_MEAN,
    CLIP_STD,
    HALF,
    PROCESSOR_FILE,
    ImageBCProcessor,
    ImageConfig,
    RosaProcessor,
    triple,
)
from rosa.model.prompt import PromptTemplate
from rosa.model.text import SpecialIds, add_rosa_tokens, build_tiny_tokenizer, instruction_corpus
from rosa.model.tower import KeypointVisionConfig, num_image_tokens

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


# transformers < 5 wrote the image processor alone to preprocessor_config.json; transformers 5 writes the
# whole processor to processor_config.json with the image processor nested under "image_processor".
_PROCESSOR_FILES = ("preprocessor_config.json", "processor_config.json")


def _checkpoint_file(name_or_path: str, filename: str) -> Path | None:
    """``filename`` of a local (or bundled) checkpoint directory, or of a hub id from the local cache only (never the
    network); None where it has none."""
    ref = locate(name_or_path)
    if ref.path is not None:
        path = ref.path / filename
        return path if path.is_file() else None
    try:
        from huggingface_hub import hf_hub_download

        return Path(hf_hub_download(name_or_path, filename, local_files_only=True))
    except Exception:  # noqa: BLE001 - not cached (or not a hub id): the caller falls back to defaults
        return None


def image_processor_config(name_or_path: str) -> dict[str, Any] | None:
    """The image processor settings (``image_mean``, ``image_std``, ``size``, ...) a checkpoint was saved with,
    whichever processor file transformers wrote; None if it has neither."""
    for filename in _PROCESSOR_FILES:
        path = _checkpoint_file(name_or_path, filename)
        if path is None:
            continue
        d = json.loads(path.read_text())
        nested = d.get("image_processor")
        if isinstance(nested, dict):
            return nested
        if "image_mean" in d or "image_processor_type" in d:
            return d
    return None


def checkpoint_chat_template(name_or_path: str, tokenizer: PreTrainedTokenizerBase) -> str | None:
    """The chat template a checkpoint carries: the processor's (chat_template.jinja / .json, or a key of
    processor_config.json), else the tokenizer's."""
    path = _checkpoint_file(name_or_path, "chat_template.jinja")
    if path is not None:
        return path.read_text()
    path = _checkpoint_file(name_or_path, "chat_template.json")
    if path is not None:
        return json.loads(path.read_text()).get("chat_template")
    path = _checkpoint_file(name_or_path, "processor_config.json")
    if path is not None and isinstance(json.loads(path.read_text()).get("chat_template"), str):
        return json.loads(path.read_text())["chat_template"]
    template = getattr(tokenizer, "chat_template", None)
    return template if isinstance(template, str) else None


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


def ordinal_code(bins: int, dim: int) -> torch.Tensor:
    """``(bins, dim)`` unit-variance Fourier code of the bin index: row ``i`` is ``[cos(w_k i), sin(w_k i)]`` with
    ``w_k = pi k / (bins - 1)``, k = 1..dim/2. Dot products depend only on ``|i - j|`` and peak at ``i == j``, so
    nearby bins are similar and far ones are not."""
    k = torch.arange(1, dim // 2 + 1, dtype=torch.float64)
    ang = torch.arange(bins, dtype=torch.float64)[:, None] * (torch.pi * k / max(bins - 1, 1))[None]
    code = torch.cat([torch.cos(ang), torch.sin(ang)], dim=1) * (2**0.5)
    if code.shape[1] < dim:  # odd dim
        code = torch.cat([code, torch.zeros(bins, dim - code.shape[1], dtype=code.dtype)], dim=1)
    return code.float()


def _init_action_rows(
    model: LlavaForConditionalGeneration, action_ids: Sequence[int], how: str, reference: int | None = None
) -> None:
    """Initialise the ``<act_i>`` rows of the input (and, if untied, output) embeddings.

    ``reference``: rows ``[0, reference)`` are an existing (pretrained) vocabulary; new rows start at its mean
    (plus the ordinal code at its spread). Without it (a from-scratch LM) the code alone, at the init's scale.
    """
    idx = torch.as_tensor(list(action_ids))
    with torch.no_grad():
        for emb in {model.get_input_embeddings().weight, model.get_output_embeddings().weight}:
            old = emb[:reference] if reference else emb
            base = old.mean(0, keepdim=True) if reference else torch.zeros_like(emb[:1])
            rows = base.expand(len(idx), -1).clone()
            if how == "ordinal":
                rows += ordinal_code(len(idx), emb.shape[1]).to(emb) * old.std()
            emb[idx] = rows.to(emb.dtype)


def _init_other_new_rows(model: LlavaForConditionalGeneration, old_len: int, new_ids: Sequence[int]) -> None:
    """Appended non-action tokens (<image>, <pad>) start at the mean embedding of the existing vocabulary."""
    if not new_ids:
        return
    idx = torch.tensor(sorted(new_ids))
    with torch.no_grad():
        for emb in {model.get_input_embeddings().weight, model.get_output_embeddings().weight}:
            emb[idx] = emb[:old_len].mean(0, keepdim=True).to(emb.dtype)


def _extend_vocab(
    model: PreTrainedModel,
    tokenizer: PreTrainedTokenizerBase,
    bins: int,
    action_init: str,
    family: Family = LLAVA,
) -> None:
    """Append ROSA's tokens to a pretrained vocabulary and resize the embeddings; old ids are untouched."""
    old_len = len(tokenizer)
    add_rosa_tokens(tokenizer, bins, family.image_token)
    new_ids = set(range(old_len, len(tokenizer)))
    rows = model.get_input_embeddings().weight.shape[0]
    # Checkpoints often pad the embedding matrix beyond the tokenizer (Qwen2.5: 152064 rows, 151665 tokens);
    # never shrink it, only grow it when the new ids do not fit.
    if len(tokenizer) > rows:
        model.resize_token_embeddings(len(tokenizer), mean_resizing=False)
    actions = [int(i) for i in SpecialIds.of(tokenizer, bins, family.image_token).actions]
    _init_other_new_rows(model, old_len, sorted(new_ids - set(actions)))
    if new_ids & set(actions):  # a checkpoint that already has the action tokens keeps their trained rows
        _init_action_rows(model, actions, action_init, reference=old_len)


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


def add_fovea(model: PreTrainedModel, fovea) -> bool:
    """Give a built or loaded LLaVA's keypoint tower the fovea ``fovea``
    (:class:`~rosa.model.config.FoveaSettings`) unless it has one: the tower is rebuilt with the fovea fields, every
    existing weight copied over, the fovea's own parameters freshly initialised. True when the tower changed (the
    caller's processor then needs the new ``num_image_tokens`` and input size)."""
    from rosa.model.tower import KeypointVisionModel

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
        from rosa.model.memory import prepare_for_kbit_training

        model = prepare_for_kbit_training(model)
    if cfg.freeze_vision:
        for p in family.vision_parameters(model):
            p.requires_grad_(False)
    if cfg.lora is None:
        return model
    from peft import LoraConfig, get_peft_model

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


# --------------------------------------------------------------------------- public API
def build_vla(
    cfg: ModelConfig, bounds: Bounds, instructions: Sequence[str] = (), load_in: str = "full"
) -> tuple[nn.Module, RosaProcessor]:
    """A LLaVA VLA and its processor; ``instructions`` feed the tiny tokenizer's corpus (unused when pretrained).

    With ``cfg.lora`` the model is a peft ``PeftModel`` (LoRA on the LM, projector trainable);
    :func:`save_vla` merges it into a plain LLaVA checkpoint. ``load_in`` "8bit"/"4bit": the pretrained LM
    (``lm_id``, or ``llava_id`` less its tower and projector) is loaded quantised (rosa.model.memory).
    """
    if cfg.arch != "llava":
        raise ValueError(
            f"build_vla: expected a config with arch='llava', got {cfg.arch!r} (use build_imagebc)"
        )
    if not isinstance(bounds, Bounds):
        raise TypeError(f"build_vla: expected rosa.core.Bounds, got {type(bounds).__name__}")
    dtype = _DTYPES[cfg.dtype]
    quant = _quantization(cfg, load_in, dtype)
    template = None
    image: ImageConfig | None = None
    if cfg.llava_id is not None:
        model, tokenizer, family = load_vlm_checkpoint(cfg.llava_id, dtype, quant)
        _extend_vocab(model, tokenizer, cfg.bins, cfg.action_embedding_init, family)
        ids = SpecialIds.of(tokenizer, cfg.bins, family.image_token)
        template = PromptTemplate.from_chat_template(
            tokenizer, checkpoint_chat_template(cfg.llava_id, tokenizer), image_token=family.image_token
        )
        if family is LLAVA:
            model.config.image_token_id = ids.image
            # The feature layer and selection are the checkpoint's: its projector was trained on those features.
            cfg = cfg.replace(
                vision_feature_layer=int(model.config.vision_feature_layer),
                vision_feature_select_strategy=model.config.vision_feature_select_strategy,
            )
            vision = model.model.vision_tower
            model.config.image_seq_length = num_image_tokens(
                vision.config, cfg.vision_feature_select_strategy
            )
        else:
            # The family's own placeholder keeps its id; its processor says how many tokens an image takes.
            image, n_tokens = family.checkpoint_image(resolve(cfg.llava_id), model, cfg.image_size)
            model.config.image_seq_length = n_tokens
    else:
        vision = (
            load_vision_tower(cfg.vision_id, dtype) if cfg.vision_id else _vision_from_config(cfg).to(dtype)
        )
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
            _extend_vocab(model, tokenizer, cfg.bins, cfg.action_embedding_init)
        elif len(tokenizer) != ids_before:
            raise RuntimeError("build_vla: tiny tokenizer changed size during assembly")
        elif cfg.action_embedding_init == "ordinal":
            _init_action_rows(model, SpecialIds.of(tokenizer, cfg.bins).actions.tolist(), "ordinal")
        model.config.image_token_id = SpecialIds.of(tokenizer, cfg.bins).image
    if model.get_input_embeddings().weight.shape[0] < len(tokenizer):
        raise RuntimeError("build_vla: embedding matrix smaller than the tokenizer")
    model.config.get_text_config().vocab_size = model.get_input_embeddings().weight.shape[0]
    processor = RosaProcessor(
        tokenizer=tokenizer,
        bounds=bounds,
        image=image if image is not None else _image_config(vision, cfg),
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
    from rosa.model.memory import KEEP_FULL_PRECISION, check_load_in, quantization_config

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
    from rosa.model.imagebc import ImageBCConfig, ImageBCModel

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


def _plain_model(model: nn.Module) -> PreTrainedModel:
    """A LoRA model merged into a plain copy (the live one keeps training); others as they are."""
    from peft import PeftModel

    if isinstance(model, PeftModel):
        return copy.deepcopy(model).merge_and_unload()
    if not isinstance(model, PreTrainedModel):
        raise TypeError(
            f"save: expected a transformers PreTrainedModel or peft model, got {type(model).__name__}"
        )
    return model


ADAPTER_DIR = "adapter"
"""A LoRA checkpoint's adapter files (peft ``save_pretrained``), beside the merged weights."""
ADAPTER_BASE_FILE = "rosa_base.json"
"""In the adapter directory: where its base model is (see :func:`load_lora_adapter`)."""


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
    from peft import PeftModel

    directory = Path(directory)
    with atomic_dir(directory) as tmp:
        plain = _plain_model(model)
        plain.save_pretrained(tmp)
        processor.save_pretrained(tmp, vision_config=_vision_config_of(plain))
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


def is_adapter_dir(path: str | os.PathLike) -> bool:
    return (Path(path) / "adapter_config.json").is_file() and (Path(path) / ADAPTER_BASE_FILE).is_file()


def load_lora_adapter(
    directory: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[nn.Module, RosaProcessor]:
    """A LoRA checkpoint's adapter form -> ``(PeftModel, RosaProcessor)`` in eval mode: its base model with the
    adapter files of ``directory`` (a checkpoint's ``adapter/``) on top; the processor is the checkpoint's.

    The base is a rosa checkpoint (used as it is) or a LLaVA-family checkpoint, to which ROSA's tokens are
    appended again exactly as training did; either way its vocabulary must be the checkpoint's."""
    from peft import PeftModel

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
        _extend_vocab(model, tokenizer, processor.bins, mc.get("action_embedding_init", "ordinal"), family)
        if family is LLAVA:
            model.config.image_token_id = SpecialIds.of(tokenizer, processor.bins).image
    if tokenizer.get_vocab() != processor.tokenizer.get_vocab():
        raise ValueError(
            f"{directory}: the base model {base} has another vocabulary than the checkpoint it was trained into"
        )
    model = PeftModel.from_pretrained(model, directory)
    return model.to(device).eval(), processor


save_vla = save_model


def _vision_config_of(model: nn.Module) -> Any:
    """A LLaVA's vision config with its feature selection attached (what an HF processor needs); else None."""
    config = getattr(model, "config", None)
    vc = getattr(config, "vision_config", None)
    if vc is None or not hasattr(config, "vision_feature_select_strategy"):  # Image-BC: no LLaVA processor
        return None
    vc = copy.copy(vc)
    vc.vision_feature_select_strategy = config.vision_feature_select_strategy
    return vc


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
    from rosa.model.imagebc import MODEL_TYPE as IMAGEBC_TYPE

    if model_type == IMAGEBC_TYPE:
        return "imagebc"
    family_for_model_type(model_type, str(path))
    return "llava"


def load_model(
    directory: str | os.PathLike, device: str | torch.device = "cpu", dtype: torch.dtype | None = None
) -> tuple[PreTrainedModel, RosaProcessor]:
    """Reload a checkpoint written by :func:`save_model` (VLA or Image-BC), or a bundled VLM (``bundled:xs``), in
    eval mode."""
    from rosa.model.imagebc import ImageBCModel

    directory = _checkpoint_dir(directory)
    arch = checkpoint_arch(directory)
    if arch == "imagebc":
        klass: type = ImageBCModel
    else:
        model_type = json.loads((Path(directory) / "config.json").read_text()).get("model_type")
        family = family_for_model_type(model_type, str(directory))
        klass = LlavaForConditionalGeneration if family is LLAVA else family.model_class()
    kwargs = {} if dtype is None else {"dtype": dtype}
    model = klass.from_pretrained(directory, **kwargs).to(device).eval()
    return model, RosaProcessor.from_pretrained(directory)


def load_vla(
    directory: str | os.PathLike, device: str | torch.device = "cpu", dtype: torch.dtype | None = None
):
    """Reload a VLA checkpoint -> ``(model, RosaProcessor)``; the model is a ``LlavaForConditionalGeneration`` or
    another family's ``*ForConditionalGeneration``."""
    if checkpoint_arch(directory) != "llava":
        raise ValueError(f"{directory}: an Image-BC checkpoint, not a VLA (use load_model)")
    return load_model(directory, device, dtype)


_apply_training_options = apply_training_options  # the name rosa.train first imported
