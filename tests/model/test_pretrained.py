"""Pretrained parts load through the same from_pretrained path as hub ids (here: tiny checkpoints on disk)."""

import pytest
import torch
from safetensors.torch import load_file
from transformers import AutoTokenizer, LlavaForConditionalGeneration

from rosa.model import build_vla, get_preset, save_vla
from rosa.model.images import ImageConfig
from rosa.model.prompt import PromptTemplate
from tests.model.helpers import INSTRUCTIONS, bounds, rows, save_tiny_clip, save_tiny_llava, save_tiny_qwen2


def _cfg(**kw):
    return get_preset("xs-clip").replace(
        vision_feature_layer=-2, vision_feature_select_strategy="default", **kw
    )


def test_vision_tower_and_lm_from_local_checkpoints(tmp_path):
    clip_dir = save_tiny_clip(tmp_path / "clip", image_size=64)
    lm_dir = save_tiny_qwen2(tmp_path / "lm")
    model, processor = build_vla(_cfg(vision_id=str(clip_dir), lm_id=str(lm_dir)), bounds())
    saved = load_file(str(clip_dir / "model.safetensors"))
    tower = model.model.vision_tower.state_dict()
    assert all(torch.equal(tower[k], v) for k, v in saved.items())
    lm_saved = load_file(str(lm_dir / "model.safetensors"))
    lm = model.model.language_model.state_dict()
    assert torch.equal(
        lm["layers.0.self_attn.q_proj.weight"], lm_saved["model.layers.0.self_attn.q_proj.weight"]
    )
    # Image size and normalisation come from the checkpoint, not from the preset's 96 px.
    assert processor.image.size == 64 and processor.image.mean == (0.1, 0.2, 0.3)
    assert processor.num_image_tokens == (64 // 16) ** 2  # CLS dropped ("default")
    batch = processor(rows(2, size=80))
    assert batch["pixel_values"].shape == (2, 3, 64, 64)
    assert torch.isfinite(model(**batch).loss)


def test_vision_half_of_a_full_clip_checkpoint(tmp_path):
    clip_dir = save_tiny_clip(tmp_path / "clip", image_size=32, full=True)
    model, processor = build_vla(_cfg(vision_id=str(clip_dir)), bounds())
    saved = load_file(str(clip_dir / "model.safetensors"))
    tower = model.model.vision_tower.state_dict()
    vision = {k.removeprefix("vision_model."): v for k, v in saved.items() if k.startswith("vision_model.")}
    assert vision and all(torch.equal(tower[k.removeprefix("vision_model.")], v) for k, v in vision.items())
    assert torch.isfinite(model(**processor(rows(2, size=32))).loss)


def test_whole_llava_checkpoint(tmp_path):
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds())
    save_vla(model, processor, tmp_path / "llava")
    again, processor2 = build_vla(get_preset("xs").replace(llava_id=str(tmp_path / "llava")), bounds())
    assert len(processor2.tokenizer) == len(processor.tokenizer)  # nothing re-added
    batch = processor(rows(2))
    model.eval(), again.eval()
    with torch.no_grad():
        torch.testing.assert_close(again(**batch).logits, model(**batch).logits)


