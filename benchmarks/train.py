"""Training throughput: our trainer (accelerate loop, rosa.train) vs a bare PyTorch loop, same model and batches.

    .venv/bin/python benchmarks/train.py [--data DIR] [--preset xs] [--steps 60] [--batch-size 16] [--threads 1]
                                         [--freeze-vision]

Both loops build the same model from the same seed, collate the same samples through the same processor and do
forward, backward, clip (1.0), AdamW and a cosine schedule. Throughput is the median samples/s over windows of
``--window`` steps, the first window (warm-up) excluded; the trainer's figures come from its metrics.jsonl.
Both wall-clock and per-CPU-second rates are printed: on a shared machine the CPU-time ratio is the fair one.
The bare loop runs before and after the trainer (mean of both) to average out drift on a shared machine.
Peak memory: the largest resident set size (CPU) or ``torch.cuda.max_memory_allocated`` (GPU) seen during each
phase, above the process's level before it. Without ``--data`` a synthetic dataset is written to a temp dir.
Goal: trainer / bare >= 0.9. With ``--freeze-vision`` both loops keep the tower fixed and the trainer reuses its
features (rosa.train.tower_cache) once it has seen an image, which the bare loop does not: the ratio then shows
the cache's gain (each image is computed once, in the first epoch; the windows of that epoch are counted too).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch


class PeakRSS:
    """Samples the resident set size (Linux /proc) in a thread; ``peak`` is the largest value seen (bytes)."""

    def __init__(self, period: float = 0.01) -> None:
        self.period, self.peak, self._stop = period, 0, threading.Event()

    @staticmethod
    def now() -> int:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        return 0

    def __enter__(self) -> PeakRSS:
        self.base = self.now()
        if torch.cuda.is_available():
            torch.cuda.reset_peak_memory_stats()
            self.cuda_base = torch.cuda.memory_allocated()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.now())
            time.sleep(self.period)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, self.now())

    def report(self) -> str:
        s = f"peak RSS +{(self.peak - self.base) / 2**20:.0f} MiB (total {self.peak / 2**20:.0f} MiB)"
        if torch.cuda.is_available():
            s += f", peak CUDA {(torch.cuda.max_memory_allocated() - self.cuda_base) / 2**20:.0f} MiB"
        return s


def synthetic_dataset(root: Path, n: int = 320, size: int = 96) -> Path:
    from rosa.core import Sample
    from rosa.data.store import write_dataset

    rng = np.random.default_rng(0)
    samples = []
    for i in range(n):
        t = np.concatenate([rng.uniform(0.3, 0.6, 3), rng.uniform(-0.5, 0.5, 3), [float(rng.integers(0, 2))]])
        samples.append(
            Sample(
                image=rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                instruction="put the banana in the bowl",
                target=t,
                kind="action",
                task="pick_place",
                episode=i // 5,
                step=i % 5,
            )
        )
    return write_dataset(samples, root / "synthetic")


def bare_loop(
    data_dir: str, preset: str, steps: int, batch_size: int, lr: float, window: int, freeze: bool
) -> list[float]:
    """The plainest loop on the same model, data order and collation as the trainer."""
    from transformers import get_cosine_schedule_with_warmup

    from rosa.model import build_model, get_preset
    from rosa.train.data import prepare_data

    data = prepare_data((data_dir,), (), 0.25, True, 0.0, seed=0)
    torch.manual_seed(0)
    mcfg = get_preset(preset).replace(freeze_vision=freeze)
    model, processor = build_model(mcfg, data.bounds, sorted(set(data.table.instructions)))
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    model.to(device).train()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr)
    sched = get_cosine_schedule_with_warmup(opt, math.ceil(0.03 * steps), steps)
    rates, t0, c0, seen, step, epoch = [], time.perf_counter(), time.process_time(), 0, 0, 0
    while step < steps:
        order = data.epoch_indices(epoch)
        for i in range(0, len(order), batch_size):
            if step >= steps:
                break
            idx = order[i : i + batch_size]
            batch = {k: v.to(device) for k, v in processor(data.table.rows(idx)).items()}
            loss = model(**batch).loss
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            opt.zero_grad(set_to_none=True)
            loss.item()  # the trainer syncs the loss once per window; a bare loop usually logs it every step
            seen += len(idx)
            step += 1
            if step % window == 0:
                rates.append((seen / (time.perf_counter() - t0), seen / (time.process_time() - c0)))
                t0, c0, seen = time.perf_counter(), time.process_time(), 0
        epoch += 1
    return rates


def trainer_loop(
    data_dir: str, preset: str, steps: int, batch_size: int, lr: float, window: int, freeze: bool
) -> list[float]:
    from rosa.train import TrainConfig, train

    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(
            data=(data_dir,),
            out=str(Path(tmp) / "run"),
            preset=preset,
            max_steps=steps,
            batch_size=batch_size,
            lr=lr,
            val_fraction=0.0,
            log_every_steps=window,
            save_every_steps=10**9,
            save_epoch_checkpoints=False,
            progress=False,
            extra={"freeze_vision": True} if freeze else {},
        )
        run = train(cfg)
        recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [(r["samples_per_s"], r["samples_per_cpu_s"]) for r in recs if "samples_per_s" in r]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="a rosa dataset dir (default: a synthetic one)")
    ap.add_argument("--preset", default="xs")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the machine is shared)")
    ap.add_argument("--freeze-vision", action="store_true", help="both loops keep the vision tower fixed")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or str(synthetic_dataset(Path(tmp)))
        common = (data, args.preset, args.steps, args.batch_size, 1e-3, args.window, args.freeze_vision)
        results = {}
        for name, fn in (("bare", bare_loop), ("trainer", trainer_loop), ("bare_again", bare_loop)):
            with PeakRSS() as mem:
                rates = fn(*common)
            steady = rates[1:] if len(rates) > 1 else rates
            wall = statistics.median(r[0] for r in steady)
            cpu = statistics.median(r[1] for r in steady)
            results[name] = (wall, cpu)
            print(
                f"{name:>10}: {wall:7.1f} samples/s wall, {cpu:7.1f} samples/CPU-s (medians of {len(steady)} "
                f"windows of {args.window} steps); {mem.report()}",
                flush=True,
            )
    dev = "cuda" if torch.cuda.is_available() else f"cpu, {args.threads} thread(s)"
    for i, unit in enumerate(("wall-clock", "CPU-time")):
        bare = (results["bare"][i] + results["bare_again"][i]) / 2
        print(
            f"device {dev}, preset {args.preset}, batch {args.batch_size}"
            f"{', tower frozen' if args.freeze_vision else ''}: trainer / bare ({unit}) = "
            f"{results['trainer'][i] / bare:.3f} (goal >= 0.9)"
        )


if __name__ == "__main__":
    sys.exit(main())
