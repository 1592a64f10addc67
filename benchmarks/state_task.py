"""Robot-state estimation alone: can a model read the arm's 7-DoF state off the image?

    # collects its data into OUT/states_train and OUT/states_test on the first run (or pass --train/--test)
    PYTHONPATH=src python benchmarks/state_task.py --out outputs/state_task --configs vla,imagebc
    # the foveated tower (+ TCP-heatmap label) for both models, same data
    PYTHONPATH=src python benchmarks/state_task.py --out outputs/state_task --configs vla-fovea,imagebc-fovea
    # soft bin targets for the VLA rows (their runs and table rows are tagged "sigma 16")
    PYTHONPATH=src python benchmarks/state_task.py --out outputs/state_task --configs vla-fovea --bin-sigma 16

States are drawn as the experts hold the gripper (``rosa.sim.tasks.base.top_down``: roll = pitch = 0, any yaw):
roll and pitch within +-``--tilt`` rad, yaw in [-90, 90) deg, the TCP anywhere in the default
:class:`rosa.data.states.WorkspaceConfig` box that the camera sees, gripper open or closed at random. Training
states come from ``--train-scenes`` scenes of ``--tasks`` (seed ``--seed``), held-out states from
``--test-scenes`` other scenes (seed ``--seed + 1000``: other layouts, disjoint scene seeds).

Rows (``--configs``), each trained on the state samples only (``rosa.train.train``; ``val_fraction`` 0):

* ``vla``           the xs VLA fine-tuned from the bundled pretrained VLM (``--pretrained``), the paper's recipe;
* ``vla-objects``   the xs VLA (keypoint tower) from the bundled ``xs-objects`` VLM (never asked about the arm);
* ``vla-vit``       the ``xs-vit`` patch-token LLaVA (the paper's architecture) from the bundled ``xs-vit`` VLM, the
  same pretraining recipe as ``vla-objects``: the two architectures side by side;
* ``imagebc``       the Image-BC reference (keypoint CNN + MLP regression), from scratch;
* ``vla-fovea``     ``vla`` with the foveated tower (:mod:`rosa.model.tower`: a crop of the full-resolution image
  at a soft-argmax gripper location, encoded into extra image tokens; new parameters start fresh) and the
  auxiliary TCP-heatmap loss on the state samples (``TrainConfig.tcp_heatmap_weight``);
* ``imagebc-fovea`` Image-BC with the same tower options and label;
* ``vla-fovea-nohm``, ``imagebc-fovea-nohm``: the fovea without the heatmap label.

Each row is evaluated on the held-out states through the policy (``rosa.policy.load_policy``), beside the prior
(the training-set mean state): TCP position error (mean, median and per axis, cm), yaw error modulo a half turn
(deg), gripper accuracy. Finished runs are cached in ``--out`` and not retrained.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rosa.core import grasp_yaw_error_deg

FOVEA = {"tokens": 4}
ROWS: dict[str, dict] = {
    "vla": dict(preset="xs", model="rosa", init=True),
    # The two architectures from one pretraining recipe (no arm question, where answers in text): keypoint and patch
    # tokens, each from its bundled VLM.
    "vla-objects": dict(preset="xs", model="rosa", init=True, vlm="xs-objects"),
    "vla-vit": dict(preset="xs-vit", model="rosa", init=True, vlm="xs-vit"),
    "imagebc": dict(preset="imagebc", model="imagebc", init=False),
    "vla-fovea": dict(preset="xs", model="rosa", init=True, fovea=True, heatmap=True),
    "imagebc-fovea": dict(preset="imagebc", model="imagebc", init=False, fovea=True, heatmap=True),
    "vla-fovea-nohm": dict(preset="xs", model="rosa", init=True, fovea=True, heatmap=False),
    "imagebc-fovea-nohm": dict(preset="imagebc", model="imagebc", init=False, fovea=True, heatmap=False),
}


def collect(out: Path, split: str, args) -> Path:
    """The state dataset ``out`` (collected, or resumed, with :func:`rosa.data.states.collect_states`)."""
    from rosa.data.states import StateCollectionConfig, collect_states
    from rosa.data.workspace import WorkspaceConfig

    train = split == "train"
    n_scenes = args.train_scenes if train else args.test_scenes
    per_scene = args.train_samples // n_scenes if train else args.test_samples // n_scenes
    ws = WorkspaceConfig(roll=(-args.tilt, args.tilt), pitch=(-args.tilt, args.tilt))
    cfg = StateCollectionConfig(
        tasks=tuple(args.tasks.split(",")),
        num_scenes=n_scenes,
        samples_per_scene=per_scene,
        seed=args.seed if train else args.seed + 1000,
        out=str(out),
        image_size=args.image_size,
        workspace=ws,
        workers=args.workers,
    )
    return collect_states(cfg, progress=args.progress)


def load_states(path: str) -> tuple[np.ndarray, np.ndarray]:
    from rosa.train.data import load_table

    t = load_table((path,))
    return t.images.numpy(), t.targets


def errors(preds: np.ndarray, targets: np.ndarray) -> dict:
    d = preds[:, :3] - targets[:, :3]
    pos = np.linalg.norm(d, axis=1)
    return {
        "pos_mean_cm": 100 * float(pos.mean()),
        "pos_median_cm": 100 * float(np.median(pos)),
        **{f"{a}_cm": 100 * float(np.abs(d[:, i]).mean()) for i, a in enumerate("xyz")},
        "yaw_deg": float(grasp_yaw_error_deg(preds[:, 5], targets[:, 5]).mean()),
        "gripper_acc": float(np.mean((preds[:, 6] >= 0.5) == (targets[:, 6] >= 0.5))),
    }


def evaluate(run: Path, images: np.ndarray, targets: np.ndarray, bs: int = 64) -> dict:
    from rosa.core import STATE_INSTRUCTION
    from rosa.policy import load_policy

    pol = load_policy(run)
    preds = np.concatenate(
        [
            pol.predict(list(images[i : i + bs]), [STATE_INSTRUCTION] * len(images[i : i + bs]))
            for i in range(0, len(images), bs)
        ]
    )
    return errors(preds, targets)


def _init(row: dict, args) -> str | None:
    """The VLM a row starts from: its own bundled one (``vlm``), else ``--pretrained``; None from scratch."""
    if not row["init"]:
        return None
    if "vlm" not in row:
        return args.pretrained
    from rosa.pretrain import BUNDLED_DIR

    final = BUNDLED_DIR / row["vlm"] / "final"
    if not (final / "model.safetensors").is_file():
        raise SystemExit(
            f"no bundled VLM {row['vlm']!r} ({final}): pretrain it with the command in its recipe.json"
        )
    return str(final)


def run_row(name: str, seed: int, args) -> Path:
    from rosa.train import TrainConfig, train

    row = ROWS[name]
    extra: dict = {}
    if row.get("fovea"):
        extra["fovea"] = dict(FOVEA, input_size=args.image_size)
    vla = row["model"] == "rosa"
    tag = f"{name}-seed{seed}-steps{args.steps}" + (
        f"-sigma{args.bin_sigma:g}" if vla and args.bin_sigma else ""
    )
    if row.get("heatmap") and args.heatmap_weight != 1.0:
        tag += f"-hm{args.heatmap_weight:g}"
    cfg = TrainConfig(
        data=(args.train,),
        out=str(Path(args.out) / tag),
        preset=row["preset"],
        model=row["model"],
        init=_init(row, args),
        max_steps=args.steps,
        lr=args.lr,
        batch_size=args.batch_size,
        seed=seed,
        val_fraction=0.0,  # the held-out scenes are the test set
        save_epoch_checkpoints=False,
        save_every_steps=200,
        progress=args.progress,
        tcp_heatmap_weight=args.heatmap_weight if row.get("heatmap") else 0.0,
        bin_sigma=args.bin_sigma if vla else 0.0,
        extra=extra,
    )
    t0 = time.time()
    run = train(cfg)
    print(f"  {Path(cfg.out).name}: trained in {time.time() - t0:.0f} s (0 s: cached)", flush=True)
    return run


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="runs, results.json and (unless given) the datasets")
    ap.add_argument("--train", help="a state dataset to train on (default: collect OUT/states_train)")
    ap.add_argument("--test", help="a held-out state dataset (default: collect OUT/states_test)")
    ap.add_argument(
        "--pretrained", default=None, help="the VLM the VLA rows start from (default: bundled xs)"
    )
    ap.add_argument("--configs", default="vla,imagebc")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--steps", type=int, default=1500, help="optimizer steps per run")
    ap.add_argument("--lr", type=float, default=None, help="default: the trainer's default for the row")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument(
        "--bin-sigma", type=float, default=0.0, help="soft bin targets for the VLA rows (bins; 0: one-hot)"
    )
    ap.add_argument("--heatmap-weight", type=float, default=1.0, help="TCP-heatmap loss weight (its rows)")
    ap.add_argument("--tasks", default="pick_place", help="scenes the states are collected in")
    ap.add_argument("--train-scenes", type=int, default=100)
    ap.add_argument("--train-samples", type=int, default=2000)
    ap.add_argument("--test-scenes", type=int, default=30)
    ap.add_argument("--test-samples", type=int, default=300)
    ap.add_argument("--tilt", type=float, default=0.05, help="roll and pitch range (+-rad) around top-down")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0, help="training scenes' seed (held-out: seed + 1000)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--collect-only", action="store_true")
    ap.add_argument("--progress", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    if args.train is None:
        args.train = str(collect(out / "states_train", "train", args))
    if args.test is None:
        args.test = str(collect(out / "states_test", "test", args))
    from rosa.data.store import read_meta

    shared = set(read_meta(args.train)["seeds"]["scenes"]) & set(read_meta(args.test)["seeds"]["scenes"])
    if shared:
        raise SystemExit(f"--train and --test share scene seeds {sorted(shared)[:5]}: not held out")
    if args.collect_only:
        return
    if args.pretrained is None:
        from rosa.pretrain import BUNDLED_DIR

        bundled = BUNDLED_DIR / "xs" / "final"
        args.pretrained = str(bundled) if (bundled / "model.safetensors").is_file() else ""
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise SystemExit(f"unknown config(s) {unknown}; expected some of {list(ROWS)}")
    if any(ROWS[n]["init"] and "vlm" not in ROWS[n] for n in names) and not args.pretrained:
        raise SystemExit("no bundled VLM found for the VLA rows: pass --pretrained")
    images, targets = load_states(args.test)
    _, train_targets = load_states(args.train)
    prior = np.tile(train_targets.mean(0), (len(targets), 1))
    table: dict[str, list[dict]] = {"prior (training mean)": [errors(prior, targets)]}
    for name in names:
        for seed in (int(s) for s in args.seeds.split(",")):
            res = evaluate(run_row(name, seed, args), images, targets)
            print(f"  {name} seed {seed}: {res}", flush=True)
            label = name + (
                f" hm {args.heatmap_weight:g}"
                if ROWS[name].get("heatmap") and args.heatmap_weight != 1.0
                else ""
            )
            label = label + (
                f" sigma {args.bin_sigma:g}" if args.bin_sigma and ROWS[name]["model"] == "rosa" else ""
            )
            table.setdefault(label, []).append(res)
    print(
        f"\nstate estimation: {len(train_targets)} training states, {len(targets)} held-out states "
        f"({args.tasks}, tilt +-{args.tilt} rad); {args.steps} steps, batch {args.batch_size}, "
        f"{args.threads} thread(s)"
    )
    keys = ["pos_mean_cm", "pos_median_cm", "x_cm", "y_cm", "z_cm", "yaw_deg", "gripper_acc"]
    heads = ["pos mean cm", "median", "x", "y", "z", "yaw deg", "gripper", "runs"]
    print(f"{'config':<22}" + "".join(f"{h:>12}" for h in heads))
    for label, rs in table.items():
        cells = [np.mean([r[k] for r in rs]) for k in keys]
        print(
            f"{label:<22}"
            + "".join(f"{c:>12.2f}" for c in cells[:-1])
            + f"{cells[-1]:>12.3f}"
            + f"{len(rs):>12}"
        )
    out.mkdir(parents=True, exist_ok=True)
    from rosa.atomic import atomic_write_json

    atomic_write_json(out / "results.json", {"args": vars(args), "table": table})


if __name__ == "__main__":
    sys.exit(main())
