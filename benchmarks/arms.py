"""Two training runs at once (half the cores each) against one after another (all cores each): wall-clock ratio.

    .venv/bin/python benchmarks/arms.py [--data DIR] [--steps 60] [--init CKPT] [--train-vision]

What `rosa demo` does on CPU (rosa.experiments.harness.concurrent) against what it did before. Both sides train the same
two runs (the demo's objective: soft targets of 16 bins, noise of 8; seeds 0 and 1 so they are two different
runs), ``--steps`` optimizer steps each, no validation or checkpoints; the sequential pair runs before and after
the concurrent one (mean of both) to average out drift on a shared machine. Without ``--data`` a synthetic
dataset is written to a temp dir. Prints the samples/s of each side and concurrent / sequential throughput, by wall
time (process start and model load included, as in the demo) and by steady samples/s (the two at once summed,
against the mean of one).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def _one(data: str, out: str, steps: int, seed: int, threads: int, init: str | None, freeze: bool) -> None:
    import torch

    from rosa.train import TrainConfig, train

    torch.set_num_threads(threads)
    cfg = TrainConfig(
        data=(data,),
        out=out,
        preset="xs",
        init=init,
        max_steps=steps,
        batch_size=16,
        lr=3e-4,
        seed=seed,
        val_fraction=0.0,
        log_every_steps=10,
        save_every_steps=10**9,
        save_epoch_checkpoints=False,
        progress=False,
        bin_sigma=16.0,
        token_noise=8.0,
        extra={"freeze_vision": True} if freeze and init else {},
    )
    train(cfg)


def _run(jobs: list[tuple], at_once: bool) -> float:
    """Wall seconds for ``jobs`` (args of _one), all at once or one after another, each in its own process."""
    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    procs = []
    for j in jobs:
        procs.append(ctx.Process(target=_one, args=j))
        procs[-1].start()
        if not at_once:
            procs[-1].join()
    for p in procs:
        p.join()
        if p.exitcode:
            raise SystemExit(f"a training process failed (exit {p.exitcode})")
    return time.perf_counter() - t0


def _steady_rate(out: str) -> float:
    recs = [json.loads(x) for x in (Path(out) / "metrics.jsonl").read_text().splitlines()]
    rates = [r["samples_per_s"] for r in recs if "samples_per_s" in r][1:]
    return statistics.median(rates) if rates else float("nan")


def main(argv: list[str] | None = None) -> None:
    from rosa.experiments.harness.concurrent import available_cores

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="a rosa dataset dir (default: a synthetic one)")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument(
        "--init", help="a checkpoint to fine-tune (e.g. the bundled VLM's final/); default random init"
    )
    ap.add_argument(
        "--train-vision", action="store_true", help="with --init: train the tower too (default frozen)"
    )
    args = ap.parse_args(argv)
    cores = available_cores()
    half = max(1, cores // 2)
    with tempfile.TemporaryDirectory() as tmp:
        if args.data:
            data = args.data
        else:
            from train import synthetic_dataset  # benchmarks/train.py

            data = str(synthetic_dataset(Path(tmp)))
        freeze = not args.train_vision

        def jobs(tag: str, threads: int) -> list[tuple]:
            return [
                (data, os.path.join(tmp, f"{tag}{s}"), args.steps, s, threads, args.init, freeze)
                for s in (0, 1)
            ]

        seq1 = _run(jobs("seq_a", cores), at_once=False)
        conc = _run(jobs("conc", half), at_once=True)
        seq2 = _run(jobs("seq_b", cores), at_once=False)
        rates = {
            tag: [_steady_rate(os.path.join(tmp, f"{tag}{s}")) for s in (0, 1)]
            for tag in ("seq_a", "conc", "seq_b")
        }
    seq = (seq1 + seq2) / 2
    print(f"{cores} cores, 2 runs x {args.steps} steps of batch 16 (process start and model load included)")
    print(
        f"  one after another, {cores} thread(s) each: {seq1:.1f} s and {seq2:.1f} s; steady samples/s "
        f"{rates['seq_a'][0]:.1f}, {rates['seq_a'][1]:.1f} / {rates['seq_b'][0]:.1f}, {rates['seq_b'][1]:.1f}"
    )
    print(
        f"  at once, {half} thread(s) each: {conc:.1f} s; steady samples/s {rates['conc'][0]:.1f} + "
        f"{rates['conc'][1]:.1f}"
    )
    steady_seq = statistics.mean(rates["seq_a"] + rates["seq_b"])
    print(
        f"concurrent / sequential throughput: wall {seq / conc:.3f}, steady samples/s "
        f"{sum(rates['conc']) / steady_seq:.3f}"
    )


if __name__ == "__main__":
    main()
