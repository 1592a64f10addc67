"""Per task, held-out position error of the first keyframe and of all keyframes, beside the predict-the-mean prior.

    .venv/bin/python benchmarks/first_keyframe.py --train OUT/work/data/demos-<hash> --test B/heldout3 \\
        --policy OUT/work/runs/baseline-<hash> [--policy ...]

The first keyframe of an episode is predicted from the untouched scene, so it tests whether the VLA localises
what the task is about (slide_block: the block and the named target; pick_place: the fruit). A policy whose
first-keyframe error is no lower than the prior's (the training mean of that task's first keyframes) does not
see those objects at all.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main(argv: list[str] | None = None) -> None:
    from rosa.data.store import load_dataset
    from rosa.policy import VLAPolicy
    from rosa.train.data import load_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True, help="the demos the policies were trained on (for the prior)")
    ap.add_argument("--test", required=True, help="held-out demos (rosa collect demos)")
    ap.add_argument("--policy", action="append", required=True, help="a VLA run or checkpoint (repeatable)")
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args(argv)

    tr = load_dataset(args.train).remove_columns(["image"])
    tr_action = np.asarray(tr["kind"]) == "action"
    tr_xyz = np.asarray(tr["target"], dtype=np.float64)[tr_action, :3]
    tr_task, tr_first = np.asarray(tr["task"])[tr_action], (np.asarray(tr["step"]) == 0)[tr_action]
    meta = load_dataset(args.test).remove_columns(["image"])
    t = load_table((args.test,))
    keep = ~t.is_state
    images = t.images[torch.as_tensor(keep)].numpy()
    instructions = [s for s, k in zip(t.instructions, keep, strict=True) if k]
    xyz = t.targets[keep, :3]
    task, first = np.asarray(meta["task"])[keep], (np.asarray(meta["step"]) == 0)[keep]
    names = list(np.unique(task))

    def cells(err: np.ndarray) -> list[str]:
        return [f"{err[(task == k) & first].mean():6.2f} / {err[task == k].mean():6.2f}" for k in names]

    print(f"{len(instructions)} held-out keyframes, {int(first.sum())} of them first keyframes; "
          "cells: first keyframe / all keyframes, mean position error (cm)")
    print(f"{'':48s}" + "".join(f" | {k:>17s}" for k in names) + " | all, mean / median")
    prior = np.zeros_like(xyz)
    for k in names:  # each task's first keyframes from its own training mean; the rest from the task's mean
        prior[task == k] = tr_xyz[tr_task == k].mean(0)
        prior[(task == k) & first] = tr_xyz[(tr_task == k) & tr_first].mean(0)
    rows = [("prior (training mean)", np.linalg.norm(prior - xyz, axis=1) * 100)]
    for path in args.policy:
        policy = VLAPolicy.from_pretrained(path)
        pred = np.concatenate([
            policy.predict(list(images[i:i + args.batch]), instructions[i:i + args.batch])
            for i in range(0, len(instructions), args.batch)
        ])
        rows.append((path, np.linalg.norm(pred[:, :3] - xyz, axis=1) * 100))
    for name, err in rows:
        print(f"{name[-48:]:48s}" + "".join(f" | {c:>17s}" for c in cells(err))
              + f" | {err.mean():5.2f} / {np.median(err):5.2f}")


if __name__ == "__main__":
    main()
