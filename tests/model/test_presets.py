import dataclasses

import pytest
import torch

from rosa.model import ModelConfig, build_model, get_preset, preset_names
from tests.model.helpers import INSTRUCTIONS, bounds, rows


@pytest.mark.parametrize("name", ["xs", "s", "xs-clip", "xs-vit", "imagebc"])
def test_preset_builds_and_gives_a_finite_loss(name):
    torch.manual_seed(0)
    model, processor = build_model(get_preset(name), bounds(), INSTRUCTIONS)
    batch = processor(rows(2, size=64))
    loss = model(**batch).loss
    assert loss.ndim == 0 and torch.isfinite(loss)


def test_xs_vit_is_a_patch_token_llava_read_as_llava_15_reads_clip():
    model, processor = build_model(get_preset("xs-vit"), bounds(), INSTRUCTIONS)
    assert model.config.vision_config.model_type == "clip_vision_model"
    assert (
        model.config.vision_feature_layer == -2 and model.config.vision_feature_select_strategy == "default"
    )
    assert processor.num_image_tokens == (96 // 16) ** 2  # patches only: the CLS token is dropped
    assert type(model.model.multi_modal_projector.act).__name__ == "GELUActivation"


def test_xs_parameter_count():
    model, _ = build_model(get_preset("xs"), bounds(), INSTRUCTIONS)
    n = sum(p.numel() for p in model.parameters())
    print(f"xs parameters: {n:,}")
    assert 3.2e6 <= n <= 4.0e6


def test_xs_uses_the_keypoint_tower_with_its_last_layer():
    model, processor = build_model(get_preset("xs"), bounds(), INSTRUCTIONS)
    assert model.config.vision_config.model_type == "rosa_keypoint_vision"
    assert model.config.vision_feature_layer == -1
    assert model.config.vision_feature_select_strategy == "full"
    assert (
        processor.num_image_tokens
        == model.config.vision_config.num_keypoints
        == model.config.image_seq_length
    )


def test_paper_preset_is_config_only():
    cfg = get_preset("paper")
    assert cfg.vision_id == "openai/clip-vit-large-patch14-336"
    assert cfg.lm_id == "Qwen/Qwen2.5-7B-Instruct"
    assert cfg.projector_act == "gelu" and cfg.pretrained
    assert cfg.vision_feature_layer == -2 and cfg.vision_feature_select_strategy == "default"


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(ValueError, match="xs"):
        get_preset("nope")
    assert {"xs", "s", "xs-clip", "imagebc", "paper"} <= set(preset_names())


def test_config_round_trips_and_is_frozen():
    cfg = get_preset("s")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.image_size = 1  # type: ignore[misc]
    with pytest.raises(ValueError, match="arch"):
        ModelConfig(arch="gpt")


def test_tiny_siglip_tower_builds():
    cfg = get_preset("xs-clip").replace(tower="siglip", vision_feature_select_strategy="full")
    model, processor = build_model(cfg, bounds(), INSTRUCTIONS)
    assert model.config.vision_config.model_type == "siglip_vision_model"
    assert processor.num_image_tokens == (96 // 16) ** 2  # no CLS token
    assert torch.isfinite(model(**processor(rows(2))).loss)
