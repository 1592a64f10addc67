"""The demo's arms trained side by side (rosa.experiments.harness.concurrent): same results, clear failures, no orphans."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from rosa.experiments.demo import DemoConfig, run_demo
from rosa.experiments.harness import concurrent
from rosa.experiments.harness.concurrent import StageFailed, train_and_evaluate
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, Workspace

TINY = dict(
    tasks=("pick_place",),
    demos_per_task=2,
    epochs=1,
    state_scenes=2,
    pretrain_scenes=4,
    pretrain_epochs=1,
    pretrain_tower_steps=20,
    eval_episodes=2,
    eval_repeats=1,
    workers=2,
    progress=False,
)


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_file(str(run / "final" / "model.safetensors"))


def _episodes(run: Path) -> list[dict]:
    (ev,) = run.glob("eval-*")
    rows = [json.loads(x) for x in (ev / "episodes.jsonl").read_text().splitlines() if x.strip()]
    return sorted(rows, key=lambda r: (r["task"], r["repeat"], r["index"]))


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason="the arms train side by side only without a GPU")
def test_concurrent_arms_give_what_one_stage_after_another_gives(tmp_path, monkeypatch):
    # Two cores -> one torch thread per arm; the sequential run below uses one thread too, so nothing but the
    # scheduling differs.
    monkeypatch.setattr(concurrent, "available_cores", lambda: 2)
    cfg = DemoConfig(out=str(tmp_path / "demo"), **TINY)
    run_demo(cfg)
    record = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert "train + evaluate (wall, stages overlap)" in record["timings_s"]
    runs = {k: Path(v) for k, v in record["runs"].items()}
    for name, run in runs.items():
        resolved = json.loads((run / "train_config.json").read_text())["resolved"]
        assert resolved["torch_threads"] == 1, name
        assert (tmp_path / "demo" / "work" / "logs" / f"train_{name}.log").stat().st_size > 0

    # The stages' processes write no epoch checkpoints either (the workspace's pruning reaches them).
    assert not [p for r in runs.values() for p in r.glob("checkpoint-epoch-*")]

    # Rerun: every stage is reused, nothing is rewritten.
    stamps = {p: p.stat().st_mtime_ns for r in runs.values() for p in r.rglob("*") if p.is_file()}
    run_demo(cfg)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps

    # The same arms one after another in this process, at one thread: the same weights and the same episodes,
    # in the same run directories, also when the epoch checkpoints are kept (they are not what a run learns).
    moved = tmp_path / "concurrent_runs"
    shutil.move(str(tmp_path / "demo" / "work" / "runs"), moved)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_demo(replace(cfg, concurrent_arms=False, keep_checkpoints=True))
    finally:
        torch.set_num_threads(threads)
    again = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert "train + evaluate (wall, stages overlap)" not in again["timings_s"]
    for name, res in record["results"].items():
        for key in ("average", "failure_reasons"):
            assert again["results"][name][key] == res[key], (name, key)
    for name, run in runs.items():
        seq, conc = Path(again["runs"][name]), moved / run.name
        assert seq.name == run.name
        assert (seq / "checkpoint-epoch-1").is_dir()
        a, b = _weights(seq), _weights(conc)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name
        strip = ("video",)
        assert [{k: v for k, v in r.items() if k not in strip} for r in _episodes(seq)] == [
            {k: v for k, v in r.items() if k not in strip} for r in _episodes(conc)
        ], name


def test_a_failing_stage_is_named_with_its_log(tmp_path):
    ws = Workspace(tmp_path / "work", workers=2, progress=False)
    arm = ArmSpec(
        "baseline", DemoSpec(("pick_place",), 1), init=str(tmp_path / "no_such_checkpoint"), epochs=1
    )
    with pytest.raises(
        StageFailed, match=r"stage 'train baseline' failed .* its log is .*train_baseline\.log"
    ):
        train_and_evaluate(ws, (arm,), PretrainSpec(), EvalSpec(("pick_place",), episodes=1, repeats=1))
    assert "no_such_checkpoint" in (tmp_path / "work" / "logs" / "train_baseline.log").read_text()
