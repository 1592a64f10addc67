"""The resumable record (rosa.evaluate.record): torn lines, and which recorded evaluation may be resumed."""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest

from rosa.atomic import atomic_write_json
from rosa.evaluate.config import EpisodeResult, EvalConfig
from rosa.evaluate.record import append_record, check_resumable, read_record, rewrite_record, same_policy


def _result(index: int) -> EpisodeResult:
    return EpisodeResult("pick_place", 0, index, index, None, True, 3, "success", "pick it")


def test_a_line_torn_by_a_kill_is_dropped_and_run_again(tmp_path):
    path = tmp_path / "episodes.jsonl"
    assert read_record(path) == {}
    for i in range(2):
        append_record(path, _result(i))
    path.write_text(path.read_text() + json.dumps(asdict(_result(2)))[:17])
    done = read_record(path)
    assert sorted(r.index for r in done.values()) == [0, 1]
    rewrite_record(path, done.values())
    append_record(path, _result(2))
    assert sorted(r.index for r in read_record(path).values()) == [0, 1, 2]


def test_only_the_same_evaluation_resumes_a_record(tmp_path):
    def cfg(**kw) -> EvalConfig:
        return EvalConfig(**{"policy": "oracle", "tasks": ("pick_place",), "out": str(tmp_path), **kw})

    check_resumable(tmp_path / "eval_config.json", cfg())  # nothing recorded yet
    atomic_write_json(tmp_path / "eval_config.json", cfg())
    check_resumable(
        tmp_path / "eval_config.json", cfg(episodes=3, workers=2)
    )  # more episodes, other processes
    with pytest.raises(ValueError, match=r"different \['max_steps', 'split'\]; use a new --out"):
        check_resumable(tmp_path / "eval_config.json", cfg(split="unseen", max_steps=5))


def test_a_record_moved_with_its_run_is_the_same_policy():
    old = {"policy": "/a/run", "out": "/a/run/eval-1"}
    assert same_policy(old, {"policy": "/b/run2", "out": "/b/run2/eval-1"})
    assert not same_policy(old, {"policy": "/b/run2", "out": "/b/run2/eval-2"})
    assert not same_policy(old, {"policy": "/b/run2", "out": "/elsewhere/eval-1"})
