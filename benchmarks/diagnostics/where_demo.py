"""Where a pretrained VLM points on demo frames: its gripper answers per keyframe of held-out expert episodes.

``rosa pretrain`` measures its *where* answers on its own validation scenes (``where_error.json``). A fine-tuned
policy sees demo frames instead, where the gripper stands above, at or holding an item. This asks each checkpoint
"where is the gripper in the image?" on every keyframe observation of a held-out demo set and prints the pixel
error of its decoded answer, per keyframe index, with the mean vertical bias (+ = below the truth in the image).
The truth is the previous keyframe's target (where the expert sent the arm) projected by the task's camera; the
controller reaches it to a few millimetres. Keyframe 0 (the arm at home) is left out. A minute on 2 cores::

    .venv/bin/rosa collect demos --tasks pick_place --episodes-per-task 30 --seed 1000 --out outputs/diag/pp_test \\
        --image-size 96
    .venv/bin/rosa pretrain --out outputs/diag/vlm      # a VLM of your own beside the bundled one (optional)
    .venv/bin/python benchmarks/diagnostics/where_demo.py --test outputs/diag/pp_test src/rosa/model/bundled/xs/final \\
        outputs/diag/vlm/final
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv: list[str] | None = None) -> None:
    from rosa.data.store import load_dataset
    from rosa.experiments.harness.offline import keyframe_rows
    from rosa.policy import load_policy
    from rosa.pretrain import GRIPPER, where_question
    from rosa.sim import make_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "checkpoints", nargs="+", help="pretrained VLMs (rosa pretrain .../final) or fine-tuned runs"
    )
    ap.add_argument("--test", required=True, help="a held-out demo set of one task (rosa collect demos)")
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args(argv)

    ds = load_dataset(args.test)
    rows, index = keyframe_rows(ds)
    cols = ds.select_columns(["task", "episode", "target"])[:]  # read once, without the images
    tasks = sorted({cols["task"][int(i)] for i in rows})
    if len(tasks) != 1:
        raise SystemExit(f"--test {args.test}: expected the demos of one task (one camera), got {tasks}")
    episode = np.asarray(cols["episode"])[rows]
    targets = np.asarray(cols["target"], dtype=np.float64)[rows]
    env = make_env(tasks[0], image_size=int(np.asarray(ds[int(rows[0])]["image"]).shape[0]))
    env.reset(seed=0)  # the camera is fixed: any layout projects the same
    size = env.image_size
    todo = [i for i in range(len(rows)) if index[i] > 0]
    prev = [int(np.flatnonzero((episode == episode[i]) & (index == index[i] - 1))[0]) for i in todo]
    truth = env.project(targets[prev, :3])
    env.close()
    images = [np.asarray(ds[int(rows[i])]["image"].convert("RGB")) for i in todo]
    k_of = index[todo]
    print(
        f"{args.test}: {len(todo)} keyframe observations of {tasks[0]}, the gripper's answer error in px "
        f"(of {size}), mean / median (vertical bias)"
    )
    ks = sorted(set(k_of.tolist()))
    print(f"{'checkpoint':<48} " + " ".join(f"{'kf ' + str(k):>22}" for k in ks))
    for ck in args.checkpoints:
        pol = load_policy(ck)
        q = [where_question(GRIPPER)] * len(images)
        bins = np.concatenate(
            [
                pol.predict_bins(images[i : i + args.batch], q[i : i + args.batch])
                for i in range(0, len(images), args.batch)
            ]
        )
        pred = (bins[:, :2] + 0.5) / 256 * size  # the first two answer tokens are <act_u><act_v>
        err = np.linalg.norm(pred - truth, axis=1)
        cells = []
        for k in ks:
            m = k_of == k
            cells.append(
                f"{err[m].mean():5.2f} / {np.median(err[m]):4.2f} ({np.mean(pred[m, 1] - truth[m, 1]):+4.1f})"
            )
        print(f"{ck[-48:]:<48} " + " ".join(f"{c:>22}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
