"""Offline keyframe error on held-out demos, and the predict-the-mean prior it must beat.

Closed-loop success is what the paper reports, but at small data scales both arms can sit at 0 %
and say nothing. The held-out keyframe position error tells whether a model localises anything at
all: a rung where both arms are no better than the prior (the mean target of the training data at
the same keyframe index of the same task) carries no information about ROSA.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np


def keyframe_rows(ds) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a dataset's keyframe action samples, in dataset order, and each one's keyframe index in its episode.

    Demo augmentation (``augment_every``) adds frames inside each move with the move's target. They are not
    keyframes, and ranking them with the keyframes would shift every later index. In step order an episode's action
    samples form runs of one target each, and the first sample of a run is the keyframe the move starts from.
    """
    cols = ds.select_columns(["task", "episode", "step", "kind", "target"])[:]
    targets = np.asarray(cols["target"], dtype=np.float64)
    order: dict[tuple[str, int], list[tuple[int, int]]] = defaultdict(list)
    for i, (t, e, s, k) in enumerate(
        zip(cols["task"], cols["episode"], cols["step"], cols["kind"], strict=True)
    ):
        if k == "action":
            order[(t, e)].append((s, i))
    idx = np.full(len(targets), -1)
    for items in order.values():
        k, last = -1, None
        for _, i in sorted(items):
            if last is None or not np.array_equal(targets[i], last):
                k += 1
                idx[i] = k
            last = targets[i]
    rows = np.flatnonzero(idx >= 0)
    return rows, idx[rows]


def _keyframe_index(ds) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Per keyframe action sample: task, its keyframe index within its episode, and the target."""
    rows, idx = keyframe_rows(ds)
    tasks = ds["task"]
    return [tasks[i] for i in rows], idx, np.asarray(ds["target"], dtype=np.float64)[rows]


def keyframe_prior(
    train_dir: str | Path, heldout_dir: str | Path
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Per held-out keyframe sample, in dataset order: its task, keyframe index, target (n, 7), and the prior's
    position (n, 3): the training mean target at the same (task, keyframe index), else of the task."""
    from rosa.data.store import load_dataset

    tr_tasks, tr_k, tr_y = _keyframe_index(load_dataset(train_dir))
    te_tasks, te_k, te_y = _keyframe_index(load_dataset(heldout_dir))
    by_key: dict[tuple[str, int], list[np.ndarray]] = defaultdict(list)
    by_task: dict[str, list[np.ndarray]] = defaultdict(list)
    for t, k, y in zip(tr_tasks, tr_k.tolist(), tr_y[:, :3], strict=True):
        by_key[(t, k)].append(y)
        by_task[t].append(y)
    means = {key: np.mean(v, axis=0) for key, v in by_key.items()}
    task_means = {t: np.mean(v, axis=0) for t, v in by_task.items()}
    pred = np.stack(
        [
            means.get((t, k), task_means.get(t, tr_y[:, :3].mean(0)))
            for t, k in zip(te_tasks, te_k.tolist(), strict=True)
        ]
    )
    return te_tasks, te_k, te_y, pred


def prior_error(train_dir: str | Path, heldout_dir: str | Path) -> dict[str, float]:
    """Position error (m) of predicting the training mean target per (task, keyframe index)."""
    _, _, y, pred = keyframe_prior(train_dir, heldout_dir)
    err = np.linalg.norm(pred - y[:, :3], axis=1)
    return {"mean_m": float(err.mean()), "median_m": float(np.median(err)), "n": int(len(err))}


def policy_predictions(
    run: str | Path, heldout_dir: str | Path, batch_size: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """A policy's decoded actions on the held-out keyframe samples (as :func:`keyframe_rows` picks them), in dataset
    order, and their targets."""
    from rosa.data.store import load_dataset

    ds = load_dataset(heldout_dir)
    return dataset_predictions(run, ds.select(keyframe_rows(ds)[0]), batch_size=batch_size)


def dataset_predictions(
    run: str | Path, ds: Any, instruction: str | None = None, batch_size: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """A policy's decoded answers on every row of a loaded dataset, in order, and the rows' targets; each row is
    asked its own instruction, or ``instruction`` (e.g. the state question)."""
    from rosa.policy import load_policy

    policy = load_policy(run)
    preds, ys = [], []
    for start in range(0, len(ds), batch_size):
        rows = ds[start : start + batch_size]
        images = [np.asarray(im.convert("RGB")) for im in rows["image"]]
        asked = [instruction] * len(images) if instruction else list(rows["instruction"])
        preds.append(np.asarray(policy.predict(images, asked), dtype=np.float64))
        ys.append(np.asarray(rows["target"], dtype=np.float64))
    return np.concatenate(preds), np.concatenate(ys)


def policy_error(run: str | Path, heldout_dir: str | Path, batch_size: int = 32) -> dict[str, float]:
    """Position error (m) and gripper accuracy of a policy's decoded actions on held-out keyframe samples."""
    pred, y = policy_predictions(run, heldout_dir, batch_size)
    e = np.linalg.norm(pred[:, :3] - y[:, :3], axis=1)
    return {
        "mean_m": float(e.mean()),
        "median_m": float(np.median(e)),
        "within_2cm": float((e < 0.02).mean()),
        "gripper_acc": float(((pred[:, 6] > 0.5) == (y[:, 6] > 0.5)).mean()),
        "n": int(len(e)),
    }
