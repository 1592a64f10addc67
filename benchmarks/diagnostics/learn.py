"""Learnability on pick-and-place: held-out keyframe position error of trained policies beside the mean prior.

    # data (once): 100 training demos, 30 held-out demos (other seeds), a robot-state pool
    .venv/bin/rosa collect demos --tasks pick_place --episodes-per-task 100 --seed 0 --out outputs/diag/pp_train \\
        --image-size 96
    .venv/bin/rosa collect demos --tasks pick_place --episodes-per-task 30 --seed 1000 --out outputs/diag/pp_test \\
        --image-size 96
    .venv/bin/rosa collect states --scenes relevant --tasks pick_place --num-scenes 30 --samples-per-scene 20 \\
        --out outputs/diag/pp_states --image-size 96
    # the "pretrained" rows start from a `rosa pretrain` VLM: the bundled one, or P/final of `rosa pretrain --out P`
    .venv/bin/python benchmarks/diagnostics/learn.py --train outputs/diag/pp_train --test outputs/diag/pp_test \\
        --states outputs/diag/pp_states --pretrained src/rosa/model/bundled/xs/final --out outputs/diag/learn --seeds 0,1,2 \\
        --steps 1500 \\
        --configs pretrained-frozen,rosa-pretrained-frozen,imagebc

Rows (``--configs``, comma-separated):

* ``xs``        the default VLA (keypoint tower, random init), expert actions only -- the baseline;
* ``rosa``      ``xs`` + robot states mixed on the fly at 1:4 (paper Sec. 3.3);
* ``clip``      ``xs-clip``: the same LM with a tiny from-scratch CLIP ViT tower instead of the keypoint tower;
* ``pretrained`` ``xs`` started from ``rosa pretrain`` (``--init``);
* ``pretrained-frozen`` the same with the pretrained vision tower frozen (``freeze_vision``);
* ``rosa-pretrained``, ``rosa-pretrained-frozen``: those two with robot states at 1:4;
* ``pretrained-vlr``, ``rosa-pretrained-vlr``: the tower trained at a tenth of the lr (``vision_lr_scale``);
* ``imagebc``   the Image-BC reference (CNN + MLP regression).

Each row trains with the trainer (``rosa.train.train``) and is evaluated on *every* keyframe of the held-out
demos through the policy itself (``rosa.policy.load_policy``: free-running constrained decoding), reporting the
Euclidean position error (mean and median, cm), gripper accuracy and yaw error (degrees, modulo a half turn;
also per item, over all its keyframes and at the grasp, keyframes 0-1; the banana's, the one item whose yaw the
image shows, is printed);
and per keyframe index the error and how often the prediction lies nearer the pose the arm is already at than
the target (a policy that cannot tell the task's phase from the image repeats where it is). The prior predicts the training-set mean action. Runs are
cached in ``--out`` (a finished run is not retrained), so the table can be rebuilt cheaply.
``--lr-sweep 2e-5,1e-4,...`` trains the ``xs`` row at each lr instead (how the tiny-preset default was picked).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rosa.core import grasp_yaw_error_deg


def load_eval(test_dir: str):
    """Held-out keyframe samples: images, instructions, targets, and each one's keyframe index in its episode
    (``rosa.experiments.harness.offline.keyframe_rows``: demo-augmentation frames are left out)."""
    from rosa.data.store import load_dataset
    from rosa.experiments.harness.offline import keyframe_rows
    from rosa.train.data import load_table

    t = load_table((test_dir,))
    ds = load_dataset(test_dir)
    rows, index = keyframe_rows(ds)
    episode = np.asarray(ds.select_columns(["episode"])["episode"])[rows]
    instructions = [t.instructions[i] for i in rows]
    return t.images[torch.as_tensor(rows)].numpy(), instructions, t.targets[rows], (episode, index)


def evaluate(
    run: Path, images: np.ndarray, instructions: list[str], targets: np.ndarray, keyframes, bs: int = 64
) -> dict:
    from rosa.policy import load_policy

    pol = load_policy(run)
    preds = np.concatenate(
        [pol.predict(list(images[i : i + bs]), instructions[i : i + bs]) for i in range(0, len(images), bs)]
    )
    return {
        **all_errors(preds, targets, instructions, keyframes[1]),
        "per_keyframe": per_keyframe(preds, targets, *keyframes),
    }


def all_errors(preds: np.ndarray, targets: np.ndarray, instructions: list[str], index: np.ndarray) -> dict:
    """:func:`errors`, with each item's yaw error over its keyframes and at the grasp: keyframes 0-1 (above the
    item, the grasp), the rows ``readout.py --yaw`` reads. Only the banana's yaw is visible: the strawberry's target
    is 0, the starfruit's within +-22.5 (rosa.sim.tasks.base.symmetric_yaw)."""
    from rosa.sim.tasks.pick_place import TRAIN_ITEMS

    yaw = grasp_yaw_error_deg(preds[:, 5], targets[:, 5])
    res = errors(preds, targets)
    for item in TRAIN_ITEMS:
        named = np.array([item in t.split() for t in instructions])
        if named.any():
            res[f"yaw_{item}_deg"] = float(yaw[named].mean())
            res[f"yaw_{item}_grasp_deg"] = float(yaw[named & (index <= 1)].mean())
    return res


