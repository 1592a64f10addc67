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
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rosa.core import STATE_INSTRUCTION, wrap_angle

POS_THRESHOLD_M = 0.03
ANGLE_THRESHOLD_DEG = 10.0
RIDGE = 1e-2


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


def fit_probe(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, y_test: np.ndarray) -> dict[str, float]:
    """Ridge regression from features to the 6 pose dimensions; metrics as in the module doc."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt, xe = (x_train - mu) / sd, (x_test - mu) / sd
    xt = np.hstack([xt, np.ones((len(xt), 1))])
    xe = np.hstack([xe, np.ones((len(xe), 1))])
    # Regress angles through their sine and cosine so the probe never has to cross the +-pi seam.
    def encode(y: np.ndarray) -> np.ndarray:
        return np.hstack([y[:, :3], np.sin(y[:, 3:6]), np.cos(y[:, 3:6])])

    yt = encode(y_train)
    ym, ys = yt.mean(0), yt.std(0) + 1e-6
    w = np.linalg.solve(xt.T @ xt + RIDGE * len(xt) * np.eye(xt.shape[1]), xt.T @ ((yt - ym) / ys))
    pred = (xe @ w) * ys + ym
    pos = pred[:, :3]
    ang = np.arctan2(pred[:, 3:6], pred[:, 6:9])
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
        "n_train": int(len(x_train)),
        "n_test": int(len(x_test)),
    }


def run_probe(checkpoint: str | Path, probe_dir: str | Path, test_fraction: float = 0.3, seed: int = 0) -> dict[str, float]:
    """Probe one checkpoint on the state samples in ``probe_dir`` (split by scene, deterministic)."""
    from rosa.data.store import load_dataset

    ds = load_dataset(probe_dir)
    images = [np.asarray(im.convert("RGB")) for im in ds["image"]]
    y = np.asarray(ds["target"], dtype=np.float64)
    scenes = np.asarray(ds["scene"])
    uniq = np.unique(scenes)
    rng = np.random.default_rng(seed)
    test_scenes = set(rng.choice(uniq, size=max(1, int(round(test_fraction * len(uniq)))), replace=False).tolist())
    test = np.array([s in test_scenes for s in scenes])
    if test.all() or not test.any():
        raise ValueError(f"probe set {probe_dir}: need at least 2 scenes to split train/test, got {len(uniq)}")
    x = probe_features(checkpoint, images)
    return fit_probe(x[~test], y[~test], x[test], y[test])
