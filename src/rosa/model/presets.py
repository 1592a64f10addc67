"""Named model configurations.

* ``xs``: the embedded default, a ~3.6M-parameter LLaVA (keypoint CNN tower, 4-layer Qwen2) on 96 px images
  that trains on a laptop CPU.
* ``s``: a larger CPU model (128 px, more keypoints, 6-layer LM).
* ``xs-clip``: ``xs`` with a tiny from-scratch CLIP ViT tower, to compare towers on the learnability benchmark.
* ``xs-vit``: the paper's architecture at tiny scale, a patch-token LLaVA: a CLIP ViT (96 px, 16 px patches: 36
  tokens, as many as ``xs`` has keypoints) read as LLaVA-1.5 reads it (penultimate layer, CLS dropped), the 2-layer
  GELU projector and ``xs``'s LM. Its pretrained VLM is ``bundled/xs-vit`` (the patch size chosen with
  ``benchmarks/patch_tower.py``). A checkpoint is a plain ``LlavaForConditionalGeneration``: no custom code loads.
* ``imagebc``: the non-VLA Image-BC reference (keypoint CNN + instruction embedding + MLP head).
* ``paper``: the paper's model (Sec. 3.3): CLIP ViT-L/14-336 + Qwen2.5-7B-Instruct, 2-layer GELU projector,
  LLaVA-1.5's feature choice (penultimate layer, CLS dropped). Weights load only when the preset is built.
"""

from __future__ import annotations

from rosa.model.config import KeypointTowerSettings, LMSettings, ModelConfig, ViTTowerSettings

PAPER_VISION_ID = "openai/clip-vit-large-patch14-336"
PAPER_LM_ID = "Qwen/Qwen2.5-7B-Instruct"

# The from-scratch ViT of xs-clip and xs-vit, which differ only in how LLaVA reads its tokens.
_TINY_VIT = ViTTowerSettings(patch_size=16, hidden_size=128, num_layers=4, num_heads=4, intermediate_size=512)

_PRESETS: dict[str, ModelConfig] = {
    "xs": ModelConfig(name="xs"),
    "s": ModelConfig(
        name="s",
        image_size=128,
        keypoint=KeypointTowerSettings(
            channels=(32, 64, 128, 128, 256), strides=(2, 2, 1, 2, 1), num_keypoints=48, hidden_size=192
        ),
        lm=LMSettings(hidden_size=384, num_layers=6, num_heads=6, num_kv_heads=2, intermediate_size=1152),
    ),
    "xs-clip": ModelConfig(
        name="xs-clip",
        tower="clip",
        vit=_TINY_VIT,
        vision_feature_layer=-1,
        vision_feature_select_strategy="default",
    ),
    "xs-vit": ModelConfig(
        name="xs-vit",
        tower="clip",
        vit=_TINY_VIT,
        vision_feature_layer=-2,
        vision_feature_select_strategy="default",
    ),
    "imagebc": ModelConfig(name="imagebc", arch="imagebc", head_hidden=256),
    "paper": ModelConfig(
        name="paper",
        image_size=336,
        tower="clip",
        vision_id=PAPER_VISION_ID,
        lm_id=PAPER_LM_ID,
        vision_feature_layer=-2,
        vision_feature_select_strategy="default",
        dtype="bfloat16",
    ),
}


def preset_names() -> list[str]:
    return list(_PRESETS)


def get_preset(name: str) -> ModelConfig:
    """The preset called ``name`` (a ValueError lists the known ones)."""
    try:
        return _PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown model preset {name!r}; expected one of {preset_names()}") from None
