"""How precise must a policy be? The scripted expert with Gaussian noise on every keyframe's position, per task.

    .venv/bin/python benchmarks/diagnostics/tolerance.py [--tasks pick_place,slide_block,open_drawer] \\
        [--sigmas 0,1,2,3,4] [--episodes 25] [--workers 2] [--xy-only]

Each episode runs the task's expert, which re-plans from the simulator's state after each move, as when it
collects demos, and adds N(0, sigma^2) (cm) per axis to the x, y and z of each keyframe it sends (x and y only
with ``--xy-only``), under ``rosa eval``'s protocol: its evaluation seeds (repeat 0), at most 25 keyframe
steps, an invalid move ends the episode. Orientation and gripper are left exact. The table gives the success
rate per task and sigma, and the mean 3-D length of the added offsets, which is the unit of the validation
"action pos err" that ``rosa train`` and ``rosa demo`` report. A policy whose keyframes are off by that much on
average is not expected to beat that row: its errors are not independent draws, so it can do worse.
"""

from __future__ import annotations

import argparse
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import rosa  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from rosa.core import eval_seed
from rosa.evaluate import EpisodeSpec, EvalConfig, run_episode


class NoisyExpert:
    """The task's expert; each keyframe's position moved by Gaussian noise drawn per episode seed."""

    def __init__(self, sigma_m: float, xy_only: bool) -> None:
        self.sigma, self.axes = sigma_m, 2 if xy_only else 3
        self.offsets: list[float] = []

    def reset(self, env, seed: int) -> None:
        self.expert = env.expert()
        self.rng = np.random.default_rng([seed, round(self.sigma * 1e4)])

    def act(self, env, obs: dict) -> np.ndarray | None:
        a = self.expert.next_action(env)
        if a is None:
            return None
        a = np.array(a, dtype=np.float64)
        d = self.rng.normal(0.0, self.sigma, self.axes)
        a[: self.axes] += d
        self.offsets.append(float(np.linalg.norm(d)))
        return a.astype(np.float32)


def _run(job: tuple[str, int, float, bool, str]) -> tuple[str, float, bool, list[float]]:
    task, index, sigma_cm, xy_only, out = job
    cfg = EvalConfig(policy="oracle", tasks=(task,), out=out, repeats=1, videos=0)
    agent = NoisyExpert(sigma_cm / 100.0, xy_only)
    spec = EpisodeSpec(task, 0, index, eval_seed(task, 0, index), None, record_video=False)
    res = run_episode(spec, cfg, agent, image_size=96, out_dir=Path(out))
    return task, sigma_cm, res.success, agent.offsets


def main(argv: list[str] | None = None) -> None:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="pick_place,slide_block,open_drawer")
    ap.add_argument("--sigmas", default="0,1,2,3,4", help="per-axis noise std in cm, comma-separated")
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--xy-only", action="store_true", help="noise on x and y only (z exact)")
    args = ap.parse_args(argv)
    tasks = [t for t in args.tasks.split(",") if t]
    sigmas = [float(s) for s in args.sigmas.split(",") if s]
    with tempfile.TemporaryDirectory() as out:
        jobs = [(t, i, s, args.xy_only, out) for t in tasks for s in sigmas for i in range(args.episodes)]
        wins: dict[tuple[str, float], int] = {}
        offsets: dict[float, list[float]] = {s: [] for s in sigmas}
        with ProcessPoolExecutor(args.workers) as pool:
            for task, s, ok, offs in tqdm(
                pool.map(_run, jobs, chunksize=4), total=len(jobs), desc="episodes"
            ):
                wins[(task, s)] = wins.get((task, s), 0) + int(ok)
                offsets[s].extend(offs)
    axes = "x, y" if args.xy_only else "x, y, z"
    print(
        f"\nexpert success (%) with N(0, sigma^2) on {axes} of every keyframe, {args.episodes} episodes per cell"
    )
    print("| sigma per axis (cm) | mean offset (cm) | " + " | ".join(tasks) + " | average |")
    print("|---|---|" + "---|" * (len(tasks) + 1))
    for s in sigmas:
        rates = [100.0 * wins.get((t, s), 0) / args.episodes for t in tasks]
        mean_off = 100.0 * float(np.mean(offsets[s])) if offsets[s] else 0.0
        cells = " | ".join(f"{r:.0f}" for r in rates)
        print(f"| {s:g} | {mean_off:.1f} | {cells} | {np.mean(rates):.1f} |")


if __name__ == "__main__":
    main()
