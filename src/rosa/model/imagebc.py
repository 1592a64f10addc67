"""Image-BC: the paper's non-VLA reference (Tab. 3), a direct regressor from image + instruction to the target.

Image -> keypoint CNN tower (:mod:`rosa.model.tower`, spatial-softmax keypoints, flattened) ; instruction ->
masked mean of token embeddings (the same text tokenizer as the tiny VLA) ; both -> MLP head -> 6 pose values
normalised to ``[-1, 1]`` by the Bounds (see :class:`~rosa.model.processor.ImageBCProcessor`) + 1 gripper
logit. Loss: MSE on the pose + ``gripper_loss_weight`` x BCE on the gripper. It takes the same batches as the
VLA processor produces for it and returns ``.loss``, so the trainer is the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from transformers import AutoConfig, AutoModel, PretrainedConfig, PreTrainedModel
from transformers.utils import ModelOutput

from rosa.core import GRIPPER_DIM, POSE_DIM
from rosa.model.tower import KeypointVisionConfig, KeypointVisionModel

MODEL_TYPE = "rosa_imagebc"


class ImageBCConfig(PretrainedConfig):
    model_type = MODEL_TYPE

    vision_config: dict | PretrainedConfig | None = None
    vocab_size: int = 1024
    pad_token_id: int | None = 0
    text_hidden_size: int = 256
    head_hidden: int = 256
    gripper_loss_weight: float = 1.0
    initializer_range: float = 0.02

    def __post_init__(self, **kwargs) -> None:
        if isinstance(self.vision_config, dict):
            vc = {k: v for k, v in self.vision_config.items() if k != "model_type"}
            self.vision_config = KeypointVisionConfig(**vc)
        elif self.vision_config is None:
            self.vision_config = KeypointVisionConfig()
        super().__post_init__(**kwargs)

    def to_dict(self) -> dict:
        d = super().to_dict()
        if isinstance(self.vision_config, PretrainedConfig):
            d["vision_config"] = self.vision_config.to_dict()
        return d


@dataclass
class ImageBCOutput(ModelOutput):
    loss: torch.Tensor | None = None
    prediction: torch.Tensor | None = None  # (B, 7): normalised pose, gripper logit


class ImageBCModel(PreTrainedModel):
    config_class = ImageBCConfig
    config: ImageBCConfig
    base_model_prefix = "imagebc"
    main_input_name = "pixel_values"
    input_modalities = ("image", "text")

    def __init__(self, config: ImageBCConfig) -> None:
        super().__init__(config)
        self.vision = KeypointVisionModel(config.vision_config)
        self.embed = nn.Embedding(config.vocab_size, config.text_hidden_size, padding_idx=config.pad_token_id)
        vc = config.vision_config
        n_in = vc.num_image_tokens * vc.hidden_size + config.text_hidden_size
        h = config.head_hidden
        self.head = nn.Sequential(
            nn.Linear(n_in, h), nn.GELU(), nn.Linear(h, h), nn.GELU(), nn.Linear(h, POSE_DIM)
        )
        self.post_init()

    def forward(
        self,
        pixel_values: torch.Tensor,
        input_ids: torch.Tensor,
        attention_mask: torch.Tensor | None = None,
        targets: torch.Tensor | None = None,
        **kwargs,
    ) -> ImageBCOutput:
        tokens = self.vision(pixel_values).last_hidden_state  # (B, K, D)
        mask = torch.ones_like(input_ids) if attention_mask is None else attention_mask
        m = mask.unsqueeze(-1).to(tokens.dtype)
        text = (self.embed(input_ids) * m).sum(1) / m.sum(1).clamp(min=1.0)
        pred = self.head(torch.cat([tokens.flatten(1), text], dim=-1))
        loss = None
        if targets is not None:
            t = targets.to(pred.dtype)
            pose = F.mse_loss(pred[:, :GRIPPER_DIM], t[:, :GRIPPER_DIM])
            grip = F.binary_cross_entropy_with_logits(pred[:, GRIPPER_DIM], t[:, GRIPPER_DIM])
            loss = pose + self.config.gripper_loss_weight * grip
        return ImageBCOutput(loss=loss, prediction=pred)


def _register() -> None:
    try:
        AutoConfig.register(MODEL_TYPE, ImageBCConfig)
        AutoModel.register(ImageBCConfig, ImageBCModel)
    except ValueError:  # already registered
        pass


_register()
