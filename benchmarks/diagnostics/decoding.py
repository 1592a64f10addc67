"""How a trained VLA's answer depends on its own pose tokens: held-out gripper accuracy given its greedy pose
tokens, the true ones, or the true ones moved, and position error by argmax or by expectation read-out.

    .venv/bin/rosa demo --out outputs/demo      # the policy: outputs/demo/work/runs/baseline-<hash>
    .venv/bin/rosa collect demos --tasks pick_place,slide_block,open_drawer --episodes-per-task 20 --seed 5000 \\
        --out outputs/diag/heldout3 --image-size 96
    .venv/bin/python benchmarks/diagnostics/decoding.py --policy outputs/demo/work/runs/baseline-<hash> \\
        --test outputs/diag/heldout3

The 7 answer tokens are decoded in order (x, y, z, roll, pitch, yaw, gripper). If the gripper is right when
fed the true pose bins but wrong when they are moved a little, the model reads the gripper off the exact pose
tokens (the phase is in them) rather than off the image, and any drift in its own pose tokens breaks it. The
expectation rows read each position dimension as the mean bin of the model's distribution within a window around
its argmax (the greedy path is kept); they show whether the spread of the distribution holds precision that the
argmax throws away.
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
    ap.add_argument("--policy", required=True, help="a VLA run or checkpoint directory")
    ap.add_argument("--test", required=True, help="held-out demos (rosa collect demos)")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0, help="for the moved tokens")
    args = ap.parse_args(argv)

    policy = VLAPolicy.from_pretrained(args.policy)
    t = load_table((args.test,))
    keep = ~t.is_state
    images = t.images[torch.as_tensor(keep)].numpy()
    instructions = [s for s, k in zip(t.instructions, keep, strict=True) if k]
    targets = t.targets[keep]
    tasks = np.asarray(load_dataset(args.test).remove_columns(["image"])["task"])[keep]
    tok = policy.processor.action_tokenizer
    true_bins = tok.encode(targets)
    n, nb = len(instructions), policy.processor.bins

    def run(fed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        out_b, out_p = [], []
        for i in range(0, n, args.batch):
            sl = slice(i, i + args.batch)
            b, p = policy.answer_distribution(
                list(images[sl]), instructions[sl], None if fed is None else fed[sl]
            )
            out_b.append(b)
            out_p.append(p)
        return np.concatenate(out_b), np.concatenate(out_p)

    def gripper_acc(bins: np.ndarray) -> float:  # the tokenizer's own open/closed rule
        return float((tok.decode(bins)[:, 6] == targets[:, 6]).mean())

    rng = np.random.default_rng(args.seed)
    greedy, probs = run(None)
    print(
        f"{n} held-out keyframes ({', '.join(f'{k} {int((tasks == k).sum())}' for k in np.unique(tasks))}); "
        f"policy {args.policy}"
    )
    print("\ngripper accuracy, by the 6 pose tokens fed before it")
    print(f"  {'its own greedy tokens':40s} {gripper_acc(greedy):.3f}")
    rows = [
        ("the true bins", 0),
        ("the true bins, each moved by U[-8, 8]", 8),
        ("the true bins, each moved by U[-32, 32]", 32),
    ]
    for name, k in rows:
        fed = true_bins.copy()
        if k:
            fed[:, :6] = np.clip(fed[:, :6] + rng.integers(-k, k + 1, fed[:, :6].shape), 0, nb - 1)
        print(f"  {name:40s} {gripper_acc(run(fed)[0]):.3f}")

    lo, hi = tok.bounds.low_array[:3], tok.bounds.high_array[:3]

    def err(bins_f: np.ndarray) -> np.ndarray:  # fractional bins, which ActionTokenizer.decode refuses
        xyz = lo + bins_f[:, :3] / (nb - 1) * (hi - lo)
        return np.linalg.norm(xyz - targets[:, :3], axis=1) * 100

    grid = np.arange(nb)
    argmax_xyz = tok.decode(greedy)[:, :3]  # what the policy outputs
    reads = {"argmax": np.linalg.norm(argmax_xyz - targets[:, :3], axis=1) * 100}
    for w in (8, 32, nb):
        win = np.abs(grid[None, None, :] - greedy[:, :3, None]) <= w
        p = probs[:, :3] * win
        reads[f"expectation within {w} bins" if w < nb else "expectation, all bins"] = err(
            (p * grid).sum(-1) / p.sum(-1)
        )
    print("\nposition error (cm), mean / median" + "".join(f" | {k}" for k in np.unique(tasks)))
    for name, e in reads.items():
        per = "".join(
            f" | {e[tasks == k].mean():5.2f} / {np.median(e[tasks == k]):5.2f}" for k in np.unique(tasks)
        )
        print(f"  {name:28s} {e.mean():5.2f} / {np.median(e):5.2f}{per}")


if __name__ == "__main__":
    main()
