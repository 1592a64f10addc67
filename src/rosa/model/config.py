"""Model configuration: one frozen dataclass describes every architecture rosa builds.

``arch="llava"`` is the ROSA VLA (paper Sec. 3.2): vision tower -> 2-layer GELU MLP projector -> causal LM
that emits 7 action-bin tokens. ``arch="imagebc"`` is the non-VLA Image-BC reference (paper Tab. 3).

Each part is either built from config (random init, the tiny CPU presets) or loaded from a checkpoint given
by a hub id *or* a local path (``vision_id``, ``lm_id``, or ``llava_id`` for a whole LLaVA checkpoint); both
go through the same ``from_pretrained`` calls, so a test can save a tiny model to disk and load it exactly as
the ``paper`` preset would load CLIP ViT-L/14-336 and Qwen2.5-7B.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Arch = Literal["llava", "imagebc"]
TowerKind = Literal["keypoint", "clip", "siglip"]

LM_PROJECTIONS: tuple[str, ...] = (
    "q_proj",
    "k_proj",
    "v_proj",
    "o_proj",
    "gate_proj",
    "up_proj",
    "down_proj",
)


@dataclass(frozen=True)
class LoraSettings:
    """LoRA on the language model's attention and MLP projections (via peft); the projector trains fully."""

    r: int = 16
    alpha: int = 32
    dropout: float = 0.05
    target_modules: tuple[str, ...] = LM_PROJECTIONS


@dataclass(frozen=True)
class KeypointTowerSettings:
    """The coordinate-keeping CNN tower (see :mod:`rosa.model.tower`).

    ``strides`` (2, 2, 1, 1): the spatial softmax runs on a 24x24 map at 96 px (4 px cells). With the old
    (2, 2, 1, 2) -> 12x12 map a 6 px object is under one cell; on the synthetic red-square task Image-BC then
    sat on the predict-the-mean plateau for ~250 steps (one seed >300), at 24x24 for 100-150 (2 seeds).
    """

    channels: tuple[int, ...] = (32, 64, 64, 128)
    strides: tuple[int, ...] = (2, 2, 1, 1)
    num_keypoints: int = 32
    hidden_size: int = 128
    fourier_bands: int = 4
    coord_gain: float = 3.0
    center_features: bool = True


@dataclass(frozen=True)
class FoveaSettings:
    """The keypoint tower's fovea (:mod:`rosa.model.tower`): ``tokens`` more image tokens encoding a crop of the
    ``input_size`` px image (0: ``image_size``) around a soft-argmax location on the tower's last map."""

    tokens: int = 4
    crop: float = 0.3125
    resolution: int = 32
    channels: tuple[int, ...] = (32, 64, 64)
    input_size: int = 0

    def tower_fields(self) -> dict[str, Any]:
        """The :class:`~rosa.model.tower.KeypointVisionConfig` fields these settings set."""
        return {
            "fovea_tokens": int(self.tokens),
            "fovea_crop": float(self.crop),
            "fovea_resolution": int(self.resolution),
            "fovea_channels": [int(c) for c in self.channels],
            "input_size": int(self.input_size),
        }


@dataclass(frozen=True)
class ViTTowerSettings:
    """A from-scratch CLIP/SigLIP ViT (only used when no ``vision_id`` is given)."""

    patch_size: int = 16
    hidden_size: int = 128
    num_layers: int = 4
    num_heads: int = 4
    intermediate_size: int = 512


