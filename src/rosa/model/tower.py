"""A coordinate-keeping vision tower for the tiny presets: a CoordConv CNN whose output tokens are
spatial-softmax keypoints.

Why not a tiny ViT or global pooling: on a MuJoCo pick-and-place set-up (100 demos, 96 px) a tiny CLIP-ViT
LLaVA and a globally pooled CNN both memorised the scenes and never localised the small cube/plate (13-16 cm
error against a 15.4 cm predict-the-mean prior), while a small CNN with spatial-softmax keypoints reached
1.9 cm. A keypoint *is* a coordinate: each of the ``K`` output tokens carries the expected image position
``(x, y)`` of one learned feature detector (plus Fourier features of it, for resolution) and the features
pooled under its attention map, so where things are survives into the language model.

Optional fovea (``fovea_tokens > 0``; 0, the default, is the tower above, so checkpoints saved before it load
unchanged): a 1-channel location heatmap on the last map, a crop of the input at its soft-argmax
(``grid_sample``, differentiable in the location) taken from the full-resolution input (``input_size``; the
keypoint CNN still runs at ``image_size``), and a small CoordConv CNN on the crop whose pooled 4x4 map plus the
location's Fourier features become ``fovea_tokens`` more tokens after the keypoints. Why: reading the arm's state
needs the gripper located to a pixel or two and its fingers seen up close (open/closed, yaw), which 32 keypoints
of a 96 px image pool away.

``pixel_values (B, 3, H, W)`` -> ``last_hidden_state (B, K + fovea_tokens, hidden_size)``. ``hidden_states`` holds the
embedded keypoint tokens and the final tokens, so LLaVA's ``vision_feature_layer=-1`` (with strategy
``"full"``: there is no CLS token) selects the output. The classes are registered with ``AutoConfig`` /
``AutoModel`` on import (``import rosa`` does it), so a saved LLaVA checkpoint that contains this tower reloads
with ``LlavaForConditionalGeneration.from_pretrained``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from transformers import AutoConfig, AutoModel, PretrainedConfig, PreTrainedModel
from transformers import initialization as init
from transformers.modeling_outputs import BaseModelOutputWithPooling

MODEL_TYPE = "rosa_keypoint_vision"
FOVEA_POOL = 4  # the crop CNN's map is pooled to FOVEA_POOL x FOVEA_POOL cells before its tokens


class KeypointVisionConfig(PretrainedConfig):
    """Configuration of :class:`KeypointVisionModel` (fields are the tower's hyper-parameters)."""

    model_type = MODEL_TYPE

    image_size: int = 96
    num_channels: int = 3
    channels: list[int] | tuple[int, ...] = (32, 64, 64, 128)
    strides: list[int] | tuple[int, ...] = (2, 2, 1, 2)
    num_keypoints: int = 32
    hidden_size: int = 128
    fourier_bands: int = 4
    # Defaults here keep the behaviour of checkpoints saved before these fields existed; the presets
    # (rosa.model.config.KeypointTowerSettings) set the measured-better values.
    coord_gain: float = 1.0  # x the 2 + 4*bands coordinate features before token_embed
    center_features: bool = False  # subtract the image-mean feature from each keypoint's pooled feature
    num_groups: int = 8
    initializer_range: float = 0.02
    # The fovea (0 tokens: off, the towers saved before it existed): a location heatmap on the last map, a crop of
    # the input at its soft-argmax, a small CNN on the crop -> ``fovea_tokens`` more tokens after the keypoints.
    fovea_tokens: int = 0
    fovea_crop: float = 0.3125  # crop side as a fraction of the image side (40 px of 128)
    fovea_resolution: int = 32  # the crop is resampled to this many pixels a side
    fovea_channels: list[int] | tuple[int, ...] = (32, 64, 64)  # stride-2 blocks of the crop CNN
    # Resolution the tower is fed (0: image_size). Larger: the keypoint CNN still runs at image_size (the input is
    # resized inside), the fovea crops from the full-resolution input.
    input_size: int = 0

    @property
    def num_image_tokens(self) -> int:
        return int(self.num_keypoints) + int(self.fovea_tokens)

    @property
    def input_resolution(self) -> int:
        return int(self.input_size) or int(self.image_size)

    @property
    def feature_map_size(self) -> int:
        s = int(self.image_size)
        for st in self.strides:
            s = (s + 2 - 3) // int(st) + 1  # 3x3 conv, padding 1
        return s


def coordinate_grid(h: int, w: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``(2, h, w)`` pixel-centre coordinates in ``[-1, 1]``: channel 0 is x (columns), 1 is y (rows)."""
    ys = (torch.arange(h, device=device, dtype=dtype) + 0.5) / h * 2 - 1
    xs = (torch.arange(w, device=device, dtype=dtype) + 0.5) / w * 2 - 1
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy])


class _ConvBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int, groups: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)
        self.norm = nn.GroupNorm(math.gcd(groups, c_out), c_out)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))


class KeypointVisionModel(PreTrainedModel):
    """CoordConv CNN -> spatial-softmax keypoints -> one token per keypoint."""

    config_class = KeypointVisionConfig
    config: KeypointVisionConfig
    base_model_prefix = "keypoint_vision"
    main_input_name = "pixel_values"
    input_modalities = ("image",)
    _no_split_modules = ["KeypointVisionModel"]

    def __init__(self, config: KeypointVisionConfig) -> None:
        super().__init__(config)
        chans = [int(c) for c in config.channels]
        blocks: list[nn.Module] = []
        c_in = config.num_channels + 2  # + CoordConv x/y channels
        for i, (c, s) in enumerate(zip(chans, config.strides, strict=True)):
            # Coordinates again before the last block, so the keypoint detectors can be position-aware.
            extra = 2 if i == len(chans) - 1 and i > 0 else 0
            blocks.append(_ConvBlock(c_in + extra, c, int(s), config.num_groups))
            c_in = c
        self.blocks = nn.ModuleList(blocks)
        k, d, c_last = config.num_keypoints, config.hidden_size, chans[-1]
        self.keypoint_logits = nn.Conv2d(c_last, k, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        n_coord = 2 + 4 * config.fourier_bands
        self.token_embed = nn.Linear(n_coord + c_last, d)
        self.keypoint_id = nn.Parameter(torch.zeros(k, d))
        self.mlp_norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))
        self.out_norm = nn.LayerNorm(d)
        self.register_buffer(
            "fourier_freqs", (2.0 ** torch.arange(config.fourier_bands)) * math.pi, persistent=False
        )
        # The fovea's location logits of the last forward (B, h, w), kept only while keep_fovea_logits is set:
        # what the TCP-heatmap loss supervises. Off otherwise, so no autograd graph outlives its step.
        self.keep_fovea_logits = False
        self.last_fovea_logits: torch.Tensor | None = None
        if config.fovea_tokens > 0:
            self.fovea_logits = nn.Conv2d(c_last, 1, 1)
            f_blocks: list[nn.Module] = []
            f_in = config.num_channels
            for c in config.fovea_channels:  # CoordConv (the crop's own x/y) before every block
                f_blocks.append(_ConvBlock(f_in + 2, int(c), 2, config.num_groups))
                f_in = int(c)
            self.fovea_blocks = nn.ModuleList(f_blocks)
            self.fovea_embed = nn.Linear(n_coord + f_in * FOVEA_POOL**2, config.fovea_tokens * d)
            self.fovea_id = nn.Parameter(torch.zeros(config.fovea_tokens, d))
        self.post_init()

    def _init_weights(self, module: nn.Module) -> None:
        super()._init_weights(module)
        if isinstance(module, nn.Conv2d):
            init.kaiming_normal_(module.weight, nonlinearity="relu")
        elif isinstance(module, KeypointVisionModel):
            init.zeros_(module.log_temperature)
            init.normal_(module.keypoint_id, std=self.config.initializer_range)
            if self.config.fovea_tokens > 0:
                init.normal_(module.fovea_id, std=self.config.initializer_range)
            init.copy_(
                module.fourier_freqs,
                (2.0 ** torch.arange(self.config.fourier_bands, dtype=torch.float32)) * math.pi,
            )

    def get_input_embeddings(self) -> nn.Module:
        return self.blocks[0].conv

    def feature_map(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """The CoordConv CNN's last map ``(B, C, h, w)``, computed at ``image_size``."""
        x = pixel_values.to(self.keypoint_logits.weight.dtype)
        s = int(self.config.image_size)
        if self.config.input_size and x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        last = len(self.blocks) - 1
        for i, block in enumerate(self.blocks):
            if i == 0 or (i == last and i > 0):
                grid = coordinate_grid(x.shape[-2], x.shape[-1], x.device, x.dtype)
                x = torch.cat([x, grid.expand(x.shape[0], -1, -1, -1)], dim=1)
            x = block(x)
        return x

    def keypoints(
        self, pixel_values: torch.Tensor, feature_map: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(xy (B, K, 2) in [-1, 1], pooled features (B, K, C))``."""
        x = self.feature_map(pixel_values) if feature_map is None else feature_map
        b, c, h, w = x.shape
        logits = self.keypoint_logits(x).flatten(2) * torch.exp(self.log_temperature)  # (B, K, h*w)
        attn = torch.softmax(logits.float(), dim=-1).to(x.dtype)
        grid = coordinate_grid(h, w, x.device, x.dtype).flatten(1)  # (2, h*w)
        xy = attn @ grid.T  # (B, K, 2): expected coordinates
        feats = x.flatten(2).transpose(1, 2)  # (B, h*w, C)
        pooled = attn @ feats  # (B, K, C)
        if self.config.center_features:
            # At init the softmax is nearly flat, so every pooled feature is ~ the image-mean feature: a
            # constant that swamps the image-dependent part of the tokens. Keep only what is distinctive.
            pooled = pooled - feats.mean(1, keepdim=True)
        return xy, pooled

    def _coord_features(self, xy: torch.Tensor) -> torch.Tensor:
        ang = xy.unsqueeze(-1) * self.fourier_freqs.to(xy.dtype)  # (..., 2, bands)
        coord = torch.cat([xy, torch.sin(ang).flatten(-2), torch.cos(ang).flatten(-2)], dim=-1)
        # 18 coordinate features next to C=128 pooled ones: without a gain, where things are is ~1/8 of a token.
        return coord * float(self.config.coord_gain)

    def embed_keypoints(self, xy: torch.Tensor, pooled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keypoints -> ``(embedded tokens, output tokens)``, both ``(B, K, hidden_size)``."""
        h0 = self.token_embed(torch.cat([self._coord_features(xy), pooled], dim=-1)) + self.keypoint_id
        return h0, self._refine(h0)

    def _refine(self, h0: torch.Tensor) -> torch.Tensor:
        return self.out_norm(h0 + self.mlp(self.mlp_norm(h0)))

    def fovea_location(self, feature_map: torch.Tensor) -> torch.Tensor:
        """Soft-argmax ``(B, 2)`` in ``[-1, 1]`` of the fovea heatmap (its logits go to ``last_fovea_logits`` when
        ``keep_fovea_logits``)."""
        b, _, h, w = feature_map.shape
        logits = self.fovea_logits(feature_map).flatten(1)  # (B, h*w)
        if self.keep_fovea_logits:
            self.last_fovea_logits = logits.view(b, h, w)
        attn = torch.softmax(logits.float(), dim=-1).to(feature_map.dtype)
        grid = coordinate_grid(h, w, feature_map.device, feature_map.dtype).flatten(1)
        return attn @ grid.T

    def fovea_crop(self, pixel_values: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
        """``(B, 3, R, R)``: the square of side ``fovea_crop`` (of the image) centred at ``xy``, bilinearly
        resampled (differentiable in ``xy``); outside the image it reads zeros."""
        b = pixel_values.shape[0]
        r, s = int(self.config.fovea_resolution), float(self.config.fovea_crop)
        theta = torch.zeros(b, 2, 3, device=xy.device, dtype=pixel_values.dtype)
        theta[:, 0, 0] = s
        theta[:, 1, 1] = s
        theta[:, :, 2] = xy.to(pixel_values.dtype)
        grid = F.affine_grid(theta, [b, pixel_values.shape[1], r, r], align_corners=False)
        return F.grid_sample(pixel_values, grid, mode="bilinear", padding_mode="zeros", align_corners=False)

    def fovea(
        self, pixel_values: torch.Tensor, feature_map: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The fovea's ``(embedded tokens, output tokens)``, both ``(B, fovea_tokens, hidden_size)``."""
        xy = self.fovea_location(feature_map)
        x = self.fovea_crop(pixel_values.to(feature_map.dtype), xy)
        for block in self.fovea_blocks:
            grid = coordinate_grid(x.shape[-2], x.shape[-1], x.device, x.dtype)
            x = block(torch.cat([x, grid.expand(x.shape[0], -1, -1, -1)], dim=1))
        # A small grid, not a global pool: where in the crop the fingers are and how far apart is the signal.
        local = F.adaptive_avg_pool2d(x, FOVEA_POOL).flatten(1)
        h0 = self.fovea_embed(torch.cat([self._coord_features(xy), local], dim=-1))
        h0 = h0.view(x.shape[0], self.config.fovea_tokens, -1) + self.fovea_id
        return h0, self._refine(h0)

    def forward(
        self,
        pixel_values: torch.Tensor,
        output_hidden_states: bool | int | list[int] | None = None,
        return_dict: bool | None = None,
        **kwargs,
    ) -> BaseModelOutputWithPooling | tuple:
        # LLaVA passes output_hidden_states=<vision_feature_layer> (an index or list); hidden_states is cheap
        # here, so it is always returned in full and indexing by any of those works.
        if pixel_values.ndim != 4 or pixel_values.shape[1] != self.config.num_channels:
            raise ValueError(
                f"KeypointVisionModel: expected pixel_values (B, {self.config.num_channels}, H, W), "
                f"got {tuple(pixel_values.shape)}"
            )
        fmap = self.feature_map(pixel_values)
        h0, h1 = self.embed_keypoints(*self.keypoints(pixel_values, fmap))
        if self.config.fovea_tokens > 0:
            f0, f1 = self.fovea(pixel_values, fmap)
            h0, h1 = torch.cat([h0, f0], dim=1), torch.cat([h1, f1], dim=1)
        out = BaseModelOutputWithPooling(
            last_hidden_state=h1, pooler_output=h1.mean(1), hidden_states=(h0, h1)
        )
        if return_dict is False:
            return out.to_tuple()
        return out


def num_image_tokens(vision_config: PretrainedConfig, strategy: str) -> int:
    """How many visual tokens per image a tower gives LLaVA (the number of ``<image>`` placeholders)."""
    if isinstance(vision_config, KeypointVisionConfig):
        return vision_config.num_image_tokens
    patch = int(vision_config.patch_size)
    n = (int(vision_config.image_size) // patch) ** 2
    has_cls = vision_config.model_type.startswith("clip")
    return n + (1 if has_cls and strategy == "full" else 0)


def _register() -> None:
    try:
        AutoConfig.register(MODEL_TYPE, KeypointVisionConfig)
        AutoModel.register(KeypointVisionConfig, KeypointVisionModel)
    except ValueError:  # already registered (module re-imported)
        pass


_register()
