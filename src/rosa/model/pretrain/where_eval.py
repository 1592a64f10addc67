"""The end-to-end check of a pretrained VLM: its own decoded *where* answers against the truth, in pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rosa.model.pretrain.dataset import _BINS, _WHERE, VQAData, where_rows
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


def grounding(
    checkpoint: str | Path, questions: list[dict], batch_size: int = 64, policy: object | None = None
) -> dict[str, dict]:
    """Per object name, the VLM's own answers to ``where is the X in the image?`` over ``questions`` (rows of
    :func:`rosa.model.pretrain.vqa.scene_questions`): ``n``, ``mean_px`` from the truth, and ``grounded``, the
    share of answers nearer to the named object than to any other object of its scene. ``grounded`` tells a
    word the VLM knows (it points at that object) from one it does not (it points at another, or nowhere)."""
    from rosa.policy import load_policy

    pol = policy or load_policy(checkpoint)
    size = pol.processor.image.size
    where = [q for q in questions if q["kind"] == "where" and _WHERE.match(q["question"])]
    truth = [np.array([int(b) for b in _BINS.findall(q["answer"])], dtype=float) for q in where]
    names = [_WHERE.match(q["question"]).group(1) for q in where]
    bins = [
        pol.predict_bins(
            [where[j]["image"] for j in range(i, min(i + batch_size, len(where)))],
            [where[j]["question"] for j in range(i, min(i + batch_size, len(where)))],
        )[:, :2]
        for i in range(0, len(where), batch_size)
    ]
    pred = np.concatenate(bins).astype(float) if bins else np.zeros((0, 2))
    out: dict[str, dict] = {}
    for i, (q, name) in enumerate(zip(where, names, strict=True)):
        # The other objects of the same scene: the answers a VLM that does not know the word may give instead.
        others = [truth[j] for j in range(len(where)) if where[j]["scene"] == q["scene"] and j != i]
        err = float(np.linalg.norm(pred[i] - truth[i]))
        nearest_other = min((float(np.linalg.norm(pred[i] - o)) for o in others), default=np.inf)
        o = out.setdefault(name, {"n": 0, "err_bins": [], "grounded": 0})
        o["n"] += 1
        o["err_bins"].append(err)
        o["grounded"] += int(err < nearest_other)
    return {
        name: {
            "n": o["n"],
            "mean_px": float(np.mean(o["err_bins"]) * size / 256),
            "grounded": o["grounded"] / o["n"],
        }
        for name, o in sorted(out.items())
    }
