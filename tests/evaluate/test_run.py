"""A whole evaluation (rosa.evaluate.run): the references' scores, resume, determinism, refused configs."""

from __future__ import annotations

import json

import pytest

from rosa.evaluate import EvalConfig, evaluate

TASK = "pick_place"


def _cfg(tmp_path, policy: str, name: str, **kw) -> EvalConfig:
    base = dict(policy=policy, tasks=(TASK,), out=str(tmp_path / name), episodes=4, repeats=1, videos=0)
    base.update(kw)
    return EvalConfig(**base)


def test_oracle_scores_high_and_random_scores_zero(tmp_path):
    oracle = evaluate(_cfg(tmp_path, "oracle", "oracle", videos=1), progress=False)
    rand = evaluate(_cfg(tmp_path, "random", "random", max_steps=5), progress=False)
    assert oracle["tasks"][TASK]["success_rate_mean"] >= 75.0
    assert rand["tasks"][TASK]["success_rate_mean"] == 0.0
    # Failures of the random policy carry the env's reason, not a generic label.
    assert set(rand["failure_reasons"]) <= {
        "max_steps",
        "unreachable",
        "ik_failure",
        "collision",
        "out_of_workspace",
    }
    assert oracle["tasks"][TASK]["videos"] and (tmp_path / "oracle" / "eval.md").read_text().count(TASK) == 1


def test_resume_after_kill_runs_no_episode_twice(tmp_path):
    cfg = _cfg(tmp_path, "oracle", "run")
    full = evaluate(cfg, progress=False)
    record = tmp_path / "run" / "episodes.jsonl"
    lines = record.read_text().splitlines()
    assert len(lines) == 4
    # A kill after two episodes, mid-way through writing the third line.
    record.write_text("\n".join(lines[:2]) + "\n" + lines[2][:17])
    resumed = evaluate(cfg, progress=False)
    keys = [
        json.loads(x)["index"]
        for x in record.read_text().splitlines()
        if x.startswith("{") and x.endswith("}")
    ]
    assert sorted(keys) == [0, 1, 2, 3]
    assert resumed["tasks"] == full["tasks"]


def test_same_policy_and_seeds_give_same_result(tmp_path):
    a = evaluate(_cfg(tmp_path, "random", "a", max_steps=3), progress=False)
    b = evaluate(_cfg(tmp_path, "random", "b", max_steps=3, workers=2), progress=False)
    ra = [json.loads(x) for x in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    rb = [json.loads(x) for x in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["index"], r["steps"], r["reason"]) for r in ra) == sorted(
        (r["index"], r["steps"], r["reason"]) for r in rb
    )
    assert a["tasks"] == b["tasks"]


def test_bad_config_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(EvalConfig(policy="oracle", tasks=("nope",), out=str(tmp_path / "x")), progress=False)
    with pytest.raises(ValueError, match="split"):
        EvalConfig(policy="oracle", tasks=(TASK,), out=str(tmp_path / "x"), split="test")
    evaluate(_cfg(tmp_path, "oracle", "y", episodes=1), progress=False)
    with pytest.raises(ValueError, match="different"):
        evaluate(_cfg(tmp_path, "random", "y", episodes=1), progress=False)


def test_an_evaluation_moved_with_its_run_dir_resumes(tmp_path, monkeypatch):
    import rosa.evaluate.run
    import rosa.evaluate.workers
    from rosa.evaluate.agents import make_agent

    # Stand an oracle in for the checkpoint: only where the record lives matters here.
    monkeypatch.setattr(
        rosa.evaluate.workers,
        "make_agent",
        lambda cfg: make_agent(EvalConfig(policy="oracle", tasks=cfg.tasks, out=cfg.out)),
    )
    monkeypatch.setattr(rosa.evaluate.run, "policy_image_size", lambda spec, default=128: default)
    run_a, run_b = tmp_path / "run-a", tmp_path / "run-b"
    run_a.mkdir()
    full = evaluate(_cfg(tmp_path, str(run_a), "run-a/eval", episodes=2), progress=False)
    record = run_a / "eval" / "episodes.jsonl"
    record.write_text(record.read_text().splitlines()[0] + "\n")  # killed after one episode
    (run_a / "eval" / "eval.json").unlink()
    run_a.rename(run_b)
    resumed = evaluate(_cfg(tmp_path, str(run_b), "run-b/eval", episodes=2), progress=False)
    assert (
        resumed["tasks"] == full["tasks"]
        and len((run_b / "eval" / "episodes.jsonl").read_text().splitlines()) == 2
    )
    # Another policy pointed at the same record is still refused.
    with pytest.raises(ValueError, match="different \\['policy'\\]"):
        evaluate(_cfg(tmp_path, str(tmp_path / "other"), "run-b/eval", episodes=2), progress=False)


def test_a_held_out_meta_world_task_is_evaluated_on_the_unseen_split(tmp_path):
    pytest.importorskip(
        "metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)"
    )
    cfg = EvalConfig(
        policy="oracle",
        tasks=("mw_drawer_open",),
        out=str(tmp_path / "mw"),
        episodes=1,
        repeats=1,
        split="unseen",
        image_size=96,
        video_size=96,
    )
    res = evaluate(cfg, progress=False)
    # The oracle replays the expert's keyframes; success is Meta-World's own info["success"].
    assert res["tasks"]["mw_drawer_open"]["success_rate_mean"] == 100.0
    assert list((tmp_path / "mw" / "videos").glob("mw_drawer_open_*.gif"))
