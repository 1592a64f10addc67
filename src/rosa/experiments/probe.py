"""Linear probe of 3D understanding (paper Tab. 7).

Freeze a model, feed it images of a *new* held-out set of robot-state samples with the state
instruction, take the LLM's last-layer hidden state at the last prompt position (the position that
would emit the first state token), and fit one linear layer (ridge regression, closed form) from
those features to the 7-DoF end-effector state. Report on a held-out part of the probe set:

* ``mse``: mean squared error of the *standardised* targets (each dimension scaled by its training
  std, so metres and radians weigh alike; the gripper dimension is left out because it is binary);
* ``acc``: the fraction of samples whose position error is below ``POS_THRESHOLD_M`` **and** whose
  orientation errors (roll, pitch, yaw) are all below ``ANGLE_THRESHOLD_DEG``;
* ``pos_err_m``: the mean position error in metres, for a physical reading.

The ridge strength is chosen per model by 5-fold cross-validation over the probe's training scenes (from
``RIDGE_GRID``): with a few hundred samples and a 256-wide feature, a fixed weak ridge overfits, and the
probe then scored *worse than predicting the mean* (ROSA 20.0 cm, baseline 23.9 cm against an 18-19 cm
prior, at the default scale), which says more about the probe than the model. :func:`prior_metrics` gives
that predict-the-mean row for the table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rosa.core import STATE_INSTRUCTION, wrap_angle

POS_THRESHOLD_M = 0.03
ANGLE_THRESHOLD_DEG = 10.0
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)  # times the number of training samples
CV_FOLDS = 5


def probe_features(checkpoint: str | Path, images: list[np.ndarray], batch_size: int = 32):
    """``(N, d)`` float64 frozen LLM features for the state instruction and each image."""
    import torch

    from rosa.model.build import load_model
    from rosa.policy import resolve_checkpoint

    model, processor = load_model(resolve_checkpoint(checkpoint))
    model.eval()
    feats = []
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            chunk = images[start : start + batch_size]
            batch = processor.encode_prompts(chunk, [STATE_INSTRUCTION] * len(chunk))
            dtype = next(model.parameters()).dtype
            batch["pixel_values"] = batch["pixel_values"].to(dtype)
            # Left-padded prompts: the last position is the end of every prompt.
            h = model.model(**batch).last_hidden_state[:, -1]
            feats.append(h.float().numpy().astype(np.float64))
    return np.concatenate(feats)


def _encode(y: np.ndarray) -> np.ndarray:
    # Regress angles through their sine and cosine so the probe never has to cross the +-pi seam.
    return np.hstack([y[:, :3], np.sin(y[:, 3:6]), np.cos(y[:, 3:6])])


def _ridge(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, alpha: float) -> np.ndarray:
    """Closed-form ridge on standardised features and targets; predictions in ``_encode`` space."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt = np.hstack([(x_train - mu) / sd, np.ones((len(x_train), 1))])
    xe = np.hstack([(x_test - mu) / sd, np.ones((len(x_test), 1))])
    yt = _encode(y_train)
    ym, ys = yt.mean(0), yt.std(0) + 1e-6
    w = np.linalg.solve(xt.T @ xt + alpha * len(xt) * np.eye(xt.shape[1]), xt.T @ ((yt - ym) / ys))
    return (xe @ w) * ys + ym


