"""Closed-loop evaluation, following the protocol the paper borrows from PerAct (Sec. 4.1).

* Every test episode comes from a fixed, pre-generated seed (:func:`rosa.core.eval_seed`), disjoint
  by construction from every training-side seed (those are all below ``EVAL_SEED_START``).
* An episode runs for at most ``max_steps`` (25) keyframe moves. An invalid action (unreachable,
  IK failure, collision) ends it as a failure with the reason recorded. Success is the task's
  predicate. An episode that runs out its steps is recorded as ``stalled`` when its last
  ``LOOP_STEPS`` actions were one and the same, ``looping`` when they cycle through two or three
  actions, else as ``max_steps``: the labels only tell a policy caught in a cycle from one still
  searching; every episode still runs all its steps.
* ``episodes`` per task, repeated ``repeats`` times on different seeds; we report the per-task
  success rate as mean +- std over repeats and the average over tasks.

Episodes run in worker processes. Each finished episode is appended to ``OUT/episodes.jsonl``; a
killed evaluation restarted with the same command skips finished episodes, so no episode appears
twice in the record. Policies are deterministic (greedy decoding) and envs are seeded, so the same
policy and seeds give the same result.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rosa.atomic import atomic_write_json, atomic_write_text, names_disk_full
from rosa.core import eval_seed
from rosa.cycles import LOOP_STEPS, MAX_LOOP_PERIOD, cycle_label, loop_period
from rosa.data.episodes import keyframe_plan
from rosa.faults import fault_point
from rosa.provenance import provenance
from rosa.video import annotate_frame, write_episode_gif

ORACLE = "oracle"
"""Policy spec for the scripted expert (privileged state): the protocol's upper reference."""
RANDOM = "random"
"""Policy spec for uniformly random actions inside the task's workspace: the lower reference."""


@dataclass(frozen=True)
class EvalConfig:
    policy: str  # a checkpoint / run directory, or "oracle" / "random"
    """Run or checkpoint dir; or 'oracle' / 'random' references."""
    tasks: tuple[str, ...]
    """Benchmark tasks (repeat the option or comma-separate)."""
    out: str
    """Results dir."""
    episodes: int = field(default=25, metadata={"range": (1, 100_000)})  # per task and repeat (paper: 25)
    """Episodes per task and repeat (paper: 25)."""
    repeats: int = field(default=3, metadata={"range": (1, 1000)})  # paper: 3
    """Repeats on fresh seeds (paper: 3); SR is mean ± std over them."""
    max_steps: int = field(
        default=25, metadata={"range": (1, 10_000)}
    )  # keyframe moves per episode (PerAct protocol)
    """Keyframe steps per episode before it counts as failed."""
    split: str = (
        "train"  # "train" = the training distribution of variants; "unseen" = held-out variants (Tab. 4)
    )
    """'train' variants, or 'unseen' held-out variants (Tab. 4)."""
    variant: str | None = None  # one held-out variant for split="unseen"; None = cycle through all
    """With --split unseen: only this held-out variant."""
    image_size: int | None = field(
        default=None, metadata={"range": (96, 336)}
    )  # None: taken from the checkpoint
    """Env image size (default: the checkpoint's)."""
    workers: int = field(default=1, metadata={"range": (1, 256)})
    """Parallel episode worker processes."""
    videos: int = field(
        default=1, metadata={"range": (0, 10_000)}
    )  # the first N episodes of each task (repeat 0)
    """Record a GIF of the first N episodes of each task."""
    video_size: int = field(default=224, metadata={"range": (96, 336)})
    """Square size of the recorded GIFs, in px."""
    seed: int = field(
        default=0, metadata={"range": (0, 2_147_483_647)}
    )  # episode seeds come from eval_seed()
    """Seed of the 'random' reference policy (episode seeds are fixed by the protocol)."""

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("EvalConfig.tasks: give at least one task")
        for name, v in (
            ("episodes", self.episodes),
            ("repeats", self.repeats),
            ("max_steps", self.max_steps),
        ):
            if v < 1:
                raise ValueError(f"EvalConfig.{name}: expected >= 1, got {v}")
        if self.workers < 1:
            raise ValueError(f"EvalConfig.workers: expected >= 1, got {self.workers}")
        if self.split not in ("train", "unseen"):
            raise ValueError(f"EvalConfig.split: expected 'train' or 'unseen', got {self.split!r}")


