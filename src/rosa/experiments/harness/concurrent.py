"""Train the demo's two arms at once and evaluate each as soon as it is trained, on a CPU machine.

Why: one training process of the tiny VLA does not keep two cores busy. ``benchmarks/arms.py`` on the demo's data
(two 60-step runs, the tower trained): one after another with 2 threads each, 62-63 samples/s once warm; at once
with 1 thread each, 37 + 37; 1.33 x the throughput by wall time. So on CPU the arms train side by side, each in its
own process with half the cores as torch threads, and the arm that finishes first is evaluated beside the other's
training. Every stage is still ``Workspace``'s own (content-keyed, resumable); only *where* it runs changes. A
run's result depends on its config and its thread count (recorded as ``resolved.torch_threads`` in
``train_config.json``), never on what ran beside it: the evaluation's episodes run one thread each either way.

Each stage runs in a spawned child process that dies with its parent (:func:`rosa.processes.die_with_parent`), so a
killed ``rosa demo`` leaves no orphan writing into the workspace, and a rerun resumes each stage where it stopped.
A child's output goes to ``WORK/logs/<stage>.log``; the parent draws the progress bars from the files the stages
write (``metrics.jsonl``, ``episodes.jsonl``), or, when stdout is a log file, writes one line with every running
stage's steps and epoch at least every :data:`rosa.progress.LOG_EVERY_S` seconds.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rosa.experiments.harness.runner import ArmSpec, EvalSpec, PretrainSpec, Workspace
from rosa.processes import die_with_parent
from rosa.progress import LOG_EVERY_S, duration, log_line, on_terminal

POLL_S = 0.5


class StageFailed(RuntimeError):
    """A stage's child process ended with an error; the message names the stage and holds its log's tail."""


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS and Windows have no affinity call
        return os.cpu_count() or 1


def use_concurrent_arms(requested: bool, workers: int) -> bool:
    """Whether the arms should train side by side: asked for, more than one worker, no GPU (two arms on one GPU
    would compete for its memory; one arm keeps it busy) and at least two cores."""
    import torch

    return requested and workers >= 2 and not torch.cuda.is_available() and available_cores() >= 2


def _stage_main(
    kind: str,
    root: str,
    workers: int,
    arm: ArmSpec,
    pre: PretrainSpec,
    ev: EvalSpec | None,
    threads: int,
    log: str,
    parent: int,
    prune: bool = False,
) -> None:
    """A child's body: run one Workspace stage with ``threads`` torch threads, its output into ``log``."""
    die_with_parent(parent)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    import torch

    torch.set_num_threads(threads)
    ws = Workspace(root, workers=workers, progress=False, prune_checkpoints=prune)
    if kind == "train":
        ws.train(arm, pre)
    else:
        assert ev is not None
        ws.evaluate(arm, ev, pre)


@dataclass
class _Stage:
    name: str
    kind: str  # "train" | "evaluate"
    arm: ArmSpec
    cores: int = 1
    run: Path = field(default_factory=Path)
    proc: Any = None
    started: float = 0.0
    log: Path = field(default_factory=Path)


def _progress_of(stage: _Stage, ws: Workspace, ev: EvalSpec) -> tuple[int, int | None]:
    """(done, total) of a stage, read from the files it writes; total None while unknown."""
    run = stage.run
    if stage.kind == "train":
        total = None
        cfg = run / "train_config.json"
        if cfg.is_file():
            with contextlib.suppress(json.JSONDecodeError, KeyError):
                total = json.loads(cfg.read_text())["resolved"]["total_steps"]
        done = 0
        metrics = run / "metrics.jsonl"
        if metrics.is_file():
            for line in metrics.read_text().splitlines():
                try:
                    done = max(done, int(json.loads(line).get("step", 0)))
                except (json.JSONDecodeError, ValueError, TypeError):
                    continue
        return done, total
    record = run / ws.eval_name(ev) / "episodes.jsonl"
    done = sum(1 for x in record.read_text().splitlines() if x.strip()) if record.is_file() else 0
    total = ev.episodes * ev.repeats * len(ev.tasks) if ev.split == "train" else None
    return done, total


def epochs_done(run: Path) -> tuple[float | None, int | None]:
    """(epochs done, epochs planned) of a training run, read from its files; None while unknown."""
    done = planned = None
    with contextlib.suppress(OSError, json.JSONDecodeError, KeyError, TypeError):
        planned = int(json.loads((run / "train_config.json").read_text())["config"]["epochs"])
    with contextlib.suppress(OSError):
        for line in reversed((run / "metrics.jsonl").read_text().splitlines()):
            with contextlib.suppress(json.JSONDecodeError, AttributeError):
                rec = json.loads(line)
                if "loss" in rec and "epoch" in rec:
                    done = float(rec["epoch"])
                    break
    return done, planned


def describe(stage: _Stage, ws: Workspace, ev: EvalSpec) -> str:
    """One stage's progress in words, e.g. ``train rosa: step 300/1536, epoch 2.3/12``."""
    done, total = _progress_of(stage, ws, ev)
    of = f"/{total}" if total is not None else ""
    if stage.kind == "evaluate":
        return f"{stage.name}: {done}{of} episodes"
    epoch, epochs = epochs_done(stage.run)
    at = f", epoch {epoch:.1f}/{epochs}" if epoch is not None and epochs is not None else ""
    return f"{stage.name}: step {done}{of}{at}"