def choose_ridge(x: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int = CV_FOLDS) -> float:
    """The ``RIDGE_GRID`` value with the lowest cross-validated squared error, folds split by ``groups``."""
    uniq = np.unique(groups)
    k = min(folds, len(uniq))
    if k < 2:
        return RIDGE_GRID[len(RIDGE_GRID) // 2]
    fold_of = {g: i % k for i, g in enumerate(uniq)}
    fold = np.array([fold_of[g] for g in groups])
    errs = []
    for alpha in RIDGE_GRID:
        e = 0.0
        for f in range(k):
            tr, va = fold != f, fold == f
            pred = _ridge(x[tr], y[tr], x[va], alpha)
            ref = _encode(y[va])
            sd = _encode(y[tr]).std(0) + 1e-6
            e += float(np.sum(((pred - ref) / sd) ** 2))
        errs.append(e)
    return RIDGE_GRID[int(np.argmin(errs))]


def pose_metrics(
    pos: np.ndarray, ang: np.ndarray, y_train: np.ndarray, y_test: np.ndarray
) -> dict[str, float]:
    """The module doc's metrics for predicted positions ``(N, 3)`` and angles ``(N, 3)``."""
    pos_err = np.linalg.norm(pos - y_test[:, :3], axis=1)
    ang_err = np.degrees(np.abs(wrap_angle(ang - y_test[:, 3:6])))
    scale = np.concatenate([y_train[:, :3].std(0), np.ones(3)]) + 1e-9
    diff = np.hstack([pos - y_test[:, :3], wrap_angle(ang - y_test[:, 3:6])]) / scale
    ok = (pos_err < POS_THRESHOLD_M) & np.all(ang_err < ANGLE_THRESHOLD_DEG, axis=1)
    return {
        "mse": float(np.mean(diff**2)),
        "acc": float(ok.mean()),
        "pos_err_m": float(pos_err.mean()),
        "angle_err_deg": float(ang_err.mean()),
        "n_train": int(len(y_train)),
        "n_test": int(len(y_test)),
    }


def fit_probe(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_test: np.ndarray,
    y_test: np.ndarray,
    groups: np.ndarray | None = None,
) -> dict[str, float]:
    """Ridge regression from features to the 6 pose dimensions, its strength cross-validated over ``groups``
    (training scenes; default: every sample its own group); metrics as in the module doc, plus ``ridge``."""
    g = np.arange(len(x_train)) if groups is None else np.asarray(groups)
    alpha = choose_ridge(x_train, y_train, g)
    pred = _ridge(x_train, y_train, x_test, alpha)
    out = pose_metrics(pred[:, :3], np.arctan2(pred[:, 3:6], pred[:, 6:9]), y_train, y_test)
    out["ridge"] = float(alpha)
    return out


def prior_metrics(y_train: np.ndarray, y_test: np.ndarray) -> dict[str, float]:
    """The predict-the-training-mean reference (angles averaged on the circle)."""
    pos = np.broadcast_to(y_train[:, :3].mean(0), y_test[:, :3].shape)
    ang = np.arctan2(np.sin(y_train[:, 3:6]).mean(0), np.cos(y_train[:, 3:6]).mean(0))
    return pose_metrics(pos, np.broadcast_to(ang, y_test[:, 3:6].shape), y_train, y_test)


def probe_split(probe_dir: str | Path, test_fraction: float = 0.3, seed: int = 0):
    """(images, targets, scenes, test mask) of a probe set, split by scene (deterministic)."""
    from rosa.data.store import load_dataset

    ds = load_dataset(probe_dir)
    images = [np.asarray(im.convert("RGB")) for im in ds["image"]]
    y = np.asarray(ds["target"], dtype=np.float64)
    scenes = np.asarray(ds["scene"])
    uniq = np.unique(scenes)
    rng = np.random.default_rng(seed)
    test_scenes = set(
        rng.choice(uniq, size=max(1, int(round(test_fraction * len(uniq)))), replace=False).tolist()
    )
    test = np.array([s in test_scenes for s in scenes])
    if test.all() or not test.any():
        raise ValueError(
            f"probe set {probe_dir}: need at least 2 scenes to split train/test, got {len(uniq)}"
        )
    return images, y, scenes, test


def run_probe(checkpoint: str | Path, split: tuple) -> dict[str, float]:
    """Probe one checkpoint on a :func:`probe_split` (load the split once for all the models compared)."""
    images, y, scenes, test = split
    x = probe_features(checkpoint, images)
    return fit_probe(x[~test], y[~test], x[test], y[test], groups=scenes[~test])


def run_prior(split: tuple) -> dict[str, float]:
    """The predict-the-mean row on the same split as :func:`run_probe`."""
    _, y, _, test = split
    return prior_metrics(y[~test], y[test])