@dataclass(frozen=True)
class EpisodeSpec:
    task: str
    repeat: int
    index: int
    seed: int
    variant: str | None
    record_video: bool

    @property
    def key(self) -> str:
        return f"{self.task}/{self.variant or '-'}/{self.repeat}/{self.index}"


@dataclass
class EpisodeResult:
    task: str
    repeat: int
    index: int
    seed: int
    variant: str | None
    success: bool
    steps: int
    reason: str  # "success", "max_steps", "stalled", "looping", "policy_done", or the env's invalid reason
    instruction: str
    video: str | None = None

    @property
    def key(self) -> str:
        return f"{self.task}/{self.variant or '-'}/{self.repeat}/{self.index}"


# --------------------------------------------------------------------------- agents
class _PolicyAgent:
    """Acts with a learned Policy: only the front image and the instruction, never privileged state."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def reset(self, env: Any, seed: int) -> None:
        pass

    def act(self, env: Any, obs: dict) -> np.ndarray | None:
        return np.asarray(self.policy.predict(obs["image"], obs["instruction"]), dtype=np.float32)


class _OracleAgent:
    """The task's scripted expert. Uses privileged state, so it bounds what the protocol can score."""

    def reset(self, env: Any, seed: int) -> None:
        self.expert = env.expert()
        self.plan: list[np.ndarray] | None = None

    def act(self, env: Any, obs: dict) -> np.ndarray | None:
        if not getattr(self.expert, "dense", False):
            return self.expert.next_action(env)
        # A dense expert (Meta-World's) acts every control step: replay its rollout's keyframes instead.
        if self.plan is None:
            self.plan = keyframe_plan(env, self.expert)
        return self.plan.pop(0) if self.plan else None


class _RandomAgent:
    """Uniform random keyframes in a box around the table: the floor of the protocol."""

    LOW = np.array([0.3, -0.3, 0.0, -0.5, -0.5, -np.pi, 0.0])
    HIGH = np.array([0.75, 0.3, 0.4, 0.5, 0.5, np.pi, 1.0])

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def reset(self, env: Any, seed: int) -> None:
        self.rng = np.random.default_rng([self.seed, seed])

    def act(self, env: Any, obs: dict) -> np.ndarray:
        a = self.rng.uniform(self.LOW, self.HIGH)
        a[6] = float(a[6] > 0.5)
        return a.astype(np.float32)


def _make_agent(cfg: EvalConfig) -> Any:
    if cfg.policy == ORACLE:
        return _OracleAgent()
    if cfg.policy == RANDOM:
        return _RandomAgent(cfg.seed)
    from rosa.policy import load_policy

    return _PolicyAgent(load_policy(cfg.policy))


def policy_image_size(policy_spec: str, default: int = 128) -> int:
    if policy_spec in (ORACLE, RANDOM):
        return default
    # Read the checkpoint's image config instead of loading its weights (a 7B policy would take minutes).
    from rosa.model.checkpoint import resolve_checkpoint
    from rosa.model.processor import PROCESSOR_FILE

    cfg = json.loads((resolve_checkpoint(policy_spec) / PROCESSOR_FILE).read_text())
    return int(cfg["image"]["size"])


