"""Offline measurements of a trained run: the keyframe error on held-out demos and the two mean priors it is read
against, and the state error on held-out robot-state samples (:func:`state_error`, :func:`prior_state_error`).

Closed-loop success is what the paper reports, but at small data scales both arms can sit at 0 %
and say nothing. The held-out keyframe position error tells whether a model localises anything at
all. It is one measurement, :func:`keyframe_error`, recorded once per run and held-out set under
:func:`keyframe_error_key` and read by every table (the data-scale rungs and the mechanism study alike).

Two priors predict a mean target and are not the same baseline:

* the **per-task-keyframe-mean prior** (:func:`per_task_keyframe_prior_error`): the training mean target at the
  same keyframe index of the same task. A rung where both arms are no better than it carries no information
  about ROSA (the data-scale table's prior column);
* the **global-mean prior** (:func:`global_mean_prior_error`): one training-mean action for
  every keyframe of every task, a weaker baseline (the mechanism table's prior).
"""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from rosa.experiments.harness.records import RunRecords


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


def per_task_keyframe_prior_error(train_dir: str | Path, heldout_dir: str | Path) -> dict[str, float]:
    """Position error (m) of the per-task-keyframe-mean prior: the training mean target per (task, keyframe
    index), on every held-out keyframe sample."""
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


# ``offline-<held-out set>`` is where the data-scale study recorded this same measurement before the studies shared
# one key; a run that has only that record keeps it (read through :func:`recorded_keyframe_error`).
LEGACY_KEYFRAME_ERROR_PREFIX = "offline-"


def keyframe_error_key(heldout_dir: str | Path) -> str:
    """The run-record key of a run's :func:`keyframe_error` on one held-out set."""
    return f"keyframes-{Path(heldout_dir).name}"


def keyframe_error(run: str | Path, heldout_dir: str | Path, batch_size: int = 32) -> dict[str, Any]:
    """A policy's held-out keyframe error: its decoded actions on every held-out keyframe sample (as
    :func:`keyframe_rows` picks them: no augmentation frames, no state samples) against their targets.

    ``pos_err_m``: the mean position error over samples (each keyframe sample counts once, not each keyframe index);
    ``median_m``, ``within_2cm`` (share of samples), ``gripper_acc``; ``per_keyframe_m``: the mean per task and
    keyframe index; ``n``: samples. ``checkpoint``: which weights were measured (:func:`checkpoint_id`), since a run
    retrained under the same name may hold others. Decoding is greedy and batch-independent, so the same checkpoint
    and data give the same figures (tested)."""
    from rosa.data.store import load_dataset

    pred, y = policy_predictions(run, heldout_dir, batch_size)
    return {**keyframe_error_of(pred, y, load_dataset(heldout_dir)), "checkpoint": checkpoint_id(run)}


def keyframe_error_of(pred: np.ndarray, y: np.ndarray, ds: Any) -> dict[str, Any]:
    """The figures of :func:`keyframe_error` for predictions ``pred`` against ``y`` (both in :func:`keyframe_rows`
    order of ``ds``); the global-mean prior is scored by the same code."""
    err = np.linalg.norm(pred[:, :3] - y[:, :3], axis=1)
    rows, index = keyframe_rows(ds)
    if len(rows) != len(err):
        raise ValueError(f"keyframe error: {len(err)} predictions for {len(rows)} keyframe samples")
    tasks = np.asarray(ds.select_columns(["task"])[:]["task"])[rows]
    by: dict[str, dict[str, float]] = {}
    for t in sorted(set(tasks.tolist())):
        for k in sorted(set(index[tasks == t].tolist())):
            m = (tasks == t) & (index == k)
            by.setdefault(t, {})[str(k)] = float(err[m].mean())
    return {
        "pos_err_m": float(err.mean()),
        "median_m": float(np.median(err)),
        "within_2cm": float((err < 0.02).mean()),
        "gripper_acc": float(((pred[:, 6] > 0.5) == (y[:, 6] > 0.5)).mean()),
        "per_keyframe_m": by,
        "n": int(len(err)),
    }


def checkpoint_id(run: str | Path) -> dict[str, Any]:
    """Which weights a measurement saw: a hash of the checkpoint's weight files, and the torch threads the run
    trained with. A run's name leaves the thread count out, yet training with another count gives other weights,
    so two records of one run name can come from two checkpoints; this tells them apart."""
    from rosa.model.checkpoint import resolve_checkpoint

    try:
        ckpt = resolve_checkpoint(run)
    except FileNotFoundError:  # not a checkpoint or run directory (e.g. a LoRA adapter's): its own files
        ckpt = Path(run)
    h = hashlib.sha256()
    for f in sorted(ckpt.rglob("*.safetensors")):
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    threads = None
    for cfg in (Path(run) / "train_config.json", ckpt / "train_config.json"):
        if cfg.is_file():
            threads = json.loads(cfg.read_text()).get("resolved", {}).get("torch_threads")
            break
    return {"weights_sha256": h.hexdigest()[:16], "torch_threads": threads}


