"""Simulator figures (run by hand; prints, asserts nothing).

    .venv/bin/python benchmarks/sim.py --seeds 50

* expert success rate per benchmark task over --seeds seeds (train split, variation from the seed),
  plus the held-out variants of tasks that have them;
* front-camera FPS at 96/128/224/336 px: ``env.render()`` vs a bare ``mujoco.Renderer`` on the same
  model and data, and their ratio;
* seconds of CPU per keyframe move (mean over the expert episodes).
"""

from __future__ import annotations

import argparse
import time

import rosa  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from rosa.sim import list_tasks, list_variants, make_env


def expert_rates(seeds: int, tasks: list[str]) -> tuple[dict[str, float], float]:
    from tqdm import tqdm

    rates: dict[str, float] = {}
    move_time, moves = 0.0, 0
    variants = list_variants()
    runs = [(t, None) for t in tasks] + [(t, v) for t in tasks for v in variants.get(t, [])]
    for task, variant in runs:
        env = make_env(task, split="unseen" if variant else "train", variant=variant)
        ok = 0
        for seed in tqdm(range(seeds), desc=f"{task}{'/' + variant if variant else ''}", leave=False):
            env.reset(seed=seed)
            ex = env.expert()
            info = {"success": False}
            while True:
                a = ex.next_action(env)
                if a is None:
                    break
                t0 = time.perf_counter()
                _, _, term, trunc, info = env.step(a)
                move_time += time.perf_counter() - t0
                moves += 1
                if term or trunc:
                    break
            ok += bool(info["success"])
        env.close()
        rates[f"{task}{' [' + variant + ']' if variant else ''}"] = ok / seeds
    return rates, move_time / max(moves, 1)


def render_fps(frames: int) -> list[tuple[int, float, float]]:
    import mujoco

    out = []
    for size in (96, 128, 224, 336):
        env = make_env("pick_place", image_size=size)
        env.reset(seed=0)
        bare = mujoco.Renderer(env.sim.model, height=size, width=size)
        for _ in range(5):  # warm up both
            env.render()
            bare.update_scene(env.sim.data, camera="front")
            bare.render()
        best_env, best_bare = 0.0, 0.0
        for _ in range(3):  # interleaved repeats: the machine is shared, keep the best of each
            t0 = time.perf_counter()
            for _ in range(frames):
                env.render()
            best_env = max(best_env, frames / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for _ in range(frames):
                bare.update_scene(env.sim.data, camera="front")
                bare.render()
            best_bare = max(best_bare, frames / (time.perf_counter() - t0))
        bare.close()
        env.close()
        out.append((size, best_env, best_bare))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--tasks", nargs="*", default=None, help="default: every benchmark task")
    ap.add_argument("--frames", type=int, default=100, help="frames per FPS measurement")
    ap.add_argument("--skip-experts", action="store_true")
    args = ap.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    print("front camera FPS (env.render vs bare mujoco.Renderer, same model):")
    for size, fe, fb in render_fps(args.frames):
        print(f"  {size:3d}px  env {fe:7.1f}  bare {fb:7.1f}  ratio {fe / fb:.2f}")
    if args.skip_experts:
        return
    tasks = args.tasks or list(list_tasks("tabletop"))
    rates, per_move = expert_rates(args.seeds, tasks)
    print(f"expert success over {args.seeds} seeds:")
    for name, r in rates.items():
        print(f"  {name:40s} {100 * r:5.1f}%")
    print(f"seconds per keyframe move (incl. observation render at 128 px): {per_move:.3f}")


if __name__ == "__main__":
    main()
