"""Pretrained parts load through the same from_pretrained path as hub ids (here: tiny checkpoints on disk)."""

import torch
from safetensors.torch import load_file

from rosa.model import build_vla, get_preset, save_vla
from tests.model.helpers import bounds, rows, save_tiny_clip, save_tiny_qwen2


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
