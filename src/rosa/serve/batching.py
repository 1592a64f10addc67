"""Inference on one worker thread: :class:`BatchingPredictor`.

The event loop stays free to parse and reject requests while the model works, and a model that is not
thread-safe is only ever called from one thread. With ``max_batch > 1`` requests that arrive together are run as
one batch, same-size images together.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from rosa.core import Policy, check_pose
from rosa.serve.introspection import action_tokenizer


def predict_with_tokens(policy: Policy, images: list[np.ndarray], instructions: list[str]):
    """``(actions (B, 7) float32, bins (B, 7) int64 | None)``.

    A VLA that exposes ``predict_bins`` (and ``processor.decode_bins``) gives the bins it actually decoded;
    otherwise, when it has an action tokenizer, the actions are re-encoded (exact for bin-decoded values).
    """
    proc = getattr(policy, "processor", None)
    if callable(getattr(policy, "predict_bins", None)) and callable(getattr(proc, "decode_bins", None)):
        bins = np.asarray(policy.predict_bins(images, instructions), dtype=np.int64).reshape(len(images), 7)
        actions = np.asarray(proc.decode_bins(bins)).reshape(len(images), -1)
        return check_pose(actions, "policy output").reshape(-1, 7), bins
    if len(images) == 1:
        out = policy.predict(images[0], instructions[0])
    else:
        out = policy.predict(images, instructions)
    actions = check_pose(np.asarray(out).reshape(len(images), -1), "policy output").reshape(-1, 7)
    tok = action_tokenizer(policy)
    bins = None if tok is None else np.asarray(tok.encode(actions), dtype=np.int64).reshape(-1, 7)
    return actions, bins


@dataclass
class _Job:
    image: np.ndarray
    instruction: str
    future: concurrent.futures.Future


class BatchingPredictor:
    """Runs ``policy.predict`` on one worker thread; with ``max_batch > 1`` it batches same-size images."""

    def __init__(self, policy: Policy, max_batch: int = 1, batch_wait_ms: float = 2.0) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch: expected an integer >= 1, got {max_batch}")
        self.policy = policy
        self.max_batch = int(max_batch)
        self.batch_wait_s = max(0.0, batch_wait_ms) / 1000.0
        self._queue: queue.Queue[_Job | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Start the worker thread if it is not running (idempotent; an app may go through several lifespans)."""
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="rosa-policy-worker", daemon=True)
                self._thread.start()

    def submit(self, image: np.ndarray, instruction: str) -> concurrent.futures.Future:
        """Returns a future resolving to ``(action float32 (7,), tokens int64 (7,) | None, seconds)``."""
        self.start()
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put(_Job(image, instruction, fut))
        return fut

    def close(self) -> None:
        with self._lock:
            thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive():
            self._queue.put(None)
            thread.join(timeout=30.0)

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            jobs = [job]
            deadline = time.perf_counter() + self.batch_wait_s
            while len(jobs) < self.max_batch:
                try:
                    nxt = self._queue.get(timeout=max(0.0, deadline - time.perf_counter()))
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)  # finish this batch, then stop
                    break
                jobs.append(nxt)
            # Only same-shape images go in one policy call; a policy is not required to batch mixed sizes.
            groups: dict[tuple[int, ...], list[_Job]] = {}
            for j in jobs:
                groups.setdefault(j.image.shape, []).append(j)
            for group in groups.values():
                self._predict(group)

    def _predict(self, jobs: list[_Job]) -> None:
        t0 = time.perf_counter()
        try:
            actions, tokens = predict_with_tokens(
                self.policy, [j.image for j in jobs], [j.instruction for j in jobs]
            )
        except Exception as e:
            if len(jobs) == 1:  # the policy failed on this request alone; the worker lives on
                jobs[0].future.set_exception(e)
                return
            # One bad request must not fail its batch-mates: rerun each alone, so only the culprit fails.
            for j in jobs:
                self._predict([j])
            return
        dt = time.perf_counter() - t0
        for i, j in enumerate(jobs):
            j.future.set_result((actions[i], None if tokens is None else tokens[i], dt))