# --------------------------------------------------------------------------- episodes
def episode_specs(cfg: EvalConfig, variants_by_task: dict[str, list[str | None]]) -> list[EpisodeSpec]:
    specs = []
    for task in cfg.tasks:
        variants = variants_by_task[task]
        for r in range(cfg.repeats):
            for i in range(cfg.episodes):
                variant = variants[i % len(variants)]
                specs.append(
                    EpisodeSpec(
                        task, r, i, eval_seed(task, r, i), variant, record_video=(r == 0 and i < cfg.videos)
                    )
                )
    return specs


def _heldout_variants(cfg: EvalConfig) -> dict[str, list[str | None]]:
    from rosa.sim import list_variants

    heldout = list_variants()
    out: dict[str, list[str | None]] = {}
    for task in cfg.tasks:
        if cfg.split == "train":
            out[task] = [None]
            continue
        available = list(heldout.get(task, []))
        if not available:
            raise ValueError(f"task {task!r} defines no held-out variants; use --split train")
        if cfg.variant is not None:
            if cfg.variant not in available:
                raise ValueError(f"task {task!r} has no held-out variant {cfg.variant!r}; valid: {available}")
            available = [cfg.variant]
        out[task] = available
    return out


def run_episode(
    spec: EpisodeSpec, cfg: EvalConfig, agent: Any, image_size: int, out_dir: Path
) -> EpisodeResult:
    from rosa.sim import make_env

    # The env's own truncation is the protocol's step limit, not the task's expert-sized default.
    env = make_env(
        spec.task, image_size=image_size, split=cfg.split, variant=spec.variant, max_steps=cfg.max_steps
    )
    try:
        obs, _ = env.reset(seed=spec.seed)
        agent.reset(env, spec.seed)
        frames: list[np.ndarray] = []
        if spec.record_video:
            frames.append(annotate_frame(env, obs["instruction"], 0, cfg.video_size, ""))
        success, reason, steps = False, "max_steps", 0
        actions: list[np.ndarray] = []
        for step in range(1, cfg.max_steps + 1):
            action = agent.act(env, obs)
            if action is None:  # only the scripted expert says it is done
                reason = "policy_done"
                break
            actions.append(np.asarray(action, dtype=np.float32))
            obs, _, terminated, truncated, info = env.step(action)
            steps = step
            if spec.record_video:
                label = info.get("invalid") or ""
                frames.append(annotate_frame(env, obs["instruction"], step, cfg.video_size, label))
            if info.get("invalid"):
                reason = str(info["invalid"])
                break
            if info.get("success"):
                success, reason = True, "success"
                break
            if truncated:  # the env's step limit is the protocol's
                reason = cycle_label(loop_period(actions))
                break
            if terminated:
                reason = "terminated"
                break
        if not success and reason == "policy_done":
            success = bool(env.task.success(env.sim))
            reason = "success" if success else reason
        video = None
        if spec.record_video and frames:
            video = write_episode_gif(
                frames, out_dir / "videos" / f"{spec.task}_{spec.variant or 'train'}_{spec.index}.gif"
            )
        return EpisodeResult(
            spec.task,
            spec.repeat,
            spec.index,
            spec.seed,
            spec.variant,
            success,
            steps,
            reason,
            obs["instruction"],
            video,
        )
    finally:
        env.close()


# --------------------------------------------------------------------------- record (resumable)
def _read_record(path: Path) -> dict[str, EpisodeResult]:
    done: dict[str, EpisodeResult] = {}
    if not path.exists():
        return done
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                r = EpisodeResult(**json.loads(line))
            except (json.JSONDecodeError, TypeError):
                continue  # a line torn by a kill mid-write: that episode is simply run again
            done[r.key] = r
    return done


def _append_record(path: Path, result: EpisodeResult) -> None:
    with names_disk_full(path), open(path, "a") as f:  # a line torn by a full disk is dropped on resume
        f.write(json.dumps(asdict(result)) + "\n")
        f.flush()
        os.fsync(f.fileno())


_WORKER: dict[str, Any] = {}