# --------------------------------------------------------------------------- llava-hf style checkpoints
@pytest.mark.parametrize("text", ["llama", "qwen2"])
@pytest.mark.parametrize("legacy", [False, True], ids=["processor_config", "preprocessor_config"])
def test_llava_hf_checkpoint_keeps_its_vocabulary_and_preprocessing(tmp_path, text, legacy):
    ckpt = save_tiny_llava(tmp_path / "llava", text=text, mean=0.5, legacy_processor_file=legacy)
    old_tok = AutoTokenizer.from_pretrained(ckpt)
    old_weights = load_file(str(ckpt / "model.safetensors"))
    model, processor = build_vla(get_preset("xs").replace(llava_id=str(ckpt)), bounds())
    # Normalisation and size are the checkpoint's (mean 0.5, std 0.25, 32 px), not CLIP's defaults.
    assert processor.image == ImageConfig(32, (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    # The vocabulary is kept: every old token keeps its id; the 256 action tokens come after it.
    new_vocab = processor.tokenizer.get_vocab()
    assert all(new_vocab[t] == i for t, i in old_tok.get_vocab().items())
    actions = processor.ids.actions
    assert len(actions) == 256 and actions.min() >= len(old_tok) and len(set(actions.tolist())) == 256
    # The checkpoint's own <image> token is the one the prompt uses.
    assert processor.ids.image == old_tok.convert_tokens_to_ids("<image>")
    emb = model.get_input_embeddings().weight
    old_emb = old_weights["language_model.model.embed_tokens.weight"]  # llava-hf key layout
    assert emb.shape[0] >= len(processor.tokenizer) > old_emb.shape[0]
    # Resized; the tokenizer's rows are untouched (the padding rows past it may hold new tokens).
    assert torch.equal(emb[: len(old_tok)], old_emb[: len(old_tok)])
    # Feature selection and the chat template's layout come from the checkpoint.
    assert model.config.vision_feature_layer == -2
    assert processor.num_image_tokens == (32 // 8) ** 2  # CLS dropped ("default")
    assert processor.template == PromptTemplate(
        prefix="USER: ", after_image="\n", after_instruction=" ASSISTANT:", image_first=True
    )
    batch = processor(rows(2, size=40))
    assert batch["pixel_values"].shape == (2, 3, 32, 32)
    assert torch.isfinite(model(**batch).loss)


def test_a_saved_vla_opens_with_transformers_auto_classes(tmp_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    ckpt = save_tiny_llava(tmp_path / "llava")
    model, processor = build_vla(get_preset("xs").replace(llava_id=str(ckpt)), bounds())
    save_vla(model, processor, tmp_path / "vla")
    hf = AutoProcessor.from_pretrained(tmp_path / "vla")
    ip = hf.image_processor
    assert tuple(ip.image_mean) == processor.image.mean and tuple(ip.image_std) == processor.image.std
    assert ip.crop_size["height"] == processor.image.size
    # Its chat template renders rosa's prompt: the same ids, <image> expanded to as many tokens.
    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": INSTRUCTIONS[0]}]}]
    text = hf.apply_chat_template(messages, add_generation_prompt=True)
    image = rows(1, size=32)[0]["image"]
    enc = hf(images=[image], text=text, return_tensors="pt")
    assert enc["input_ids"][0].tolist() == processor.prompt_ids(INSTRUCTIONS[0])
    # Read back, the saved chat template gives the same rosa template.
    assert PromptTemplate.from_chat_template(processor.tokenizer, hf.chat_template) == processor.template
    auto = AutoModelForImageTextToText.from_pretrained(tmp_path / "vla").eval()
    assert isinstance(auto, LlavaForConditionalGeneration)
    batch = processor(rows(2, size=32))
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(auto(**batch).logits, model(**batch).logits)


def test_a_tiny_rosa_vla_opens_with_auto_processor_too(tmp_path):
    from transformers import AutoProcessor

    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds())  # keypoint tower: not a patch ViT
    save_vla(model, processor, tmp_path / "vla")
    hf = AutoProcessor.from_pretrained(tmp_path / "vla")
    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": INSTRUCTIONS[1]}]}]
    text = hf.apply_chat_template(messages, add_generation_prompt=True)
    enc = hf(images=[rows(1)[0]["image"]], text=text, return_tensors="pt")
    assert enc["input_ids"][0].tolist() == processor.prompt_ids(INSTRUCTIONS[1])


def test_a_checkpoint_that_is_not_llava_is_refused_clearly(tmp_path):
    lm_dir = save_tiny_qwen2(tmp_path / "lm")
    with pytest.raises(
        ValueError, match="model_type 'qwen2' is not a supported vision-language family.*llava"
    ):
        build_vla(get_preset("xs").replace(llava_id=str(lm_dir)), bounds())
    with pytest.raises(FileNotFoundError, match="not a model checkpoint"):
        build_vla(get_preset("xs").replace(llava_id=str(tmp_path)), bounds())
    with pytest.raises(FileNotFoundError, match="not a hub id"):
        build_vla(get_preset("xs").replace(llava_id=str(tmp_path / "missing" / "dir")), bounds())
