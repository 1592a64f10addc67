"""Robot-state collection throughput: samples/s on one core vs the bare render rate, and worker scaling.

    .venv/bin/python benchmarks/collect.py [--task pick_place] [--samples 40] [--scenes 8] [--per-scene 10]

1. bare render: ``env.render()`` of the task scene at the image size, repeated (the floor of any collection
   that renders one image per sample); goal: collection >= 50% of this rate.
2. one core (CPU affinity pinned to one CPU; after step 3, which must run before this process renders): ``state_unit_work`` on a warm env -- safety checks, the real
   move, settling, push check, render -- in samples/s.
3. scaling: a whole ``collect_states`` (process start-up, env builds and writing included) with 1 and with
   N workers; goal: >= 1.7x on 2 cores.

Prints figures only; the numbers depend on the machine and its load (say so when quoting them).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pick_place")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--renders", type=int, default=60)
    ap.add_argument("--samples", type=int, default=40, help="samples for the one-core figure")
    ap.add_argument("--scenes", type=int, default=8, help="scenes for the scaling figure")
    ap.add_argument("--per-scene", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    import rosa  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    from rosa.data.states import SceneUnit, StateCollectionConfig, collect_states, scene_env, state_unit_work

    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} (shared machine)")
    # Scaling first: this process must not hold GL contexts yet, so that workers can be forked.
    tmp = Path(tempfile.mkdtemp(prefix="rosa-bench-"))
    times = {}
    try:
        for n in (args.workers, 1):  # the in-process 1-worker run renders, so it goes last
            out = tmp / f"w{n}"
            c = StateCollectionConfig(
                tasks=(args.task,),
                num_scenes=args.scenes,
                samples_per_scene=args.per_scene,
                image_size=args.image_size,
                out=str(out),
                workers=n,
            )
            t = time.perf_counter()
            collect_states(c, progress=False)
            times[n] = time.perf_counter() - t
            total = args.scenes * args.per_scene
            print(
                f"collect_states, {n} worker(s): {total} samples in {times[n]:.1f} s = {total / times[n]:.1f} samples/s"
            )
        print(
            f"scaling with {args.workers} workers: {times[1] / times[args.workers]:.2f}x (goal >= 1.7x on 2 cores)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    all_cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(all_cpus)})

    env = scene_env(args.task, args.image_size, "train")
    env.reset(seed=0)
    env.render()
    t = time.perf_counter()
    for _ in range(args.renders):
        env.render()
    render_rate = args.renders / (time.perf_counter() - t)
    print(f"bare render ({args.task}, {args.image_size}px, 1 core): {render_rate:.1f} images/s")

    cfg = StateCollectionConfig(
        tasks=(args.task,), samples_per_scene=args.samples, image_size=args.image_size, out="-"
    )
    state_unit_work(dataclasses.replace(cfg, samples_per_scene=2), SceneUnit(0, args.task, 1))  # warm-up
    t = time.perf_counter()
    samples, info = state_unit_work(cfg, SceneUnit(0, args.task, 2))
    dt = time.perf_counter() - t
    rate = len(samples) / dt
    print(
        f"state collection (1 core, warm env): {rate:.1f} samples/s = {100 * rate / render_rate:.0f}% of the bare "
        f"render rate (goal >= 50%); {info['stats']}"
    )


if __name__ == "__main__":
    main()
