"""The resumable record of an evaluation: ``OUT/episodes.jsonl``, one line per finished episode, and
``OUT/eval_config.json``, which says whose evaluation the record is. A killed evaluation restarted with the same
command reads the record back and runs only the episodes missing from it."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path

from rosa.atomic import atomic_write_text, names_disk_full
from rosa.evaluate.config import EpisodeResult, EvalConfig


def read_record(path: Path) -> dict[str, EpisodeResult]:
    """The finished episodes in the record at ``path``, by :attr:`EpisodeResult.key` (none if it is missing)."""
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


def rewrite_record(path: Path, results: Iterable[EpisodeResult]) -> None:
    """Replace the record with ``results``: drops a line torn by a kill, so that new lines never get glued onto it."""
    atomic_write_text(path, "".join(json.dumps(asdict(r)) + "\n" for r in results))


def append_record(path: Path, result: EpisodeResult) -> None:
    with names_disk_full(path), open(path, "a") as f:  # a line torn by a full disk is dropped on resume
        f.write(json.dumps(asdict(result)) + "\n")
        f.flush()
        os.fsync(f.fileno())


def same_policy(old: dict, mine: dict) -> bool:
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


def check_resumable(config_path: Path, cfg: EvalConfig) -> None:
    """Refuse to resume a record at ``config_path``'s directory that another evaluation (another policy, split,
    variant or step limit) wrote; a missing config is a fresh evaluation."""
    if not config_path.exists():
        return
    old = json.loads(config_path.read_text())
    mine = json.loads(json.dumps(asdict(cfg), default=list))
    differs = {k for k in ("split", "variant", "max_steps") if old.get(k) != mine.get(k)}
    if not same_policy(old, mine):
        differs.add("policy")
    if differs:
        raise ValueError(
            f"{config_path.parent} holds an evaluation with a different {sorted(differs)}; use a new --out directory"
        )