def per_keyframe(
    preds: np.ndarray, targets: np.ndarray, episode: np.ndarray, index: np.ndarray
) -> list[dict]:
    """Position error per keyframe index; how often the prediction lies nearer the pose the arm is already at (the
    previous keyframe's target) than the target: a policy that cannot tell the task's phase repeats it; and how
    often the target of its own episode it lies nearest is a *later* keyframe's: it skips ahead, as if, above the
    item, the item were already held."""
    current = np.full_like(targets, np.nan)
    for i in np.flatnonzero(index > 0):
        current[i] = targets[(episode == episode[i]) & (index == index[i] - 1)][0]
    err = np.linalg.norm(preds[:, :3] - targets[:, :3], axis=1)
    to_current = np.linalg.norm(preds[:, :3] - current[:, :3], axis=1)
    ahead = np.zeros(len(preds), dtype=bool)
    for i in range(len(preds)):
        own = np.flatnonzero(episode == episode[i])
        ahead[i] = index[own[np.argmin(np.linalg.norm(targets[own, :3] - preds[i, :3], axis=1))]] > index[i]
    out = []
    for k in np.unique(index):
        m = index == k
        row = {
            "keyframe": int(k),
            "n": int(m.sum()),
            "pos_mean_cm": 100 * float(err[m].mean()),
            "pos_median_cm": 100 * float(np.median(err[m])),
            "nearest_later": float(ahead[m].mean()),
        }
        if k > 0:
            row["nearer_current"] = float(np.mean(to_current[m] < err[m]))
        out.append(row)
    return out


def print_per_keyframe(rows: list[dict]) -> None:
    print(
        f"    {'keyframe':>8} {'n':>4} {'mean (cm)':>10} {'median':>7} {'nearer the current pose':>24} "
        f"{'nearest a later target':>23}"
    )
    for r in rows:
        near = f"{r['nearer_current']:.2f}" if "nearer_current" in r else ""
        print(
            f"    {r['keyframe']:>8} {r['n']:>4} {r['pos_mean_cm']:>10.2f} {r['pos_median_cm']:>7.2f} {near:>24} "
            f"{r['nearest_later']:>23.2f}"
        )


def errors(preds: np.ndarray, targets: np.ndarray) -> dict:
    pos = np.linalg.norm(preds[:, :3] - targets[:, :3], axis=1)
    grip = float(np.mean((preds[:, 6] >= 0.5) == (targets[:, 6] >= 0.5)))
    return {
        "pos_mean_cm": 100 * float(pos.mean()),
        "pos_median_cm": 100 * float(np.median(pos)),
        "gripper_acc": grip,
        "yaw_mean_deg": float(grasp_yaw_error_deg(preds[:, 5], targets[:, 5]).mean()),
    }


ROWS = {
    "xs": dict(preset="xs", model="rosa", states=False, init=False),
    "rosa": dict(preset="xs", model="rosa", states=True, init=False),
    "clip": dict(preset="xs-clip", model="rosa", states=False, init=False),
    "pretrained": dict(preset="xs", model="rosa", states=False, init=True),
    "pretrained-frozen": dict(
        preset="xs", model="rosa", states=False, init=True, extra={"freeze_vision": True}
    ),
    "rosa-pretrained": dict(preset="xs", model="rosa", states=True, init=True),
    "rosa-pretrained-frozen": dict(
        preset="xs", model="rosa", states=True, init=True, extra={"freeze_vision": True}
    ),
    "pretrained-vlr": dict(
        preset="xs", model="rosa", states=False, init=True, train={"vision_lr_scale": 0.1}
    ),
    "rosa-pretrained-vlr": dict(
        preset="xs", model="rosa", states=True, init=True, train={"vision_lr_scale": 0.1}
    ),
    "imagebc": dict(preset="imagebc", model="imagebc", states=False, init=False),
}


