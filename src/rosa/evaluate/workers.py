"""Where the episodes run: in this process for one worker, else in a pool of spawned worker processes, each
loading the agent once and running episodes as they come (results arrive in the order they finish)."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosa.evaluate.agents import make_agent
from rosa.evaluate.config import EpisodeResult, EpisodeSpec, EvalConfig
from rosa.evaluate.episode import run_episode

_WORKER: dict[str, Any] = {}


def _worker_init(cfg: EvalConfig, image_size: int, out_dir: str, one_thread: bool = True) -> None:
    import torch  # heavy: loaded by the workers, not at `rosa --help`

    if one_thread:  # one core per worker process: workers are the parallelism
        torch.set_num_threads(1)
    _WORKER.update(cfg=cfg, agent=make_agent(cfg), image_size=image_size, out_dir=Path(out_dir))


def _worker_run(spec: EpisodeSpec) -> EpisodeResult:
    w = _WORKER
    return run_episode(spec, w["cfg"], w["agent"], w["image_size"], w["out_dir"])


def run_pending(
    cfg: EvalConfig, pending: list[EpisodeSpec], image_size: int, out: Path
) -> Iterator[EpisodeResult]:
    """Run the ``pending`` episodes on ``cfg.workers`` processes, yielding each result as it finishes."""
    if not pending:  # a finished record: loading the policy (minutes for a 7B one) would be wasted
        return
    if cfg.workers == 1:
        # In this process: keep its thread count, or a training run after this evaluation would be single-threaded.
        _worker_init(cfg, image_size, str(out), one_thread=False)
        for spec in pending:
            yield _worker_run(spec)
        return
    ctx = mp.get_context("spawn")  # never fork a process that holds GL contexts or torch threads
    with ctx.Pool(cfg.workers, initializer=_worker_init, initargs=(cfg, image_size, str(out))) as pool:
        yield from pool.imap_unordered(_worker_run, pending)
        # Workers exit by themselves (close + join): the with-block's terminate() would SIGTERM a worker still running
        # its exit finalizers, and one killed between unlinking a semaphore and telling the resource tracker leaves
        # the "leaked semaphore" warning at shutdown.
        pool.close()
        pool.join()