@dataclass(frozen=True)
class LMSettings:
    """A from-scratch Qwen2 causal LM (only used when no ``lm_id`` is given)."""

    hidden_size: int = 256
    num_layers: int = 4
    num_heads: int = 4
    num_kv_heads: int = 2
    intermediate_size: int = 768
    max_position_embeddings: int = 512
    tie_word_embeddings: bool = True


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to build a model and its processor (together with the dataset's Bounds)."""

    name: str = "xs"
    arch: Arch = "llava"
    image_size: int = 96
    tower: TowerKind = "keypoint"
    keypoint: KeypointTowerSettings = field(default_factory=KeypointTowerSettings)
    # None: no fovea (the paper's tower). Given with --init, it is added to the checkpoint's keypoint tower, its
    # new parameters freshly initialised (rosa.model.build.add_fovea).
    fovea: FoveaSettings | None = None
    vit: ViTTowerSettings = field(default_factory=ViTTowerSettings)
    lm: LMSettings = field(default_factory=LMSettings)
    # Pretrained parts: a hub id or a local directory; None = build from config.
    vision_id: str | None = None
    lm_id: str | None = None
    llava_id: str | None = None
    # LLaVA composition. Our keypoint tower has no CLS token and its last layer is the one with coordinates:
    # "full" + layer -1. LLaVA-1.5 with CLIP uses "default" (drop CLS) + layer -2.
    vision_feature_layer: int = -1
    vision_feature_select_strategy: Literal["default", "full"] = "full"
    projector_act: str = "gelu"
    bins: int = 256
    # "ordinal": the <act_i> embeddings start as a Fourier code of i, so neighbouring bins start out similar and
    # a hidden state can point at a *place* on the bin axis (the LM head is tied for tiny presets); "mean": all
    # start at the mean embedding (for pretrained LMs, on top of it either way).
    action_embedding_init: Literal["ordinal", "mean"] = "ordinal"
    freeze_vision: bool = False
    lora: LoraSettings | None = None
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"
    # Image-BC head.
    head_hidden: int = 256
    gripper_loss_weight: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.fovea, dict):  # from JSON (a saved config, or TrainConfig.extra)
            f = {k: tuple(v) if isinstance(v, list) else v for k, v in self.fovea.items()}
            object.__setattr__(self, "fovea", FoveaSettings(**f))
        if self.fovea is not None:
            if self.tower != "keypoint":
                raise ValueError("ModelConfig.fovea: only the keypoint tower has a fovea")
            if self.fovea.tokens < 1 or not 0.0 < self.fovea.crop <= 2.0 or self.fovea.resolution < 4:
                raise ValueError(
                    f"ModelConfig.fovea: expected tokens >= 1, 0 < crop <= 2, resolution >= 4, got {self.fovea}"
                )
        if self.arch not in ("llava", "imagebc"):
            raise ValueError(f"ModelConfig.arch: expected 'llava' or 'imagebc', got {self.arch!r}")
        if self.tower not in ("keypoint", "clip", "siglip"):
            raise ValueError(
                f"ModelConfig.tower: expected 'keypoint', 'clip' or 'siglip', got {self.tower!r}"
            )
        if self.arch == "imagebc" and self.tower != "keypoint":
            raise ValueError("ModelConfig: Image-BC uses the keypoint CNN tower; set tower='keypoint'")
        if self.image_size < 16:
            raise ValueError(f"ModelConfig.image_size: expected >= 16 pixels, got {self.image_size}")
        if self.action_embedding_init not in ("ordinal", "mean"):
            raise ValueError(
                f"ModelConfig.action_embedding_init: expected 'ordinal' or 'mean', got {self.action_embedding_init!r}"
            )
        if self.bins < 2:
            raise ValueError(f"ModelConfig.bins: expected >= 2, got {self.bins}")
        if len(self.keypoint.channels) != len(self.keypoint.strides):
            raise ValueError("ModelConfig.keypoint: channels and strides must have the same length")

    @property
    def pretrained(self) -> bool:
        return any((self.vision_id, self.lm_id, self.llava_id))

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        try:
            nested = {
                "keypoint": KeypointTowerSettings,
                "vit": ViTTowerSettings,
                "lm": LMSettings,
                "lora": LoraSettings,
                "fovea": FoveaSettings,
            }
            for key, sub in nested.items():
                if isinstance(d.get(key), dict):
                    d[key] = sub(**{k: tuple(v) if isinstance(v, list) else v for k, v in d[key].items()})
            return cls(**d)
        except TypeError as e:
            raise ValueError(f"ModelConfig: malformed config dict ({e})") from e