def recorded_keyframe_error(records: RunRecords, run: str, heldout_dir: str | Path) -> dict[str, Any] | None:
    """A run's recorded :func:`keyframe_error` on a held-out set, or None. Under its own key first; else the legacy
    ``offline-`` record of the same measurement, its ``mean_m`` read as ``pos_err_m``. Where both exist the
    ``keyframes-`` record wins: it is the one the mechanism study measured beside the closed-loop evaluations the
    tables reuse (docs/research/2026-12-23-offline-error-and-bookkeeping.md)."""
    got = records.get(run, keyframe_error_key(heldout_dir))
    if got is not None:
        return got
    old = records.get(run, LEGACY_KEYFRAME_ERROR_PREFIX + Path(heldout_dir).name)
    if old is None:
        return None
    return {"pos_err_m": old["mean_m"], **{k: v for k, v in old.items() if k != "mean_m"}}


def keyframe_error_m(rec: dict[str, Any]) -> float:
    """The mean position error (m) of a keyframe-error record, whichever schema wrote it (``pos_err_m``, or the
    data-scale tables' earlier ``mean_m``)."""
    return float(rec["pos_err_m"] if "pos_err_m" in rec else rec["mean_m"])


def global_mean_prior_error(train: str | Path, heldout: str | Path) -> dict[str, Any]:
    """:func:`keyframe_error`'s figures for the global-mean prior: the mean action of every
    training keyframe sample, whatever its task or keyframe index (weaker than the per-task-keyframe-mean prior)."""
    from rosa.data.store import load_dataset

    tr = load_dataset(train)
    mean = np.asarray(tr.select(keyframe_rows(tr)[0]).select_columns(["target"])[:]["target"]).mean(0)
    ds = load_dataset(heldout)
    y = np.asarray(ds.select(keyframe_rows(ds)[0]).select_columns(["target"])[:]["target"], dtype=np.float64)
    return keyframe_error_of(np.broadcast_to(mean, y.shape), y, ds)


def state_error(run: str | Path, states: str | Path, batch_size: int = 32) -> dict[str, float]:
    """The policy asked the state question on held-out robot-state samples: position error, yaw error modulo a
    half turn (the gripper is symmetric), gripper accuracy. An arm trained without states answers it too (with
    whatever its action head says), which is the comparison."""
    from rosa.core import STATE_INSTRUCTION
    from rosa.data.store import load_dataset

    p, y = dataset_predictions(run, load_dataset(states), STATE_INSTRUCTION, batch_size)
    dyaw = np.abs((p[:, 5] - y[:, 5] + np.pi / 2) % np.pi - np.pi / 2)
    return {
        "pos_err_m": float(np.linalg.norm(p[:, :3] - y[:, :3], axis=1).mean()),
        "yaw_err_deg": float(np.degrees(dyaw).mean()),
        "gripper_acc": float(((p[:, 6] > 0.5) == (y[:, 6] > 0.5)).mean()),
        "n": int(len(y)),
    }


def prior_state_error(pool: str | Path, heldout: str | Path) -> dict[str, float]:
    """The state-question figures of a constant answer: the pool's mean position, its circular mean yaw (on the
    doubled angle: a half turn is the same grasp) and its majority gripper."""
    from rosa.data.store import load_dataset

    def targets(d: str | Path) -> np.ndarray:
        return np.asarray(load_dataset(d).select_columns(["target"])[:]["target"], dtype=np.float64)

    tr, y = targets(pool), targets(heldout)
    yaw = 0.5 * np.arctan2(np.sin(2 * tr[:, 5]).mean(), np.cos(2 * tr[:, 5]).mean())
    grip = float(tr[:, 6].mean() > 0.5)
    dyaw = np.abs((yaw - y[:, 5] + np.pi / 2) % np.pi - np.pi / 2)
    return {
        "pos_err_m": float(np.linalg.norm(tr[:, :3].mean(0) - y[:, :3], axis=1).mean()),
        "yaw_err_deg": float(np.degrees(dyaw).mean()),
        "gripper_acc": float(((y[:, 6] > 0.5) == (grip > 0.5)).mean()),
        "n": int(len(y)),
    }
