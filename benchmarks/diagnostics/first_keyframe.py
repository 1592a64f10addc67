"""Per task, held-out position error of the first keyframe and of all keyframes, beside the predict-the-mean prior.

    .venv/bin/rosa demo --out outputs/demo      # the demos and runs: outputs/demo/work/{data,runs}
    .venv/bin/rosa collect demos --tasks pick_place,slide_block,open_drawer --episodes-per-task 20 --seed 5000 \\
        --out outputs/diag/heldout3 --image-size 96
    .venv/bin/python benchmarks/diagnostics/first_keyframe.py --train outputs/demo/work/data/demos-<hash> \\
        --test outputs/diag/heldout3 --policy outputs/demo/work/runs/baseline-<hash> [--policy ...]

The first keyframe of an episode is predicted from the untouched scene, so it tests whether the VLA localises
what the task is about (slide_block: the block and the named target; pick_place: the fruit). A policy whose
first-keyframe error is no lower than the prior's does not see those objects at all. The prior is the project's
(``rosa.experiments.harness.offline.keyframe_prior``): the training mean target at the same task and keyframe index.
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv: list[str] | None = None) -> None:
    from rosa.experiments.harness.offline import keyframe_prior, policy_predictions

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True, help="the demos the policies were trained on (for the prior)")
    ap.add_argument("--test", required=True, help="held-out demos (rosa collect demos)")
    ap.add_argument("--policy", action="append", required=True, help="a VLA run or checkpoint (repeatable)")
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args(argv)

    tasks, index, y, prior = keyframe_prior(args.train, args.test)
    task, first = np.asarray(tasks), index == 0
    names = list(np.unique(task))

    def cells(err: np.ndarray) -> list[str]:
        return [f"{err[(task == k) & first].mean():6.2f} / {err[task == k].mean():6.2f}" for k in names]

    print(
        f"{len(task)} held-out keyframes, {int(first.sum())} of them first keyframes; "
        "cells: first keyframe / all keyframes, mean position error (cm)"
    )
    print(f"{'':48s}" + "".join(f" | {k:>17s}" for k in names) + " | all, mean / median")
    rows = [("prior (training mean per keyframe)", np.linalg.norm(prior - y[:, :3], axis=1) * 100)]
    for path in args.policy:
        pred, y_pol = policy_predictions(path, args.test, args.batch)
        assert np.array_equal(y_pol, y), "the held-out samples came back in another order"
        rows.append((path, np.linalg.norm(pred[:, :3] - y[:, :3], axis=1) * 100))
    for name, err in rows:
        print(
            f"{name[-48:]:48s}"
            + "".join(f" | {c:>17s}" for c in cells(err))
            + f" | {err.mean():5.2f} / {np.median(err):5.2f}"
        )


if __name__ == "__main__":
    main()
