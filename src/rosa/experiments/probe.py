"""Linear probe of 3D understanding (paper Tab. 7): ``rosa experiment probe``.

Freeze a model, feed it images of a *new* held-out set of robot-state samples (scenes no model trained on, drawn
in the demos' feasible workspace) with the state instruction, take the LLM's last-layer hidden states, and fit
one linear layer (ridge regression, closed form) from them to the end-effector state. Two feature sets:

* ``answer``: the last prompt position, the one that emits the first state token (what the paper probes);
* ``image``: the mean over the image-token positions, which a model that never learned to answer about the
  state still carries spatial information in.

Per model and seed the feature set with the lower cross-validated error *on the probe's training scenes* is kept
(both are in results.json), so the choice never sees the test scenes. Reported on the held-out scenes:

* ``mse``: mean squared error over the six pose dimensions, each scaled by its training std (yaw modulo a
  half turn, as a parallel gripper looks the same at yaw y and y + 180);
* ``acc``: the fraction with position error < ``POS_THRESHOLD_M`` and every angle error < ``ANGLE_THRESHOLD_DEG``
  (the paper's threshold accuracy);
* per component: ``pos_err_m``, ``roll_err_deg``, ``pitch_err_deg``, ``yaw_err_deg`` (modulo a half turn) and
  ``gripper_acc``, so a model at chance on one angle cannot hide what it learned about position.

The ridge strength is cross-validated over training scenes (``RIDGE_GRID``): a fixed weak ridge on a few
hundred samples overfits and scores worse than predicting the mean. :func:`prior_metrics` is that prior's row.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rosa.core import STATE_INSTRUCTION, grasp_yaw_error_deg, wrap_angle
from rosa.experiments.harness.report import Report, bar_chart, fmt_ms, sample_std
from rosa.experiments.harness.runner import ArmSpec, StateSpec
from rosa.experiments.harness.stats import paired_t_greater
from rosa.experiments.harness.study import PAPER, Experiment

POS_THRESHOLD_M = 0.03
ANGLE_THRESHOLD_DEG = 10.0
RIDGE_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)  # times the number of training samples
CV_FOLDS = 5
FEATURES = ("answer", "image")
# The probe's training states' mean pose for every test state: a global mean, like the mechanism study's keyframe
# prior (not a per-task-keyframe mean).
PRIOR = "global-mean prior"
# What results.json files written before the prior had a distinct name call its row.
LEGACY_PRIOR = "predict-the-mean prior"


def probe_features(
    checkpoint: str | Path, images: list[np.ndarray], batch_size: int = 32
) -> dict[str, np.ndarray]:
    """``{"answer": (N, d), "image": (N, d)}`` float64 frozen last-layer LLM features (see the module doc)."""
    import torch

    from rosa.model.checkpoint import load_model, resolve_checkpoint

    model, processor = load_model(resolve_checkpoint(checkpoint))
    model.eval()
    feats: dict[str, list[np.ndarray]] = {k: [] for k in FEATURES}
    with torch.inference_mode():
        for start in range(0, len(images), batch_size):
            chunk = images[start : start + batch_size]
            batch = processor.encode_prompts(chunk, [STATE_INSTRUCTION] * len(chunk))
            batch["pixel_values"] = batch["pixel_values"].to(next(model.parameters()).dtype)
            h = model.model(**batch).last_hidden_state.float()
            # Left-padded prompts: the last position is the end of every prompt.
            feats["answer"].append(h[:, -1].numpy().astype(np.float64))
            mask = (batch["input_ids"] == processor.ids.image).unsqueeze(-1).float()
            pooled = (h * mask).sum(1) / mask.sum(1).clamp(min=1.0)
            feats["image"].append(pooled.numpy().astype(np.float64))
    return {k: np.concatenate(v) for k, v in feats.items()}


def _encode(y: np.ndarray) -> np.ndarray:
    # Angles through sine and cosine so the probe never crosses the +-pi seam; yaw doubled (a half-turn symmetry);
    # the gripper as is (read out thresholded at 0.5).
    ang = np.column_stack([y[:, 3], y[:, 4], 2.0 * y[:, 5]])
    return np.hstack([y[:, :3], np.sin(ang), np.cos(ang), y[:, 6:7]])


def _decode(e: np.ndarray) -> np.ndarray:
    ang = np.arctan2(e[:, 3:6], e[:, 6:9])
    return np.column_stack([e[:, :3], ang[:, 0], ang[:, 1], ang[:, 2] / 2.0, e[:, 9]])


def _ridge(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, alpha: float) -> np.ndarray:
    """Closed-form ridge on standardised features and targets; predictions in ``_encode`` space."""
    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    xt = np.hstack([(x_train - mu) / sd, np.ones((len(x_train), 1))])
    xe = np.hstack([(x_test - mu) / sd, np.ones((len(x_test), 1))])
    yt = _encode(y_train)
    ym, ys = yt.mean(0), yt.std(0) + 1e-6
    # The dual form when features outnumber samples: the same solution, a far smaller system.
    if xt.shape[1] > len(xt):
        k = xt @ xt.T + alpha * len(xt) * np.eye(len(xt))
        return (xe @ (xt.T @ np.linalg.solve(k, (yt - ym) / ys))) * ys + ym
    w = np.linalg.solve(xt.T @ xt + alpha * len(xt) * np.eye(xt.shape[1]), xt.T @ ((yt - ym) / ys))
    return (xe @ w) * ys + ym


def cv_errors(x: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int = CV_FOLDS) -> list[float]:
    """Cross-validated squared error (standardised, ``_encode`` space) of every ``RIDGE_GRID`` value; folds by group."""
    uniq = np.unique(groups)
    k = min(folds, len(uniq))
    if k < 2:
        return [0.0] * len(RIDGE_GRID)
    fold_of = {g: i % k for i, g in enumerate(uniq)}
    fold = np.array([fold_of[g] for g in groups])
    errs = []
    for alpha in RIDGE_GRID:
        e = 0.0
        for f in range(k):
            tr, va = fold != f, fold == f
            pred = _ridge(x[tr], y[tr], x[va], alpha)
            sd = _encode(y[tr]).std(0) + 1e-6
            e += float(np.sum(((pred - _encode(y[va])) / sd) ** 2))
        errs.append(e / len(x))
    return errs


def _best_ridge(errs: list[float]) -> float:
    """The ``RIDGE_GRID`` value with the lowest cross-validated error (the middle one when CV cannot tell)."""
    return RIDGE_GRID[int(np.argmin(errs))] if len(set(errs)) > 1 else RIDGE_GRID[len(RIDGE_GRID) // 2]


def pose_metrics(pred: np.ndarray, y_train: np.ndarray, y_test: np.ndarray) -> dict[str, float]:
    """The module doc's metrics for predicted states ``(N, 7)`` against ``y_test``."""
    pos_err = np.linalg.norm(pred[:, :3] - y_test[:, :3], axis=1)
    roll = np.degrees(np.abs(wrap_angle(pred[:, 3] - y_test[:, 3])))
    pitch = np.degrees(np.abs(wrap_angle(pred[:, 4] - y_test[:, 4])))
    yaw = grasp_yaw_error_deg(pred[:, 5], y_test[:, 5])
    scale = np.concatenate([y_train[:, :3].std(0), np.ones(3)]) + 1e-9
    ang = np.radians(np.column_stack([roll, pitch, yaw]))
    diff = np.hstack([pred[:, :3] - y_test[:, :3], ang]) / scale
    ok = (pos_err < POS_THRESHOLD_M) & (np.maximum(np.maximum(roll, pitch), yaw) < ANGLE_THRESHOLD_DEG)
    return {
        "mse": float(np.mean(diff**2)),
        "acc": float(ok.mean()),
        "pos_err_m": float(pos_err.mean()),
        "roll_err_deg": float(roll.mean()),
        "pitch_err_deg": float(pitch.mean()),
        "yaw_err_deg": float(yaw.mean()),
        "gripper_acc": float(((pred[:, 6] > 0.5) == (y_test[:, 6] > 0.5)).mean()),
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
    """Ridge regression from features to the 7-DoF state, its strength cross-validated over ``groups`` (training
    scenes; default: every sample its own group); the module doc's metrics plus ``ridge`` and ``cv_error``."""
    g = np.arange(len(x_train)) if groups is None else np.asarray(groups)
    errs = cv_errors(x_train, y_train, g)
    alpha = _best_ridge(errs)
    out = pose_metrics(_decode(_ridge(x_train, y_train, x_test, alpha)), y_train, y_test)
    out["ridge"] = float(alpha)
    out["cv_error"] = float(min(errs))
    return out


def prior_metrics(y_train: np.ndarray, y_test: np.ndarray) -> dict[str, float]:
    """The predict-the-training-mean reference (angles averaged on the circle, yaw on the half circle, the
    majority gripper)."""
    e = _encode(y_train).mean(0)
    e[9] = float((y_train[:, 6] > 0.5).mean() > 0.5)
    pred = np.broadcast_to(_decode(e[None]), (len(y_test), 7))
    return pose_metrics(pred, y_train, y_test)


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


def run_probe(checkpoint: str | Path, split: tuple) -> dict[str, Any]:
    """Probe one checkpoint on a :func:`probe_split` with both feature sets; ``kept`` names the one whose
    cross-validated error on the training scenes is lower, and its metrics are copied to the top level."""
    images, y, scenes, test = split
    feats = probe_features(checkpoint, images)
    by = {k: fit_probe(x[~test], y[~test], x[test], y[test], groups=scenes[~test]) for k, x in feats.items()}
    kept = min(by, key=lambda k: by[k]["cv_error"])
    return {**by[kept], "kept": kept, "features": by}


def run_prior(split: tuple) -> dict[str, float]:
    """The global-mean prior's row on the same split as :func:`run_probe`."""
    _, y, _, test = split
    return prior_metrics(y[~test], y[test])


# --------------------------------------------------------------------------- the experiment
METRICS = ("acc", "mse", "pos_err_m", "roll_err_deg", "pitch_err_deg", "yaw_err_deg", "gripper_acc")


def probe_set_spec(exp: Experiment) -> StateSpec:
    """A NEW held-out state set: its own seed and scenes, never used for training, in the base demos' workspace."""
    sc = exp.scale
    return StateSpec(
        "relevant",
        sc.probe_scenes,
        sc.probe_samples_per_scene,
        tasks=sc.tasks,
        seed=777,
        image_size=sc.image_size,
        workspace_from=exp.demos(sc.base_demos),
    )


def probe_arms(exp: Experiment) -> dict[str, Callable[[int], ArmSpec]]:
    """The trained rows' arms by seed, on the base rung's demos: the other tables' own runs, reused."""
    d = exp.demos(exp.scale.base_demos)
    return {
        "baseline": lambda s: exp.arm("baseline", d, s),
        "ROSA": lambda s: exp.arm("rosa", d, s, ratio=0.25),
        "ROSA, shuffled labels": lambda s: exp.arm("rosa-shuffled", d, s, ratio=0.25, shuffle_state_labels=True),
    }  # fmt: skip


def _untrained_models(exp: Experiment) -> list[str]:
    """One randomly initialised model per seed (the untrained row), saved once in the workspace."""
    from rosa.model import build_model, get_preset, save_model

    out = []
    for s in exp.scale.seeds:
        path = exp.ws.root / "untrained" / f"seed{s}"
        if not (path / "config.json").exists():
            import torch

            from rosa.data.store import bounds_of

            torch.manual_seed(s)
            model, proc = build_model(
                get_preset("xs"), bounds_of(exp.ws.demos(exp.demos(exp.scale.base_demos))), []
            )
            save_model(model, proc, path)
        out.append(str(path))
    return out


def _mean_rows(per_seed: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Each model's metrics as (mean, sample std) over seeds, with the kept feature sets."""
    res: dict[str, Any] = {}
    for name, outs in per_seed.items():
        res[name] = {
            k: (float(np.mean([o[k] for o in outs])), sample_std([o[k] for o in outs])) for k in METRICS
        }
        res[name]["kept"] = [o["kept"] for o in outs]
        res[name]["by_features"] = {
            f: {k: float(np.mean([o["features"][f][k] for o in outs])) for k in METRICS} for f in FEATURES
        }
    return res


def probe(exp: Experiment) -> Path:
    """Rows: the prior, an untrained model, the bundled VLM, and per training seed the baseline, ROSA and the
    shuffled-label ROSA control (the same state images with permuted targets) on the base rung's demos."""
    sc = exp.scale
    probe_set = exp.ws.states(probe_set_spec(exp))
    untrained = _untrained_models(exp)
    vlm = Path(exp.ws.pretrained(exp.pre)).resolve()
    split = probe_split(probe_set)  # decoded once for every model
    key = f"probe-{Path(probe_set).name}"
    per_seed: dict[str, list[dict[str, Any]]] = {
        "untrained": [run_probe(c, split) for c in untrained],
        "VLM (pretrained)": [run_probe(vlm, split)],
    }
    # Relative to the working directory when inside it (the bundled VLM is in the package): no local paths.
    vlm_name = str(vlm.relative_to(Path.cwd())) if vlm.is_relative_to(Path.cwd()) else str(vlm)
    models: dict[str, list[str]] = {"untrained": untrained, "VLM (pretrained)": [vlm_name]}
    for name, make in probe_arms(exp).items():
        models[name], per_seed[name] = [], []
        for s in sc.seeds:
            # Recorded per run, so the table is redrawn on a machine without the trained runs.
            run = exp.ws.run_dir(make(s), exp.pre).name
            got = exp.records.get(run, key)
            if got is None:
                got = run_probe(exp.ws.train(make(s), exp.pre), split)
                exp.records.put(run, key, got)
            models[name].append(run)
            per_seed[name].append(got)
        exp.console.print(f"probe: {name} done ({len(sc.seeds)} seed(s))", highlight=False)
    # One constant answer: no spread over seeds (None, shown without a ± ).
    res: dict[str, Any] = {PRIOR: {k: (float(v), None) for k, v in run_prior(split).items()}}
    res.update(_mean_rows(per_seed))
    tests = {}
    if len(sc.seeds) >= 2:
        pos = {
            n: [o["pos_err_m"] for o in per_seed[n]] for n in ("baseline", "ROSA", "ROSA, shuffled labels")
        }
        tests = {
            "ROSA < baseline": paired_t_greater(pos["baseline"], pos["ROSA"]),
            "ROSA < shuffled": paired_t_greater(pos["ROSA, shuffled labels"], pos["ROSA"]),
        }
    results = {
        "models": models,
        "probe": res,
        "per_seed": per_seed,
        "p_pos_err": tests,
        "paper": PAPER["probe"],
    }
    results["data"] = {
        "probe_set": Path(probe_set).name,
        "n_train": int((~split[3]).sum()),
        "n_test": int(split[3].sum()),
    }
    return exp.write(results, probe_report(exp, results))


def probe_report(exp: Experiment, results: dict[str, Any]) -> Report:
    res = {PRIOR if n == LEGACY_PRIOR else n: r for n, r in results["probe"].items()}
    rep = Report(f"Linear probe of 3D understanding (paper Tab. 7), scale '{exp.scale.name}'")
    data = results.get("data", {})
    rep.text(
        f"Ridge probe on frozen last-layer LLM features, ridge strength cross-validated over the probe's training "
        f"scenes; {data.get('n_train', '?')} training and {data.get('n_test', '?')} test states from scenes no model "
        f"trained on. Accuracy = position error < {100 * POS_THRESHOLD_M:.0f} cm and every angle error < "
        f"{ANGLE_THRESHOLD_DEG:.0f}° (yaw modulo a half turn). MSE over the six standardised pose dimensions. "
        "Features: the answer position or the pooled image tokens, whichever cross-validates better on the "
        "training scenes (per model and seed). Mean ± sample std over training seeds; n=1 where a row has one "
        "value (the VLM, the prior)."
    )

    def cell(r: dict, k: str, scale: float = 1.0, digits: int = 1) -> str:
        m, s = r[k]
        return fmt_ms(scale * m, None if s is None else scale * s, digits)

    rows = []
    for n, r in res.items():
        kept = r.get("kept")
        kept_s = "-" if not kept else ", ".join(f"{f} ×{kept.count(f)}" for f in FEATURES if f in kept)
        rows.append(
            [n, kept_s, cell(r, "acc", 100, 0), f"{r['mse'][0]:.2f}", cell(r, "pos_err_m", 100),
             cell(r, "yaw_err_deg"), cell(r, "roll_err_deg"), cell(r, "pitch_err_deg"), cell(r, "gripper_acc", 1, 2)]
        )  # fmt: skip
    rep.table(
        ["model", "features", "acc %", "MSE", "pos err (cm)", "yaw err (°)", "roll err (°)", "pitch err (°)",
         "gripper acc"],
        rows,
    )  # fmt: skip
    by = {n: r["by_features"] for n, r in res.items() if "by_features" in r}
    if by:
        rep.heading("Both feature sets (position error, cm, mean over seeds)")
        rep.table(
            ["model", *FEATURES],
            [[n, *[f"{100 * v[f]['pos_err_m']:.1f}" for f in FEATURES]] for n, v in by.items()],
        )
    if results.get("p_pos_err"):
        rep.text(
            "One-sided paired t-test by training seed on the probe's position error: "
            + "; ".join(f"{k}: p = {v:.3f}" for k, v in results["p_pos_err"].items())
            + "."
        )
    rep.heading("Paper")
    rep.table(["model", "acc %", "error"], [list(r) for r in PAPER["probe"]["rows"]])
    png = bar_chart(
        list(res),
        {
            "position error": (
                [100 * r["pos_err_m"][0] for r in res.values()],
                [None if r["pos_err_m"][1] is None else 100 * r["pos_err_m"][1] for r in res.values()],
            )
        },
        exp.out / "probe_error.png",
        ylabel="probe position error (cm)",
        title="linear probe: end-effector position error (lower is better)",
    )
    rep.image(png, "Probe position error per model (paper Tab. 7 reports accuracy and error)")
    return rep