def _worker_init(cfg: EvalConfig, image_size: int, out_dir: str, one_thread: bool = True) -> None:
    import torch

    if one_thread:  # one core per worker process: workers are the parallelism
        torch.set_num_threads(1)
    _WORKER.update(cfg=cfg, agent=_make_agent(cfg), image_size=image_size, out_dir=Path(out_dir))


def _worker_run(spec: EpisodeSpec) -> EpisodeResult:
    w = _WORKER
    return run_episode(spec, w["cfg"], w["agent"], w["image_size"], w["out_dir"])


def _run_pending(
    cfg: EvalConfig, pending: list[EpisodeSpec], image_size: int, out: Path
) -> Iterator[EpisodeResult]:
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


def _same_policy(old: dict, mine: dict) -> bool:
    """Whether a recorded evaluation is of this policy, also after its run directory was moved or renamed.

    Experiments keep each evaluation inside its run (``RUN/eval-<key>``); when the two sit at the same
    relative position in both records, they travelled together, so a partial record stays resumable.
    """
    a, b = old.get("policy"), mine.get("policy")
    if a == b:
        return True
    if not (a and b and old.get("out") and mine.get("out")):
        return False
    try:
        return Path(old["out"]).relative_to(a) == Path(mine["out"]).relative_to(b)
    except ValueError:  # an evaluation kept outside its policy's directory: only the same path is the same
        return False