def run_row(name: str, seed: int, args, lr: float | None = None) -> Path:
    from rosa.train import TrainConfig, train

    row = ROWS[name]
    if row["states"] and not args.states:
        raise SystemExit(f"row {name!r} needs --states")
    if row["init"] and not args.pretrained:
        raise SystemExit(f"row {name!r} needs --pretrained (a `rosa pretrain` output)")
    tag = f"{name}-seed{seed}" + (f"-lr{lr:g}" if lr is not None else "")
    if args.bin_sigma and row["model"] == "rosa":
        tag += f"-sigma{args.bin_sigma:g}"
    if args.token_noise and row["model"] == "rosa":
        tag += f"-noise{args.token_noise:g}"
    if args.vision_dropout and row["model"] == "rosa":
        tag += f"-vdrop{args.vision_dropout:g}"
    if args.lora and row["model"] == "rosa":
        tag += "-lora"
    cfg = TrainConfig(
        data=(args.train,),
        states=(args.states,) if row["states"] else (),
        out=str(Path(args.out) / tag),
        preset=row["preset"],
        model=row["model"],
        init=args.pretrained if row["init"] else None,
        epochs=args.epochs,
        max_steps=args.steps,
        lr=lr if lr is not None else args.lr,
        bin_sigma=args.bin_sigma if row["model"] == "rosa" else 0.0,
        token_noise=args.token_noise if row["model"] == "rosa" else 0.0,
        vision_dropout=args.vision_dropout if row["model"] == "rosa" else 0.0,
        lora=args.lora and row["model"] == "rosa",
        batch_size=args.batch_size,
        seed=seed,
        val_fraction=0.0,  # the held-out demos are the test set
        save_epoch_checkpoints=False,
        save_every_steps=200,
        progress=args.progress,
        extra=dict(row.get("extra", {})),
        **row.get("train", {}),
    )
    t0 = time.time()
    run = train(cfg)
    print(f"  {tag}: trained in {time.time() - t0:.0f} s", flush=True)
    return run


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True)
    ap.add_argument("--test", required=True)
    ap.add_argument("--states")
    ap.add_argument("--pretrained")
    ap.add_argument("--out", required=True)
    ap.add_argument("--configs", default="xs,rosa,clip,pretrained,imagebc")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--steps", type=int, default=0, help="optimizer steps per run (0: --epochs decide)")
    ap.add_argument("--lr", type=float, default=None, help="default: the trainer's default for the preset")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument(
        "--bin-sigma",
        type=float,
        default=0.0,
        help="soft bin targets for the VLA rows, std in bins (0: one-hot, the trainer's default)",
    )
    ap.add_argument(
        "--token-noise",
        type=float,
        default=0.0,
        help="noise (std, bins) on the teacher-forced pose tokens for the VLA rows (0: off)",
    )
    ap.add_argument(
        "--vision-dropout",
        type=float,
        default=0.0,
        help="dropout on the projected image tokens in training (TrainConfig.vision_dropout)",
    )
    ap.add_argument(
        "--lora", action="store_true", help="LoRA on the LM (TrainConfig.lora); the projector trains fully"
    )
    ap.add_argument("--lr-sweep", default="", help="comma-separated lrs: train the xs row at each instead")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--progress", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    images, instructions, targets, keyframes = load_eval(args.test)
    from rosa.train.data import load_table

    train_t = load_table((args.train,))
    mean = train_t.targets[~train_t.is_state].mean(0)
    table: dict[str, list[dict]] = {
        "prior (training mean)": [
            all_errors(np.tile(mean, (len(targets), 1)), targets, instructions, keyframes[1])
        ]
    }
    if args.lr_sweep:
        jobs = [("xs", float(lr)) for lr in args.lr_sweep.split(",")]
    else:
        jobs = [(c.strip(), None) for c in args.configs.split(",") if c.strip()]
    for name, lr in jobs:
        if name not in ROWS:
            raise SystemExit(f"unknown config {name!r}; expected some of {list(ROWS)}")
        label = name if lr is None else f"{name} lr={lr:g}"
        for seed in seeds:
            run = run_row(name, seed, args, lr)
            res = evaluate(run, images, instructions, targets, keyframes)
            print(
                f"  {label} seed {seed}: { ({k: v for k, v in res.items() if k != 'per_keyframe'}) }",
                flush=True,
            )
            print_per_keyframe(res["per_keyframe"])
            table.setdefault(label, []).append(res)
    n_train = int((~train_t.is_state).sum())
    print(
        f"\npick_place: {n_train} training keyframes (100 demos), {len(targets)} held-out keyframes; "
        f"epochs {args.epochs}, steps {args.steps or 'by epochs'}, seeds {seeds}"
    )
    print(
        f"{'config':<24} {'pos err mean (cm)':>18} {'median (cm)':>12} {'gripper acc':>12} "
        f"{'yaw err (deg)':>14} {'banana yaw':>11} {'at grasp':>9}  runs"
    )
    for label, rs in table.items():
        m = statistics.mean(r["pos_mean_cm"] for r in rs)
        sd = statistics.stdev(r["pos_mean_cm"] for r in rs) if len(rs) > 1 else 0.0
        med = statistics.mean(r["pos_median_cm"] for r in rs)
        g = statistics.mean(r["gripper_acc"] for r in rs)
        y = statistics.mean(r["yaw_mean_deg"] for r in rs)
        b = statistics.mean(r.get("yaw_banana_deg", float("nan")) for r in rs)
        bg = statistics.mean(r.get("yaw_banana_grasp_deg", float("nan")) for r in rs)
        print(
            f"{label:<24} {m:>11.2f} ± {sd:<4.2f} {med:>12.2f} {g:>12.3f} {y:>14.1f} {b:>11.1f} {bg:>9.1f}  {len(rs)}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"args": vars(args), "table": table}, indent=2))


if __name__ == "__main__":
    sys.exit(main())
