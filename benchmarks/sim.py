"""Simulator figures (run by hand; prints, asserts nothing).

    .venv/bin/python benchmarks/sim.py --seeds 50

* expert success rate per benchmark task over --seeds seeds (train split, variation from the seed),
  plus the held-out variants of tasks that have them;
* front-camera FPS at 96/128/224/336 px: ``env.render()`` vs a bare ``mujoco.Renderer`` on the same
  model and data, and their ratio;
* seconds of CPU per keyframe move (mean over the expert episodes);
* Meta-World (when installed) control steps per second with a render after each: our wrapper
  (``MetaWorldEnv.control_step`` + ``render``) vs bare ``gym.make("Meta-World/MT1", ...)`` (``step`` +
  ``render``) at the same camera and size, and their ratio;
* Meta-World renders per second as it ships, with its one shadow-casting light's shadow off, and the tabletop's at
  the same size: what the shadow map costs on a software renderer.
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


def metaworld_fps(frames: int, task: str = "mw_reach", size: int = 96) -> tuple[float, float]:
    """Control steps per second, each followed by a render, of our wrapper and of bare Meta-World."""
    import gymnasium as gym
    import metaworld as _mw  # noqa: F401  (registers the Meta-World/ ids)
    import numpy as np

    from rosa.sim import metaworld

    metaworld.fix_mocap_welds()  # bare Meta-World needs it too beside our MuJoCo
    env = make_env(task, image_size=size)
    env.reset(seed=0)
    bare = gym.make(
        "Meta-World/MT1",
        env_name=metaworld.ml10_tasks()[task].env_name,
        render_mode="rgb_array",
        camera_name=metaworld.CAMERA,
        width=size,
        height=size,
    )
    bare.reset(seed=0)
    # The same small random moves for both, the gripper open (effort -1), as a keyframe move drives them.
    deltas = np.random.default_rng(0).uniform(-0.5, 0.5, (frames, 3))
    actions = np.concatenate([deltas, -np.ones((frames, 1))], axis=1).astype(np.float32)

    def ours() -> None:
        for d in deltas:
            env.control_step(d, open_=True)
            env.render()

    def theirs() -> None:
        for a in actions:
            bare.step(a)
            bare.render()

    best_ours, best_bare = 0.0, 0.0
    for _ in range(
        3
    ):  # interleaved repeats from the same start: the machine is shared, keep the best of each
        for run, reset in ((ours, lambda: env.reset(seed=0)), (theirs, lambda: bare.reset(seed=0))):
            reset()
            t0 = time.perf_counter()
            run()
            fps = frames / (time.perf_counter() - t0)
            if run is ours:
                best_ours = max(best_ours, fps)
            else:
                best_bare = max(best_bare, fps)
    env.close()
    bare.close()
    return best_ours, best_bare


def metaworld_render_costs(
    frames: int, task: str = "mw_reach", size: int = 96
) -> tuple[dict[str, float], int]:
    """Renders per second of one Meta-World frame (as shipped, without its shadow) and of a tabletop frame, with
    the Meta-World model's shadow map size."""
    import mujoco

    from rosa.sim import metaworld

    mw = make_env(task, image_size=size)
    mw.reset(seed=0)
    model, data = mw.unwrapped.sim.model, mw.unwrapped.sim.data
    shadowless = mujoco.Renderer(model, size, size)
    table = make_env("pick_place", image_size=size)
    table.reset(seed=0)

    def no_shadow() -> None:
        shadowless.update_scene(data, camera=metaworld.CAMERA)
        shadowless.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        shadowless.render()

    runs = {"as shipped": mw.render, "shadow off": no_shadow, "tabletop": table.render}
    best = dict.fromkeys(runs, 0.0)
    for _ in range(3):  # interleaved, best of each: the machine is shared
        for name, render in runs.items():
            render()
            t0 = time.perf_counter()
            for _ in range(frames):
                render()
            best[name] = max(best[name], frames / (time.perf_counter() - t0))
    shadowless.close()
    mw.close()
    table.close()
    return best, int(model.vis.quality.shadowsize)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--tasks", nargs="*", default=None, help="default: every benchmark task")
    ap.add_argument("--frames", type=int, default=100, help="frames per FPS measurement")
    ap.add_argument("--skip-experts", action="store_true")
    ap.add_argument("--skip-tabletop-render", action="store_true", help="skip the tabletop FPS rows")
    ap.add_argument("--mw-size", type=int, default=96, help="Meta-World image size (px) of its FPS row")
    args = ap.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    if not args.skip_tabletop_render:
        print("front camera FPS (env.render vs bare mujoco.Renderer, same model):")
        for size, fe, fb in render_fps(args.frames):
            print(f"  {size:3d}px  env {fe:7.1f}  bare {fb:7.1f}  ratio {fe / fb:.2f}")
    from rosa.sim import metaworld

    if metaworld.available():
        fo, fb = metaworld_fps(args.frames, size=args.mw_size)
        print(
            f"Meta-World step+render per second ({metaworld.CAMERA}, {args.mw_size}px; wrapper vs bare MT1):"
        )
        print(f"  mw_reach  wrapper {fo:7.1f}  bare {fb:7.1f}  ratio {fo / fb:.2f}")
        costs, shadowsize = metaworld_render_costs(args.frames, size=args.mw_size)
        print(f"renders per second at {args.mw_size}px (Meta-World's shadow map: shadowsize {shadowsize}):")
        for name, fps in costs.items():
            print(f"  {name:10s} {fps:7.1f}  ratio to as shipped {fps / costs['as shipped']:.2f}")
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
