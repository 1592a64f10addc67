"""The end-to-end check of a pretrained VLM: its own decoded *where* answers against the truth, in pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rosa.model.pretrain.dataset import VQAData, where_rows
from rosa.model.pretrain.vqa import GRIPPER, where_question

WHERE_METRICS = "where_error.json"


def where_pixel_error(checkpoint: str | Path, data: VQAData, rows: np.ndarray, batch_size: int = 64) -> dict:
    """How far the VLM's own decoded answers to ``where is the X in the image?`` are from the truth, in pixels
    of its input image (mean, median, n): the end-to-end check that the LM reads positions off the tokens."""
    from rosa.policy import load_policy

    idx, names, uv = where_rows(data, rows)
    if len(idx) == 0:
        return {"n": 0, "mean_px": None, "median_px": None}
    pol = load_policy(checkpoint)
    questions = [where_question(n) for n in names]
    images = data.table.images[torch.from_numpy(idx)].numpy()
    bins = np.concatenate(
        [
            pol.predict_bins(list(images[i : i + batch_size]), questions[i : i + batch_size])
            for i in range(0, len(idx), batch_size)
        ]
    )
    pred = (bins[:, :2] + 0.5) / 256 * 2 - 1  # the first two answer tokens are <act_u><act_v>
    e = np.linalg.norm(pred - uv, axis=1) * pol.processor.image.size / 2
    return {"n": int(len(e)), "mean_px": float(e.mean()), "median_px": float(np.median(e))}


def where_errors(checkpoint: str | Path, data: VQAData) -> dict[str, dict]:
    """:func:`where_pixel_error` on the validation scenes: all ``where`` questions, and the gripper's apart from
    the objects' where the set asks about the gripper (the arm moves, so it is the harder one to point at)."""
    idx, names, _ = where_rows(data, data.val_actions)
    out = {"val": where_pixel_error(checkpoint, data, idx)}
    gripper = np.array([n == GRIPPER for n in names], dtype=bool)
    if gripper.any():
        out["val_objects"] = where_pixel_error(checkpoint, data, idx[~gripper])
        out["val_gripper"] = where_pixel_error(checkpoint, data, idx[gripper])
    return out
