"""Processors: turn samples into model batches, identically for training and inference.

:class:`RosaProcessor` (the VLA) owns the image preprocessing, the text tokenizer, the
:class:`~rosa.tokenizer.ActionTokenizer` (built from the Bounds and nothing else) and the
:class:`~rosa.model.prompt.PromptTemplate`. Called on a list of rows (dataset rows as dicts, or
:class:`~rosa.core.Sample`) it is the trainer's collate function and returns::

    input_ids, attention_mask, position_ids   (B, L) left-padded prompt + 7 action tokens + <eos>
    pixel_values                              (B, 3, S, S) float32
    labels                                    (B, L) -100 everywhere except the 7 action tokens and <eos>

so ``model(**batch).loss`` is the paper's next-token cross-entropy on the robot tokens only. Sequences are
left-padded with explicit ``position_ids`` so training and (left-padded, batched) decoding see the same
positions.

:class:`ImageBCProcessor` gives the Image-BC model the same kind of batch, with the instruction alone as
``input_ids`` and a ``targets`` float tensor (the 7-DoF target normalised by the Bounds) instead of labels.

Images become pixel inputs as :mod:`rosa.model.images` (LLaVA) or the VLM family (:mod:`rosa.model.families`)
says.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from transformers import AutoTokenizer, PreTrainedTokenizerBase

from rosa.atomic import atomic_write_json
from rosa.core import ANGLE_DIMS, GRIPPER_DIM, POSE_DIM, Bounds, Sample, check_pose, wrap_angle
from rosa.model.families import get_family
from rosa.model.images import ImageConfig, preprocess_images
from rosa.model.prompt import PromptTemplate
from rosa.model.text import SpecialIds, find_reserved, reserved_strings
from rosa.provenance import provenance
from rosa.tokenizer import ActionTokenizer

PROCESSOR_FILE = "rosa_processor.json"
BOUNDS_FILE = "bounds.json"


def _rows(rows: Any) -> list[tuple[Any, str, np.ndarray | None]]:
    """Dataset rows (dicts, a dict of columns) or Samples -> (image, instruction, target or None)."""
    if isinstance(rows, Mapping):  # a batched dataset slice: dict of columns
        n = len(rows["instruction"])
        rows = [{k: v[i] for k, v in rows.items()} for i in range(n)]
    if isinstance(rows, (Sample, Mapping)):
        rows = [rows]
    out = []
    for i, r in enumerate(rows):
        if isinstance(r, Sample):
            out.append((r.image, r.instruction, r.target))
        elif isinstance(r, Mapping):
            missing = [k for k in ("image", "instruction") if k not in r]
            if missing:
                raise KeyError(f"row {i}: missing {missing}; expected keys image, instruction, target")
            t = r.get("target")
            out.append((r["image"], r["instruction"], None if t is None else np.asarray(t, dtype=np.float32)))
        else:
            raise ValueError(f"row {i}: expected a dict or a rosa.core.Sample, got {type(r).__name__}")
    if not out:
        raise ValueError("processor: expected at least one row")
    return out


class RosaProcessor:
    """Images + instructions (+ targets) -> VLA batches; action tokens -> 7-DoF actions."""

    kind = "vla"

    def __init__(
        self,
        tokenizer: PreTrainedTokenizerBase,
        bounds: Bounds,
        image: ImageConfig,
        num_image_tokens: int,
        template: PromptTemplate | None = None,
        bins: int = 256,
        model_config: Mapping[str, Any] | None = None,
    ) -> None:
        self.tokenizer = tokenizer
        self.bounds = bounds
        self.action_tokenizer = ActionTokenizer(bounds, bins=bins)
        self.image = image
        self.num_image_tokens = int(num_image_tokens)
        self.template = template or PromptTemplate()
        self.bins = int(bins)
        self.model_config = dict(model_config or {})
        self.family = get_family(image.family)
        self.ids = SpecialIds.of(tokenizer, bins, self.family.image_token)
        self.image_block = self.family.image_block(tokenizer, self.ids, self.num_image_tokens)
        self._prompt_cache: dict[str, list[int]] = {}

    # ------------------------------------------------------------------ pieces
    def preprocess_images(self, images: Any) -> torch.Tensor:
        return preprocess_images(images, self.image)

    def pixel_inputs(self, images: Any) -> dict[str, torch.Tensor]:
        """The model's image inputs for a batch of images: ``pixel_values`` (and what else the family needs)."""
        return self.family.pixel_inputs(self.image, images)

    def prompt_ids(self, instruction: str) -> list[int]:
        ids = self._prompt_cache.get(instruction)
        if ids is None:
            ids = self.template.prompt_ids(self.tokenizer, self.ids, instruction, self.image_block)
            if len(self._prompt_cache) < 4096:
                self._prompt_cache[instruction] = ids
        return ids

    def answer_ids(self, target: np.ndarray) -> list[int]:
        bins = self.action_tokenizer.encode(check_pose(target, "target"))
        return [int(i) for i in self.ids.actions[bins]] + [self.ids.eos]

    def _pad_left(
        self, seqs: list[list[int]], labels: list[list[int]] | None = None
    ) -> dict[str, torch.Tensor]:
        n = max(len(s) for s in seqs)
        ids = torch.full((len(seqs), n), self.ids.pad, dtype=torch.long)
        mask = torch.zeros((len(seqs), n), dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, n - len(s) :] = torch.tensor(s)
            mask[i, n - len(s) :] = 1
        out = {"input_ids": ids, "attention_mask": mask, "position_ids": (mask.cumsum(1) - 1).clamp_(min=0)}
        if labels is not None:
            lab = torch.full((len(seqs), n), -100, dtype=torch.long)
            for i, s in enumerate(labels):
                lab[i, n - len(s) :] = torch.tensor(s)
            out["labels"] = lab
        return out

    # ------------------------------------------------------------------ batches
    def __call__(self, rows: Any) -> dict[str, torch.Tensor]:
        """Training batch (the collate function): rows must carry targets."""
        items = _rows(rows)
        seqs, labels = [], []
        for i, (_, instruction, target) in enumerate(items):
            if target is None:
                raise KeyError(
                    f"row {i}: missing 'target' (needed for a training batch; use encode_prompts to infer)"
                )
            p, a = self.prompt_ids(instruction), self.answer_ids(target)
            seqs.append(p + a)
            labels.append([-100] * len(p) + a)
        batch = self.family.text_inputs(self._pad_left(seqs, labels), self.ids)
        batch.update(self.pixel_inputs([im for im, _, _ in items]))
        return batch

    def encode_prompts(self, images: Any, instructions: Sequence[str]) -> dict[str, torch.Tensor]:
        """Inference batch: prompts only (left-padded, so every row's next token goes at the end)."""
        if isinstance(instructions, str):
            raise ValueError("encode_prompts: expected a list of instructions")
        batch = self.family.text_inputs(self._pad_left([self.prompt_ids(s) for s in instructions]), self.ids)
        pixels = self.pixel_inputs(images)
        if (n := self.family.num_images(pixels)) != len(instructions):
            raise ValueError(f"encode_prompts: got {n} images and {len(instructions)} instructions")
        batch.update(pixels)
        return batch

    def decode_bins(self, bins: np.ndarray) -> np.ndarray:
        """``(B, 7)`` bin indices -> ``(B, 7)`` float32 actions in physical units."""
        return self.action_tokenizer.decode(np.asarray(bins, dtype=np.int64))

    # ------------------------------------------------------------------ persistence
    def _config(self) -> dict[str, Any]:
        return {
            "processor_class": type(self).__name__,
            "kind": self.kind,
            "bins": self.bins,
            "num_image_tokens": self.num_image_tokens,
            "image": asdict(self.image),
            "template": self.template.to_dict(),
            "model_config": self.model_config,
            "provenance": provenance(),
        }

    def save_pretrained(self, directory: str | os.PathLike, vision_config: Any = None) -> None:
        """The tokenizer, bounds.json and rosa_processor.json, plus (for a VLA) a transformers ``LlavaProcessor``
        with the same image preprocessing and prompt, so ``AutoProcessor.from_pretrained`` opens the checkpoint.
        ``vision_config``: the tower's config, whose patch size the LlavaProcessor states where it applies."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        if self.kind == "vla":
            self.family.save_hf_processor(self, d, vision_config)  # writes the tokenizer too
        else:
            self.tokenizer.save_pretrained(d)
        self.bounds.save(d / BOUNDS_FILE)
        atomic_write_json(d / PROCESSOR_FILE, self._config())

    def hf_processor(self, vision_config: Any = None) -> Any:
        """The transformers processor of this model's family, equivalent to this one for prompts and images (see
        :mod:`rosa.model.families`, e.g. :func:`~rosa.model.families.llava_hf_processor`). It neither makes answers nor decodes actions:
        that is this class."""
        return self.family.hf_processor(self, vision_config)

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike) -> RosaProcessor:
        d = Path(directory)
        for name in (PROCESSOR_FILE, BOUNDS_FILE):
            if not (d / name).is_file():
                raise FileNotFoundError(f"{d}: not a rosa checkpoint (missing {name})")
        cfg = json.loads((d / PROCESSOR_FILE).read_text())
        klass = {c.__name__: c for c in (RosaProcessor, ImageBCProcessor)}.get(cfg.get("processor_class", ""))
        if klass is None:
            raise ValueError(f"{d / PROCESSOR_FILE}: unknown processor_class {cfg.get('processor_class')!r}")
        if cls is not RosaProcessor and klass is not cls:
            raise ValueError(f"{d}: holds a {klass.__name__}, not a {cls.__name__}")
        return klass(
            tokenizer=AutoTokenizer.from_pretrained(d),
            bounds=Bounds.load(d / BOUNDS_FILE),
            image=ImageConfig.from_dict(cfg["image"]),
            num_image_tokens=int(cfg["num_image_tokens"]),
            template=PromptTemplate.from_dict(cfg.get("template", {})),
            bins=int(cfg.get("bins", 256)),
            model_config=cfg.get("model_config"),
        )


class ImageBCProcessor(RosaProcessor):
    """Image-BC batches: ``pixel_values``, instruction ``input_ids``/``attention_mask`` and ``targets``.

    ``targets[:, :6]`` are the pose dimensions mapped linearly from ``[low, high]`` (angles unwrapped onto their
    arc first) to ``[-1, 1]``; ``targets[:, 6]`` is the gripper, 0 or 1.
    """

    kind = "imagebc"

    def normalise(self, targets: np.ndarray) -> np.ndarray:
        t = self.bounds.unwrap(check_pose(targets, "target").reshape(-1, POSE_DIM))
        lo, hi = self.bounds.low_array, self.bounds.high_array
        u = (t - lo) / np.maximum(hi - lo, 1e-12) * 2 - 1
        u[:, GRIPPER_DIM] = (t[:, GRIPPER_DIM] >= 0.5).astype(np.float64)
        return u.astype(np.float32)

    def denormalise(self, pred: np.ndarray) -> np.ndarray:
        """Model output (normalised pose, gripper logit) -> a valid 7-DoF action in physical units."""
        p = np.asarray(pred, dtype=np.float64).reshape(-1, POSE_DIM)
        p = np.nan_to_num(p, nan=0.0, posinf=1.0, neginf=-1.0)
        lo, hi = self.bounds.low_array, self.bounds.high_array
        x = lo + (np.clip(p, -1.0, 1.0) + 1) / 2 * (hi - lo)
        for d in ANGLE_DIMS:
            x[:, d] = wrap_angle(x[:, d])
        x[:, GRIPPER_DIM] = (p[:, GRIPPER_DIM] >= 0.0).astype(np.float64)  # logit >= 0 <=> p(open) >= 0.5
        return x.astype(np.float32)

    def _text(self, instructions: Sequence[str]) -> dict[str, torch.Tensor]:
        seqs = []
        for s in instructions:
            if not isinstance(s, str) or not s.strip():
                raise ValueError(f"instruction: expected a non-empty string, got {s!r}")
            ids = self._prompt_cache.get(s)
            if ids is None:
                if (found := find_reserved(s, reserved_strings(self.tokenizer))) is not None:
                    raise ValueError(f"instruction {s[:80]!r}: contains the reserved token {found!r}")
                ids = list(self.tokenizer(s, add_special_tokens=False)["input_ids"]) or [self.ids.pad]
                self._prompt_cache[s] = ids
            seqs.append(ids)
        out = self._pad_left(seqs)
        del out["position_ids"]
        return out

    def __call__(self, rows: Any) -> dict[str, torch.Tensor]:
        items = _rows(rows)
        for i, (_, _, t) in enumerate(items):
            if t is None:
                raise KeyError(f"row {i}: missing 'target' (needed for a training batch)")
        batch = self._text([s for _, s, _ in items])
        batch["pixel_values"] = self.preprocess_images([im for im, _, _ in items])
        batch["targets"] = torch.from_numpy(self.normalise(np.stack([t for _, _, t in items])))
        return batch

    def encode_prompts(self, images: Any, instructions: Sequence[str]) -> dict[str, torch.Tensor]:
        if isinstance(instructions, str):
            raise ValueError("encode_prompts: expected a list of instructions")
        batch = self._text(instructions)
        batch["pixel_values"] = self.preprocess_images(images)
        if batch["pixel_values"].shape[0] != len(instructions):
            raise ValueError(
                f"encode_prompts: got {batch['pixel_values'].shape[0]} images and {len(instructions)} instructions"
            )
        return batch
