"""Why a policy fails pick_place in closed loop: a per-step log of its evaluation episodes, summarised per item.

``rosa eval`` records success and the failure reason; this replays the first ``--episodes`` pick_place
evaluation episodes (repeat 0, the same seeds as ``rosa eval`` and ``rosa demo``) with the policy and logs every
step: the predicted position, yaw and gripper, the item's position and whether the fingers hold it. Per item it
prints the success count, how many episodes ever held the item, the first grasp attempt's (first move below 7 cm)
xy distance from the item and its yaw error against the expert's grasp keyframe, taken from the reset scene by the
*installed* expert (modulo a half turn, as a parallel gripper grasps). A minute or two on 2 cores::

    .venv/bin/rosa demo --out outputs/demo      # the policy: outputs/demo/work/runs/baseline-<hash>
    .venv/bin/python benchmarks/diagnostics/grasp_log.py outputs/demo/work/runs/baseline-<hash> \\
        --json outputs/diag/grasp_log.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rosa.core import grasp_yaw_error_deg

LOW = 0.07  # a move whose TCP target lies below this height (m) is a grasp attempt


def log_episode(policy, index: int, max_steps: int, image_size: int) -> dict:
    from rosa.core import eval_seed
    from rosa.sim import make_env

    env = make_env("pick_place", image_size=image_size, max_steps=max_steps)
    try:
        obs, _ = env.reset(seed=eval_seed("pick_place", 0, index))
        task, sim = env.task, env.sim
        item = task.item.name
        expert = task.expert(sim)
        grasp = [np.asarray(next(expert), dtype=np.float64) for _ in range(2)][
            1
        ]  # keyframe 1: down and close
        rec = {
            "index": index,
            "instruction": obs["instruction"],
            "item": item,
            "success": False,
            "item_start": sim.body_pos(item).tolist(),
            "expert_grasp": grasp.tolist(),
            "steps": [],
        }
        for _ in range(max_steps):
            action = np.asarray(policy.predict(obs["image"], obs["instruction"]), dtype=np.float64)
            obs, _, terminated, truncated, info = env.step(action)
            rec["steps"].append(
                {
                    "action": action.tolist(),
                    "item": sim.body_pos(item).tolist(),
                    "held": bool(sim.grasped(item)),
                    "invalid": info.get("invalid"),
                }
            )
            if info.get("success"):
                rec["success"] = True
            if info.get("success") or info.get("invalid") or terminated or truncated:
                break
        return rec
    finally:
        env.close()


def summarise(records: list[dict]) -> list[dict]:
    rows = []
    for item in sorted({r["item"] for r in records}):
        rs = [r for r in records if r["item"] == item]
        xy, yaw = [], []
        for r in rs:
            low = [s for s in r["steps"] if s["action"][2] < LOW]
            if low:
                a, g = low[0]["action"], r["expert_grasp"]
                xy.append(100 * float(np.hypot(a[0] - r["item_start"][0], a[1] - r["item_start"][1])))
                yaw.append(float(grasp_yaw_error_deg(a[5], g[5])))
        rows.append(
            {
                "item": item,
                "episodes": len(rs),
                "success": sum(r["success"] for r in rs),
                "ever_held": sum(any(s["held"] for s in r["steps"]) for r in rs),
                "grasp_attempts": len(xy),
                "grasp_xy_cm": float(np.mean(xy)) if xy else float("nan"),
                "grasp_yaw_deg": float(np.mean(yaw)) if yaw else float("nan"),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> None:
    import torch

    from rosa.evaluate import policy_image_size
    from rosa.policy import load_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="a checkpoint or run directory")
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--max-steps", type=int, default=25)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", help="write every step here")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    policy = load_policy(args.policy)
    size = policy_image_size(args.policy)
    records = [log_episode(policy, i, args.max_steps, size) for i in range(args.episodes)]
    rows = summarise(records)
    print(
        f"pick_place, {args.policy}: {sum(r['success'] for r in records)} / {len(records)} episodes succeeded"
    )
    print(
        f"{'item':<11} {'episodes':>8} {'success':>8} {'ever held':>10} {'attempts':>9} {'grasp xy (cm)':>14} "
        f"{'grasp yaw err (deg)':>20}"
    )
    for r in rows:
        print(
            f"{r['item']:<11} {r['episodes']:>8} {r['success']:>8} {r['ever_held']:>10} {r['grasp_attempts']:>9} "
            f"{r['grasp_xy_cm']:>14.1f} {r['grasp_yaw_deg']:>20.1f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": rows, "episodes": records}, indent=1))


if __name__ == "__main__":
    main()
