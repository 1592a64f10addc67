"""Meta-World keyframe replay: do the keyframes Algorithm 1 cuts from the scripted experts still solve each task?

    .venv/bin/python benchmarks/metaworld_replay.py --episodes 40 --out results/metaworld/replay.md

Per ML10 task (training tasks, then the held-out ones) and episode seed: the scripted expert runs densely and is
recorded exactly as ``rosa collect demos`` records it (:func:`rosa.data.episodes.run_expert_episode`); its
keyframes go through the same pipeline (Algorithm 1, merge duplicates, settle and fold the gripper); the env is
reset to the same seed and the keyframe poses are executed as keyframe moves. Replay success is Meta-World's own
``info["success"]`` at any move; the rate is over the episodes whose expert succeeded. Prints a Markdown table
(and writes it with --out).
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
from pathlib import Path

import numpy as np

import rosa  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from rosa.atomic import atomic_write_text
from rosa.data.collection import derive_seed
from rosa.data.episodes import DemoCollectionConfig, cached_env, episode_keyframes, run_expert_episode
from rosa.data.keyframes import fold_gripper_keyframes, merge_duplicate_keyframes, settle_gripper_keyframes
from rosa.sim import metaworld

GOAL = 0.95
# What inspecting failed replays showed (printed under the table for the tasks left out).
NOTES = {
    "mw_sweep_into": (
        "its policy closes the fingers on the way down; a failed replay ends 2 cm beside the hole (the expert's own "
        "sweep bends where the straight keyframe move does not) or stops on the cube 1.5 cm above its keyframe"
    ),
    "mw_lever_pull": (
        "its policy searches around the lever for hundreds of control steps, so its demos have three times as many "
        "keyframes as the other tasks' (the table's mean), and the replays lose the lever on the way"
    ),
}


def replay_task(task: str, episodes: int, image_size: int) -> dict:
    spec = metaworld.ml10_tasks()[task]
    split = "unseen" if spec.held_out else "train"
    cfg = DemoCollectionConfig(tasks=(task,), image_size=image_size, split=split, out="-")
    expert_ok = replay_ok = 0
    n_keys: list[int] = []
    failures: list[int] = []
    for k in range(episodes):
        seed = derive_seed(0, task, k, 0)
        ep, _ = run_expert_episode(cfg, task, k, seed)
        if not ep.success:
            continue
        expert_ok += 1
        keys = episode_keyframes(ep)
        keys = fold_gripper_keyframes(
            ep.poses, settle_gripper_keyframes(ep.poses, merge_duplicate_keyframes(ep.poses, keys))
        )
        n_keys.append(len(keys))
        env = cached_env(task, image_size, split, False)
        env.reset(seed=seed)
        success = False
        for key in keys[1:]:
            _, _, terminated, truncated, info = env.step(ep.poses[key])
            success = success or info["success"]
            if terminated:
                break
        replay_ok += success
        if not success:
            failures.append(seed)
    return {
        "task": task,
        "split": split,
        "episodes": episodes,
        "expert": expert_ok,
        "replay": replay_ok,
        "keyframes": float(np.mean(n_keys)) if n_keys else 0.0,
        "failed_seeds": failures[:5],
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| task | split | expert success | keyframe replay success | mean keyframes | used |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        rate = r["replay"] / r["expert"] if r["expert"] else 0.0
        # One decimal in the reason: 18/19 is 94.7 %, which a rounded "95 % < 95 %" would hide.
        used = "yes" if rate >= GOAL else f"no: replay {100 * rate:.1f} % < {100 * GOAL:.0f} %"
        lines.append(
            f"| {r['task']} | {r['split']} | {r['expert']}/{r['episodes']} | {r['replay']}/{r['expert']} "
            f"({100 * rate:.0f} %) | {r['keyframes']:.1f} | {used} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--image-size", type=int, default=96)
    ap.add_argument("--tasks", nargs="*", help="default: every ML10 task, the excluded ones too")
    ap.add_argument("--out", type=Path, help="also write the report here (Markdown)")
    args = ap.parse_args()
    tasks = args.tasks or list(metaworld.ml10_tasks())
    rows = []
    for task in tasks:
        rows.append(replay_task(task, args.episodes, args.image_size))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    cmd = "benchmarks/metaworld_replay.py " + " ".join(
        [f"--episodes {args.episodes}", f"--image-size {args.image_size}"]
        + ([f"--tasks {' '.join(args.tasks)}"] if args.tasks else [])
    )
    report = (
        "# Meta-World: keyframe replay of the scripted experts\n\n"
        f"`{cmd}` on {datetime.date.today().isoformat()}, commit {commit}.\n\n"
        "Expert: Meta-World's scripted policy as `rosa collect demos` records it (at rest where it turns, the task's "
        'closing effort, until 10 steps past Meta-World\'s first `info["success"]`, at most 500 control steps). '
        "Replay: the same seed, the expert's Algorithm 1 keyframes (merged, gripper settled and folded, as "
        '`rosa collect demos` cuts them) executed as keyframe moves; success is Meta-World\'s `info["success"]`. '
        f"A task is used when its replay succeeds in at least {100 * GOAL:.0f} % of the expert's successes.\n\n"
        + table(rows)
        + "\n"
    )
    left_out = [r["task"] for r in rows if not r["expert"] or r["replay"] / r["expert"] < GOAL]
    if left_out:
        report += "\nLeft out of `rosa tasks` (`rosa.sim.metaworld.EXCLUDED`):\n\n" + "".join(
            f"* {t}: {NOTES.get(t, 'not analysed further')}.\n" for t in left_out
        )
    print(report)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, report)


if __name__ == "__main__":
    main()
