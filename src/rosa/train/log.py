"""What a run reports as it goes: ``RUN/metrics.jsonl`` (and the trackers), the loss and throughput since the last
log line, the progress bar and the console lines."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator
from tqdm.auto import tqdm

from rosa.atomic import names_disk_full
from rosa.progress import progress_bar
from rosa.train.config import TrainConfig


class MetricsLog:
    """RUN/metrics.jsonl, append-only. On resume it is cut back to the length it had at the saved state.

    With ``trackers`` (the Accelerator, whose trackers are started) every record with a step is also logged
    there: training records as ``train/<name>``, validation as ``val/<kind>/<name>``."""

    def __init__(self, path: Path, main: bool, offset: int, trackers: Any = None) -> None:
        self.path, self.main = path, main
        self.f = None
        self.trackers = trackers
        if not main:
            return
        with names_disk_full(path):
            if path.exists():
                with open(path, "r+b") as f:
                    f.truncate(offset)
            # Unbuffered: a write that fails on a full disk leaves no buffered tail to fail again at exit.
            self.f = open(path, "ab", buffering=0)  # noqa: SIM115 (kept open for the whole run)

    def write(self, rec: dict[str, Any]) -> None:
        if self.f is None:
            return
        line = memoryview((json.dumps(rec) + "\n").encode())
        with names_disk_full(self.path):  # a line torn by a full disk is cut off on resume (``offset``)
            while line:
                line = line[self.f.write(line) :]
        if self.trackers is not None and "step" in rec:
            group = "val" if rec.get("event") == "val" else "train"
            values = {
                f"{group}/{k}": v
                for k, v in rec.items()
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "step"
            }
            self.trackers.log(values, step=int(rec["step"]))

    def offset(self) -> int:
        return self.f.tell() if self.f is not None else 0

    def close(self) -> None:
        if self.f is not None:
            self.f.close()


class LossWindow:
    """Loss and throughput over the steps since the last log line."""

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        self.samples = 0
        self.loss = None
        self.grad = None
        self.steps = 0

    def add(self, loss: torch.Tensor, grad_norm: Any) -> None:
        self.loss = loss if self.loss is None else self.loss + loss
        if grad_norm is not None:
            g = torch.as_tensor(grad_norm, dtype=torch.float32).detach()
            self.grad = g if self.grad is None else torch.maximum(self.grad, g)
        self.steps += 1

    def flush(self, acc: Accelerator, step: int, epoch: float, lr: float) -> dict[str, Any]:
        loss = acc.reduce(self.loss / self.steps, reduction="mean").item()
        dt = max(time.perf_counter() - self.t0, 1e-9)
        cpu = max(time.process_time() - self.c0, 1e-9)
        rec = {
            "step": step,
            "epoch": round(epoch, 4),
            "loss": loss,
            "lr": lr,
            "samples_per_s": self.samples / dt,
            # Per CPU-second of this process (all its threads): robust to other load on a shared machine.
            "samples_per_cpu_s": self.samples / cpu,
        }
        if self.grad is not None:
            rec["grad_norm_max"] = float(self.grad)
        self.restart()
        return rec


def train_progress(acc: Accelerator, cfg: TrainConfig, total: int, initial: int):
    if not (cfg.progress and acc.is_main_process):
        return None
    return progress_bar(total=total, initial=initial, desc="train", unit="step", dynamic_ncols=True)


def say(acc: Accelerator, msg: str) -> None:
    if acc.is_main_process:
        tqdm.write(msg)
