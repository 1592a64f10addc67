"""A VQA set as the trainer's data: the table, the scene-wise split, the collator, and the *where* rows
the tower phase and the *where* check read."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import datasets
import numpy as np
import torch

from rosa.core import Bounds
from rosa.data.table import SampleTable, TrainingData, mix_seed, split_episodes
from rosa.pretrain.vqa import VQA_FORMAT, parse_where

PLACEHOLDER_BOUNDS = Bounds(low=(0.0,) * 6 + (0.0,), high=(1.0,) * 6 + (1.0,), source="pretrain placeholder")
WHERE_QUESTION = re.compile(r"^where is the (.+) in the image\?$")  # where_question's spelling, parsed back


class VQACollator:
    """VQA rows -> LLaVA batches with the VLA processor's prompt and images; the answer is supervised."""

    def __init__(self, processor) -> None:
        self.processor = processor

    def __call__(self, rows: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
        p = self.processor
        seqs, labels = [], []
        for r in rows:
            prompt = p.prompt_ids(r["instruction"])
            ans = list(p.tokenizer(r["answer"], add_special_tokens=False)["input_ids"]) + [p.ids.eos]
            seqs.append(prompt + ans)
            labels.append([-100] * len(prompt) + ans)
        n = max(len(s) for s in seqs)
        ids = torch.full((len(seqs), n), p.ids.pad, dtype=torch.long)
        mask = torch.zeros((len(seqs), n), dtype=torch.long)
        lab = torch.full((len(seqs), n), -100, dtype=torch.long)
        for i, (s, lb) in enumerate(zip(seqs, labels, strict=True)):  # left-padded like the VLA processor
            ids[i, n - len(s) :] = torch.tensor(s)
            mask[i, n - len(s) :] = 1
            lab[i, n - len(s) :] = torch.tensor(lb)
        return {
            "input_ids": ids,
            "attention_mask": mask,
            "position_ids": (mask.cumsum(1) - 1).clamp_(min=0),
            "labels": lab,
            "pixel_values": p.preprocess_images([r["image"] for r in rows]),
        }


@dataclass
class VQATable(SampleTable):
    """A :class:`rosa.data.table.SampleTable` whose rows also carry the answer."""

    answers: list[str] = field(default_factory=list)

    def rows(self, idx) -> list[dict[str, Any]]:
        rows = super().rows(idx)
        for r, i in zip(rows, idx, strict=True):
            r["answer"] = self.answers[int(i)]
        return rows


@dataclass
class VQAData(TrainingData):
    """The VQA set as the trainer's data: one validation set, of kind ``vqa``; no states, no ratio."""

    def val_sets(self) -> list[tuple[str, np.ndarray]]:
        return [("vqa", self.val_actions)]

    def describe(self) -> str:
        return f"{len(self.train_actions)} VQA samples, validating on {len(self.val_actions)}"

    def counts(self, epoch: int = 0) -> dict[str, Any]:
        return {"train_vqa": len(self.train_actions), "val_vqa": len(self.val_actions)}


def load_vqa(data_dir: str | Path, seed: int, val_fraction: float) -> VQAData:
    """Decode a VQA set and split it by scene (seeded), for the trainer (:func:`rosa.train.train`)."""
    data_dir = Path(data_dir)
    meta = json.loads((data_dir / "meta.json").read_text())
    if meta.get("format") != VQA_FORMAT:
        raise ValueError(
            f"{data_dir}: not a rosa VQA set (format {meta.get('format')!r}, expected {VQA_FORMAT!r})"
        )
    ds = datasets.load_from_disk(str(data_dir / "data"))
    cols = ds.remove_columns(["image"])[:]
    images = [np.asarray(r["image"].convert("RGB")) for r in ds.select_columns(["image"])]
    n = len(ds)
    table = VQATable(
        images=torch.from_numpy(np.stack(images)),
        instructions=list(cols["question"]),
        targets=np.zeros((n, 7), dtype=np.float32),
        is_state=np.zeros(n, dtype=bool),
        episode_keys=[(0, "vqa", s, "", 0) for s in cols["scene"]],
        sources=[str(data_dir)],
        answers=list(cols["answer"]),
    )
    rng = np.random.default_rng(mix_seed(seed, 0x5B17))
    train_idx, val_idx, _, _ = split_episodes(table.episode_keys, np.arange(n), val_fraction, rng)
    empty = np.zeros(0, dtype=np.int64)
    return VQAData(
        table=table,
        train_actions=train_idx,
        train_states_pool=empty,
        val_actions=val_idx,
        val_states=empty,
        on_the_fly=False,
        ratio=None,
        redraw_states=False,
        seed=seed,
        bounds=PLACEHOLDER_BOUNDS,
        provenance={"data": [{"dir": str(data_dir.resolve()), "meta": meta}], "states": []},
    )


def where_rows(data: VQAData, idx: np.ndarray) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The ``where`` questions among rows ``idx``: (row indices, object names, (n, 2) uv in [-1, 1]), the
    answers' bin centres whichever form they take (``"tokens"`` or ``"text"``, :mod:`rosa.pretrain.vqa`)."""
    keep, names, uv = [], [], []
    for i in idx.tolist():
        m = WHERE_QUESTION.match(data.table.instructions[i])
        if m is None:
            continue
        frac = parse_where(data.table.answers[i])
        if frac is None:  # the set's own answers, so a bad one is a bug in the set, never a miss
            raise ValueError(
                f"VQA row {i}: a 'where' answer must hold two bin tokens <act_u><act_v> or two per cent "
                f"integers 'u v', got {data.table.answers[i]!r}"
            )
        keep.append(i)
        names.append(m.group(1))
        uv.append([f * 2 - 1 for f in frac])
    return np.asarray(keep, dtype=np.int64), names, np.asarray(uv, dtype=np.float32).reshape(-1, 2)
