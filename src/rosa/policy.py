"""Policies: image + instruction -> 7-DoF action in physical units, from a self-contained checkpoint.

:class:`VLAPolicy` decodes exactly 7 tokens with *constrained greedy decoding*: at each step only the
``bins`` action tokens are candidates (the logits are computed for those rows of the LM head alone, which is
the same as masking every other logit to -inf), so the output is a valid action whatever the weights. The
prompt is prefilled once into a KV cache and the 7 tokens follow as incremental one-token steps; this loop
skips ``generate()``'s per-step machinery and the full-vocabulary LM head. For Qwen2/Llama-style decoders
(the LMs rosa builds) the incremental steps run through :class:`_LeanSteps`: the same per-token computation
with the model's own weights and modules, fused q/k/v and gate/up matmuls and a preallocated KV buffer, which
avoids the per-call mask/cache/output bookkeeping that dominates a one-token step of a small model; any other
LM takes the generic ``forward(cache=...)`` loop. Both are tested against a masked greedy reference computed
without any cache. The VLM family (:mod:`rosa.model.families`: LLaVA, Idefics3, Qwen2-VL) says where the
decoder is and what the prompt's positions are (1-D, or Qwen2-VL's 3-D M-RoPE ones), which the answer tokens
continue by one each; the prefill is the family's own multimodal forward.

:class:`ImageBCPolicy` runs the Image-BC regressor behind the same interface; :func:`load_policy` picks the
right one from the checkpoint. ``path`` may be a checkpoint directory, a run directory (then ``RUN/final``
if present, else the ``RUN/checkpoint-epoch-<k>`` (or ``checkpoint-<step>``) with the largest number), a bundled
VLM or a LoRA checkpoint's ``adapter/``: :class:`rosa.model.checkpoint.Checkpoint` finds it.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch

from rosa.core import POSE_DIM
from rosa.model.checkpoint import Checkpoint
from rosa.model.families import family_of
from rosa.model.processor import ImageBCProcessor, RosaProcessor
from rosa.model.prompt import ANSWER_LENGTH


def _as_batch(image: Any, instruction: Any) -> tuple[list[Any], list[str], bool]:
    """Normalise (image, str) or (images, strs) -> (images, instructions, single)."""
    if isinstance(instruction, str):
        arr = np.asarray(image) if not isinstance(image, torch.Tensor) else image
        if getattr(arr, "ndim", 0) != 3:
            raise ValueError(
                f"predict: a single instruction needs one (H, W, 3) image, got shape {tuple(arr.shape)}"
            )
        return [image], [instruction], True
    if not isinstance(instruction, Sequence) or not all(isinstance(s, str) for s in instruction):
        raise ValueError("predict: expected an instruction string or a list of instruction strings")
    images = list(image) if not isinstance(image, list) else image
    if len(images) != len(instruction):
        raise ValueError(f"predict: got {len(images)} images and {len(instruction)} instructions")
    if not images:
        raise ValueError("predict: empty batch")
    return images, list(instruction), False


def _place(model: torch.nn.Module, device: str | torch.device | None) -> tuple[torch.nn.Module, torch.device]:
    if device is None:
        return model, next(model.parameters()).device
    device = torch.device(device)
    return model.to(device), device


@contextlib.contextmanager
def evaluating(model: torch.nn.Module) -> Iterator[None]:
    """Eval mode for one prediction, then back to whatever mode the model was in."""
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


class _LeanWeights:
    """Per-layer weights of a Qwen2/Llama-style decoder, with q/k/v and gate/up fused into one matmul each.

    Rebuilt whenever a parameter is modified in place (an optimiser step bumps its version counter), so a policy
    wrapped around a model that is still training never decodes with stale weights.
    """

    MODEL_TYPES = ("qwen2", "llama")

    @classmethod
    def supports(cls, lm: torch.nn.Module) -> bool:
        c = lm.config
        layers = getattr(lm, "layers", [])
        return (
            c.model_type in cls.MODEL_TYPES
            and getattr(c, "_attn_implementation", "sdpa") in ("sdpa", "eager")
            and "sliding_attention" not in (getattr(c, "layer_types", None) or [])
            and callable(getattr(sys.modules[type(lm).__module__], "apply_rotary_pos_emb", None))
            # Plain Linear projections only: a LoRA-wrapped layer's .weight is not what its forward computes.
            and all(
                type(getattr(mod, name, None)) is torch.nn.Linear
                for layer in layers
                for mod, names in (
                    (layer.self_attn, ("q_proj", "k_proj", "v_proj", "o_proj")),
                    (layer.mlp, ("gate_proj", "up_proj", "down_proj")),
                )
                for name in names
            )
        )

    def __init__(self, lm: torch.nn.Module) -> None:
        self.lm = lm
        self.rotary: Callable = sys.modules[type(lm).__module__].apply_rotary_pos_emb
        self._versions: list[int] = []
        self.layers: list[dict[str, Any]] = []

    def _current(self) -> list[int]:
        return [p._version for p in self.lm.parameters()]

    def get(self) -> list[dict[str, Any]]:
        versions = self._current()
        if versions != self._versions:
            self.layers = [self._fuse(layer) for layer in self.lm.layers]
            self._versions = versions
        return self.layers

    @staticmethod
    def _fuse(layer: torch.nn.Module) -> dict[str, Any]:
        a, m = layer.self_attn, layer.mlp
        biases = [p.bias for p in (a.q_proj, a.k_proj, a.v_proj)]
        zero = a.q_proj.weight.new_zeros
        return {
            "qkv_w": torch.cat([a.q_proj.weight, a.k_proj.weight, a.v_proj.weight]).detach(),
            "qkv_b": None
            if all(b is None for b in biases)
            else torch.cat(
                [
                    b if b is not None else zero(p.weight.shape[0])
                    for b, p in zip(biases, (a.q_proj, a.k_proj, a.v_proj), strict=True)
                ]
            ).detach(),
            "splits": [a.q_proj.weight.shape[0], a.k_proj.weight.shape[0], a.v_proj.weight.shape[0]],
            "head_dim": a.head_dim,
            "scaling": a.scaling,
            "o_w": a.o_proj.weight.detach(),
            "o_b": None if a.o_proj.bias is None else a.o_proj.bias.detach(),
            "gate_up_w": torch.cat([m.gate_proj.weight, m.up_proj.weight]).detach(),
            "down_w": m.down_proj.weight.detach(),
            "act": m.act_fn,
            "norm1": layer.input_layernorm,
            "norm2": layer.post_attention_layernorm,
        }


class _LeanSteps:
    """One-token decode steps for a Qwen2/Llama-style decoder, continuing from a prefill ``DynamicCache``.

    The same computation as the LM's forward for one new token (its norms, rotary embedding, activation and
    weights), with fused projections, keys/values in a buffer sized for the whole answer, and no mask
    bookkeeping: the one new query attends to every unpadded position.
    """

    def __init__(self, weights: _LeanWeights, cache: Any, attention_mask: torch.Tensor, steps: int) -> None:
        self.w = weights
        self.layers = weights.get()
        n, t = attention_mask.shape
        self.t = t
        self.k, self.v = [], []
        for layer in cache.layers:
            for src, dst in ((layer.keys, self.k), (layer.values, self.v)):
                buf = src.new_empty((src.shape[0], src.shape[1], t + steps, src.shape[3]))
                buf[:, :, :t] = src
                dst.append(buf)
        keep = torch.cat(
            [attention_mask.bool(), attention_mask.new_ones((n, steps), dtype=torch.bool)], dim=1
        )
        # None when nothing is padded: then every cached position is visible and SDPA needs no mask.
        self.mask = None if bool(keep.all()) else keep[:, None, None, :]

    def __call__(self, token: torch.Tensor, position_ids: torch.Tensor) -> torch.Tensor:
        """``token (B,)`` at ``position_ids (B, 1)`` -> final hidden state ``(B, H)``."""
        lm, t, linear = self.w.lm, self.t, torch.nn.functional.linear
        x = lm.embed_tokens(token.unsqueeze(1))
        b = x.shape[0]
        cos, sin = lm.rotary_emb(x, position_ids)
        mask = None if self.mask is None else self.mask[..., : t + 1]
        for i, L in enumerate(self.layers):
            q, k, v = linear(L["norm1"](x), L["qkv_w"], L["qkv_b"]).split(L["splits"], dim=-1)
            hd = L["head_dim"]
            q = q.view(b, 1, -1, hd).transpose(1, 2)
            k = k.view(b, 1, -1, hd).transpose(1, 2)
            q, k = self.w.rotary(q, k, cos, sin)
            self.k[i][:, :, t] = k[:, :, 0]
            self.v[i][:, :, t] = v.view(b, -1, hd)
            o = torch.nn.functional.scaled_dot_product_attention(
                q,
                self.k[i][:, :, : t + 1],
                self.v[i][:, :, : t + 1],
                attn_mask=mask,
                scale=L["scaling"],
                enable_gqa=q.shape[1] != k.shape[1],
            )
            x = x + linear(o.transpose(1, 2).reshape(b, 1, -1), L["o_w"], L["o_b"])
            gate, up = linear(L["norm2"](x), L["gate_up_w"]).chunk(2, dim=-1)
            x = x + linear(L["act"](gate) * up, L["down_w"])
        self.t = t + 1
        return lm.norm(x)[:, -1]


class VLAPolicy:
    """A VLA checkpoint (LLaVA or another supported VLM family) as a :class:`rosa.core.Policy`."""

    def __init__(
        self,
        model: torch.nn.Module,
        processor: RosaProcessor,
        device: str | torch.device | None = None,
        lean: bool | None = None,
    ) -> None:
        """Wrap a model (a loaded checkpoint, or a live one being trained: it is put in eval mode only during a
        prediction and left on its device unless ``device`` is given). ``lean``: use :class:`_LeanSteps` for the
        incremental steps (default: whenever the LM supports it)."""
        if isinstance(processor, ImageBCProcessor):
            raise ValueError("VLAPolicy: got an Image-BC processor (use ImageBCPolicy or load_policy)")
        self.model, self.device = _place(model, device)
        # A peft LoRA model decodes through its base VLM, whose layers carry the (unmerged) adapters.
        self._llava = model.get_base_model() if hasattr(model, "get_base_model") else model
        self.family = family_of(self._llava)
        self.processor = processor
        self.action_ids = torch.as_tensor(processor.ids.actions, device=self.device)
        lm = self.family.language_model(self._llava)
        supported = _LeanWeights.supports(lm)
        if lean and not supported:
            raise ValueError("VLAPolicy: lean decoding needs a Qwen2/Llama-style LM with full attention")
        self.lean = supported if lean is None else bool(lean)
        self._lean_weights = _LeanWeights(lm) if self.lean else None

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> VLAPolicy:
        """A policy from a checkpoint or run directory (see :func:`~rosa.model.checkpoint.resolve_checkpoint`), or
        from a LoRA checkpoint's ``adapter/`` directory (its base model with the adapter on top, unmerged)."""
        ckpt = Checkpoint.find(path)
        if ckpt.arch != "llava":
            raise ValueError(
                f"VLAPolicy: {ckpt.path} is an Image-BC checkpoint (use ImageBCPolicy or load_policy)"
            )
        return cls(*ckpt.load(device), device)

    def _action_head(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        head = self._llava.get_output_embeddings()
        w = head.weight.index_select(0, self.action_ids)
        b = None if head.bias is None else head.bias.index_select(0, self.action_ids)
        return w, b

    def predict_bins(self, images: Sequence[Any], instructions: Sequence[str]) -> np.ndarray:
        """``(B, 7)`` int64 action bins by constrained greedy decoding with a KV cache."""
        with evaluating(self.model), torch.inference_mode():
            return self._decode(images, instructions)[0]

    def answer_distribution(
        self, images: Sequence[Any], instructions: Sequence[str], fed_bins: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(bins (B, 7), probabilities (B, 7, num_bins))``: the model's distribution over the bins at each of the
        7 answer positions, given its own greedy tokens so far (``fed_bins=None``, exactly what :meth:`predict`
        decodes) or given the tokens ``fed_bins (B, 7)`` instead (the first 6 are fed; e.g. the true bins, to see
        how much a later token leans on the earlier ones). ``bins`` are the argmaxes."""
        with evaluating(self.model), torch.inference_mode():
            return self._decode(images, instructions, fed_bins=fed_bins, keep_probs=True)

    def _decode(
        self,
        images: Sequence[Any],
        instructions: Sequence[str],
        fed_bins: np.ndarray | None = None,
        keep_probs: bool = False,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        batch = {k: v.to(self.device) for k, v in self.processor.encode_prompts(images, instructions).items()}
        dtype = next(self.model.parameters()).dtype
        batch["pixel_values"] = batch["pixel_values"].to(dtype)
        # The multimodal base (LlavaModel, Idefics3Model, ...): hidden states only, the LM head is applied to the
        # action rows below.
        base = self.family.base(self._llava)
        lm = self.family.language_model(self._llava)
        w, bias = self._action_head()
        # Explicit positions for the prompt, continued by +1 per answer token ((B, L), or (3, B, L) for M-RoPE).
        positions = self.family.prompt_positions(self._llava, batch)
        out = base(**{**batch, "position_ids": positions}, use_cache=True)
        cache, h = out.cache, out.last_hidden_state[:, -1]
        mask, pos = batch["attention_mask"], positions[..., -1:]
        n = mask.shape[0]
        bins = torch.empty((n, POSE_DIM), dtype=torch.long, device=self.device)
        fed = (
            None
            if fed_bins is None
            else torch.as_tensor(np.asarray(fed_bins), dtype=torch.long, device=self.device)
        )
        if fed is not None and tuple(fed.shape) != (n, POSE_DIM):
            raise ValueError(
                f"answer_distribution: fed_bins must be ({n}, {POSE_DIM}), got {tuple(fed.shape)}"
            )
        probs = []
        ones = torch.ones((n, 1), dtype=mask.dtype, device=self.device)
        lean = (
            None if self._lean_weights is None else _LeanSteps(self._lean_weights, cache, mask, POSE_DIM - 1)
        )
        for step in range(POSE_DIM):
            logits = torch.nn.functional.linear(h, w, bias)
            bins[:, step] = logits.argmax(-1)
            if keep_probs:
                probs.append(torch.softmax(logits.float(), -1))
            if step == POSE_DIM - 1:
                break
            token = self.action_ids[bins[:, step] if fed is None else fed[:, step]]
            pos = pos + 1
            if lean is not None:
                h = lean(token, pos)
                continue
            mask = torch.cat([mask, ones], dim=1)
            out = lm(
                input_ids=token.unsqueeze(1),
                attention_mask=mask,
                position_ids=pos,
                cache=cache,
                use_cache=True,
            )
            cache, h = out.cache, out.last_hidden_state[:, -1]
        return bins.cpu().numpy(), (torch.stack(probs, 1).cpu().numpy() if keep_probs else None)

    def predict(self, image: Any, instruction: str | Sequence[str]) -> np.ndarray:
        """float32 ``(7,)`` for one image + instruction, ``(B, 7)`` for lists of them."""
        images, instructions, single = _as_batch(image, instruction)
        actions = self.processor.decode_bins(self.predict_bins(images, instructions))
        return actions[0] if single else actions

    @property
    def context_length(self) -> int | None:
        """The LM's position limit: the prompt plus the 8 answer tokens must fit in it."""
        cfg = getattr(self._llava.config, "text_config", self._llava.config)
        n = getattr(cfg, "max_position_embeddings", None)
        return None if n is None else int(n)

    def check_instruction(self, instruction: str) -> int:
        """The sequence length (prompt + answer) ``instruction`` gives, or ValueError: a reserved token in it, or
        a sequence past :attr:`context_length`. Uncached, so a rejected text never fills the prompt cache."""
        p = self.processor
        n = len(p.template.prompt_ids(p.tokenizer, p.ids, instruction, p.image_block)) + ANSWER_LENGTH
        limit = self.context_length
        if limit is not None and n > limit:
            own = len(p.tokenizer(instruction, add_special_tokens=False)["input_ids"])
            raise ValueError(
                f"instruction: {own} tokens; with the image, template and answer the sequence is {n} tokens, "
                f"past the model's context of {limit} (expected at most {max(0, limit - (n - own))} tokens)"
            )
        return n


class ImageBCPolicy:
    """An Image-BC checkpoint as a :class:`rosa.core.Policy`."""

    def __init__(
        self, model: torch.nn.Module, processor: ImageBCProcessor, device: str | torch.device | None = None
    ) -> None:
        if not isinstance(processor, ImageBCProcessor):
            raise ValueError(
                "ImageBCPolicy: expected an ImageBCProcessor (use VLAPolicy for a VLA checkpoint)"
            )
        self.model, self.device = _place(model, device)
        self.processor = processor

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> ImageBCPolicy:
        ckpt = Checkpoint.find(path)
        if ckpt.arch != "imagebc":
            raise ValueError(f"ImageBCPolicy: {ckpt.path} is a VLA checkpoint (use VLAPolicy or load_policy)")
        return cls(*ckpt.load(device), device)

    def predict(self, image: Any, instruction: str | Sequence[str]) -> np.ndarray:
        images, instructions, single = _as_batch(image, instruction)
        batch = {k: v.to(self.device) for k, v in self.processor.encode_prompts(images, instructions).items()}
        with evaluating(self.model), torch.inference_mode():
            pred = self.model(**batch).prediction.float().cpu().numpy()
        actions = self.processor.denormalise(pred)
        return actions[0] if single else actions


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> VLAPolicy | ImageBCPolicy:
    """The right policy class for the checkpoint at ``path`` (see the module doc), found and loaded once."""
    ckpt = Checkpoint.find(path)
    klass = VLAPolicy if ckpt.arch == "llava" else ImageBCPolicy
    return klass(*ckpt.load(device), device)