class _Scheduler:
    """The stages of one :func:`train_and_evaluate` call: which may start, which run, and what each took."""

    def __init__(
        self, ws: Workspace, arms: tuple[ArmSpec, ...], pre: PretrainSpec, ev: EvalSpec, bar: Any
    ) -> None:
        self.ws, self.pre, self.ev, self.bar = ws, pre, ev, bar
        self.threads = max(1, available_cores() // len(arms))
        logs = ws.root / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        self.ctx = mp.get_context("spawn")  # never fork a process that holds torch threads
        self.stages = {
            (a.name, k): _Stage(f"{k} {a.name}", k, a, run=ws.run_dir(a, pre), log=logs / f"{k}_{a.name}.log")
            for a in arms
            for k in ("train", "evaluate")
        }
        self.pending = list(self.stages.values())
        self.running: list[_Stage] = []
        self.timings: dict[str, float] = {}
        self.ids = {s.name: bar.add_task(s.name, total=None, start=False) for s in self.stages.values()}

    def _finished(self, s: _Stage) -> bool:
        if s.kind == "train":
            return (s.run / "final").exists()
        return (s.run / self.ws.eval_name(self.ev) / "eval.json").exists()

    def _start(self, s: _Stage, n: int) -> None:
        stage_ev = replace(self.ev, workers=n) if s.kind == "evaluate" else None
        s.cores, s.started = n, time.perf_counter()
        ws = self.ws
        args = (s.kind, str(ws.root), ws.workers, s.arm, self.pre, stage_ev, n if s.kind == "train" else 1,
                str(s.log), os.getpid(), ws.prune_checkpoints)  # fmt: skip
        s.proc = self.ctx.Process(target=_stage_main, name=f"rosa-{s.kind}-{s.arm.name}", args=args)
        s.proc.start()
        self.running.append(s)
        self.bar.start_task(self.ids[s.name])

    def start_ready(self) -> None:
        """Start every pending stage that may run: a training at once, an evaluation once its arm is trained."""
        for s in list(self.pending):
            if s.kind == "evaluate" and self.stages[(s.arm.name, "train")] in self.pending + self.running:
                continue  # not trained yet
            self.pending.remove(s)
            if self._finished(s):
                self.timings[s.name] = 0.0  # reused from an earlier run
                self.bar.update(self.ids[s.name], completed=1, total=1, description=f"{s.name} (reused)")
            elif s.kind == "train":
                self._start(s, self.threads)
            else:  # the cores no training stage holds, at least one; all of ev.workers once none trains
                training = sum(r.cores for r in self.running if r.kind == "train")
                self._start(s, max(1, self.ev.workers - training) if training else self.ev.workers)

    def poll(self, log_done: bool) -> None:
        """Draw every running stage's progress and retire those that ended; a failed one raises StageFailed."""
        for s in list(self.running):
            done, total = _progress_of(s, self.ws, self.ev)
            self.bar.update(self.ids[s.name], completed=done, total=total)
            code = s.proc.exitcode
            if code is None:
                continue
            self.running.remove(s)
            s.proc.join()
            if code != 0:
                raise StageFailed(
                    f"rosa demo: stage '{s.name}' failed (exit code {code}); its log is {s.log}:\n"
                    + _tail(s.log)
                )
            self.timings[s.name] = time.perf_counter() - s.started
            if log_done:
                log_line(f"done {s.name} in {duration(self.timings[s.name])}")
            done, total = _progress_of(s, self.ws, self.ev)
            self.bar.update(self.ids[s.name], completed=total or done, total=total or done)
            self.bar.stop_task(self.ids[s.name])

    def kill_running(self) -> None:
        for s in self.running:
            s.proc.kill()
            s.proc.join()


def train_and_evaluate(
    ws: Workspace,
    arms: tuple[ArmSpec, ...],
    pre: PretrainSpec,
    ev: EvalSpec,
    console: Any = None,
) -> tuple[dict[str, Path], dict[str, dict], dict[str, float]]:
    """Train every arm at once and evaluate each once it is trained; returns (runs, results, seconds per stage).

    ``ev.workers`` is the evaluation's process count once no arm trains; an arm evaluated while others still
    train gets the cores they leave (at least one). Stages already finished in ``ws`` are not started again.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    t0 = time.perf_counter()
    log_every = LOG_EVERY_S if ws.progress and not on_terminal() else None  # a log file: lines, not bars
    last_log = -float("inf")
    columns = (TextColumn("{task.description:<18}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, disable=not ws.progress or log_every is not None) as bar:
        stages = _Scheduler(ws, arms, pre, ev, bar)
        try:
            while stages.pending or stages.running:
                stages.start_ready()
                stages.poll(log_done=log_every is not None)
                if stages.running and log_every is not None and time.perf_counter() - last_log >= log_every:
                    log_line("; ".join(describe(s, ws, ev) for s in stages.running))
                    last_log = time.perf_counter()
                if stages.running:
                    time.sleep(POLL_S)
        finally:
            stages.kill_running()  # an error or Ctrl-C: nothing keeps writing; a rerun resumes each stage
    timings = {**stages.timings, "train + evaluate (wall, stages overlap)": time.perf_counter() - t0}
    runs = {a.name: ws.run_dir(a, pre) for a in arms}
    results = {a.name: json.loads((runs[a.name] / ws.eval_name(ev) / "eval.json").read_text()) for a in arms}
    return runs, results, timings


def _tail(path: Path, lines: int = 20) -> str:
    if not path.is_file():
        return "(no output)"
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