def evaluate(cfg: EvalConfig, progress: bool = True) -> dict:
    """Run (or resume) the evaluation and write ``eval.json`` and ``eval.md`` under ``cfg.out``."""
    from rosa.sim import list_tasks

    known = list_tasks()
    for t in cfg.tasks:
        if t not in known:
            raise ValueError(f"unknown task {t!r}; valid tasks: {sorted(known)}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / "episodes.jsonl"
    config_path = out / "eval_config.json"
    if config_path.exists():
        old = json.loads(config_path.read_text())
        mine = json.loads(json.dumps(asdict(cfg), default=list))
        differs = {k for k in ("split", "variant", "max_steps") if old.get(k) != mine.get(k)}
        if not _same_policy(old, mine):
            differs.add("policy")
        if differs:
            raise ValueError(
                f"{out} holds an evaluation with a different {sorted(differs)}; use a new --out directory"
            )
    atomic_write_json(config_path, cfg)

    image_size = cfg.image_size or policy_image_size(cfg.policy)
    specs = episode_specs(cfg, _heldout_variants(cfg))
    done = _read_record(record_path)
    if record_path.exists():
        # Drop a line torn by a kill so that new records never get glued onto it.
        atomic_write_text(record_path, "".join(json.dumps(asdict(r)) + "\n" for r in done.values()))
    pending = [s for s in specs if s.key not in done]

    from rosa.progress import progress_bar

    bar = progress_bar(
        total=len(specs), initial=len(specs) - len(pending), desc="eval episodes", disable=not progress
    )
    for result in _run_pending(cfg, pending, image_size, out):
        _append_record(record_path, result)
        done[result.key] = result
        fault_point(f"eval-episode:{Path(cfg.policy).name}:{len(done)}")  # a testing hook (rosa.faults)
        n_ok = sum(r.success for r in done.values())
        bar.set_postfix(success=f"{n_ok}/{len(done)}")
        bar.update(1)
    bar.close()

    results = [done[s.key] for s in specs]
    summary = summarize(results, cfg)
    atomic_write_json(out / "eval.json", summary)
    atomic_write_text(out / "eval.md", to_markdown(summary))
    return summary


def summarize(results: Sequence[EpisodeResult], cfg: EvalConfig) -> dict:
    per_task: dict[str, Any] = {}
    for task in cfg.tasks:
        rs = [r for r in results if r.task == task]
        rates = [100.0 * np.mean([r.success for r in rs if r.repeat == k]) for k in range(cfg.repeats)]
        per_task[task] = {
            "success_rate_mean": float(np.mean(rates)),
            "success_rate_std": float(np.std(rates)),
            "per_repeat": [float(x) for x in rates],
            "episodes": len(rs),
            "failure_reasons": dict(Counter(r.reason for r in rs if not r.success)),
            "mean_steps_success": float(np.mean([r.steps for r in rs if r.success]))
            if any(r.success for r in rs)
            else None,
            "videos": [r.video for r in rs if r.video],
        }
        if any(r.variant is not None for r in rs):
            # Held-out variants cycle within a task: the per-variant counts are what a generalisation table needs.
            per_task[task]["variants"] = {
                v: {"episodes": len(g), "successes": sum(r.success for r in g)}
                for v in dict.fromkeys(r.variant for r in rs)
                for g in [[r for r in rs if r.variant == v]]
            }
    per_repeat_avg = [
        float(np.mean([per_task[t]["per_repeat"][k] for t in cfg.tasks])) for k in range(cfg.repeats)
    ]
    return {
        "policy": cfg.policy,
        "split": cfg.split,
        "variant": cfg.variant,
        "episodes_per_task": cfg.episodes,
        "repeats": cfg.repeats,
        "max_steps": cfg.max_steps,
        "average": {
            "success_rate_mean": float(np.mean(per_repeat_avg)),
            "success_rate_std": float(np.std(per_repeat_avg)),
        },
        "tasks": per_task,
        "failure_reasons": dict(Counter(r.reason for r in results if not r.success)),
        "provenance": provenance(),
    }


def _rate(t: dict, repeats: int, pm: str) -> str:
    """A success rate with its spread over repeats; one repeat has none (its std of 0 was never measured)."""
    if repeats < 2:
        return f"{t['success_rate_mean']:.1f}"
    return f"{t['success_rate_mean']:.1f} {pm} {t['success_rate_std']:.1f}"


def _spread_note(repeats: int) -> str:
    return "mean +- std over repeats" if repeats > 1 else "one repeat, so no spread (n=1)"


def to_markdown(summary: dict) -> str:
    n = summary["repeats"]
    lines = [
        f"# Evaluation of `{summary['policy']}` (split: {summary['split']})",
        "",
        f"{summary['episodes_per_task']} episode(s) per task x {n} repeat{'s' if n != 1 else ''}, "
        f"at most {summary['max_steps']} keyframe steps each. Success rate in %, {_spread_note(n)}.",
        f"Failures that ran out their steps: `stalled` (the same action for the last {LOOP_STEPS}), `looping` (2 "
        f"to {MAX_LOOP_PERIOD} actions in turn), `max_steps` (still moving); any other reason is the env's.",
        "",
        "| task | success rate | failure reasons |",
        "|---|---|---|",
    ]
    for task, t in summary["tasks"].items():
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(t["failure_reasons"].items())) or "-"
        lines.append(f"| {task} | {_rate(t, n, '+-')} | {reasons} |")
    lines.append(f"| **average** | **{_rate(summary['average'], n, '+-')}** | |")
    return "\n".join(lines) + "\n"


def print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    n = summary["repeats"]
    table = Table(title=f"closed-loop success (%) — {summary['policy']} [{summary['split']}]")
    table.add_column("task")
    table.add_column("SR mean ± std" if n > 1 else "SR (n=1, no spread)", justify="right")
    table.add_column("failures")
    for task, t in summary["tasks"].items():
        reasons = ", ".join(f"{k}:{v}" for k, v in sorted(t["failure_reasons"].items())) or "-"
        table.add_row(task, _rate(t, n, "±"), reasons)
    table.add_row("average", _rate(summary["average"], n, "±"), "", style="bold")
    Console().print(table)


__all__ = [
    "ORACLE",
    "RANDOM",
    "EpisodeResult",
    "EvalConfig",
    "evaluate",
    "print_summary",
    "summarize",
    "to_markdown",
]
