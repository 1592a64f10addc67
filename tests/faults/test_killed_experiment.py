"""``kill -9`` of a tiny ``rosa experiment`` while it trains, evaluates or writes its run records; and run
records that someone else left unreadable.

The kill points are deterministic: the testing hook ``ROSA_FAULT_AT`` (rosa.faults) makes the process SIGKILL
itself at a named point. After each kill the run records are readable (or not written yet), and a rerun of the
same command completes with the table and weights of the uninterrupted run (``ref_experiment``, made once).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rosa.experiments.harness.records import RunRecords
from rosa.faults import FAULT_ENV
from tests.faults.conftest import EXPERIMENT, rosa_subprocess
from tests.faults.disk import leftovers

RECORDS = "run-records-tiny.json"
# Where the killed run stops, and how many outcomes its run records hold by then. The tiny one-shot experiment
# trains and evaluates three one-step arms in turn (baseline, rosa, rosa-r1) and records each one's evaluation.
POINTS = {
    # The first arm's run directory as it starts: its config is written to a temp file, not yet in place.
    "training starts": ("write:baseline-*/train_config.json", 0),
    # The second arm, after its only optimizer step, before its checkpoint: nothing of it is saved.
    "training": ("train-step:rosa-*:1", 1),
    # The second arm's final checkpoint is complete in its temp directory, not yet renamed into place.
    "checkpoint": ("write:rosa-*/final", 1),
    # The first arm's evaluation, after the first of its two episodes: the rerun runs only the second.
    "evaluation": ("eval-episode:baseline-*:1", 0),
    # The second outcome's write of the records: the new file is complete in its temp copy, the old one in place.
    "records": (f"write:*/{RECORDS}@2", 1),
}


@pytest.mark.slow
@pytest.mark.parametrize("point", POINTS)
def test_a_killed_experiment_reruns_to_the_table_of_an_uninterrupted_one(point, ref_experiment, tmp_path):
    fault, recorded = POINTS[point]
    r = rosa_subprocess(*EXPERIMENT, "--results", tmp_path, env={FAULT_ENV: fault})
    assert r.code == -9, r.output[-3000:]
    assert not (tmp_path / "one-shot-tiny" / "table.md").exists()
    records = tmp_path / RECORDS
    assert len(RunRecords(records)) == recorded  # readable at every kill point (or not written yet)
    if point == "evaluation":
        episodes = next(tmp_path.glob("work-tiny/runs/baseline-*/eval-*/episodes.jsonl"))
        assert len(episodes.read_text().splitlines()) == 1
    if point in ("training starts", "checkpoint", "records"):  # killed mid-write: its temp copy is left over
        assert len(leftovers(tmp_path)) == 1, leftovers(tmp_path)
    r = rosa_subprocess(*EXPERIMENT, "--results", tmp_path)
    assert r.code == 0, r.output[-3000:]
    table = (tmp_path / "one-shot-tiny" / "table.md").read_text()
    assert table == (ref_experiment / "one-shot-tiny" / "table.md").read_text()
    for ref in (ref_experiment / "work-tiny" / "runs").glob("*/final/model.safetensors"):
        got = tmp_path / ref.relative_to(ref_experiment)
        assert got.read_bytes() == ref.read_bytes(), got
    assert _outcomes(tmp_path) == _outcomes(ref_experiment)
    assert leftovers(tmp_path) == []  # the killed write's temp copy is gone too


def _outcomes(root: Path) -> dict:
    """The run records with the results root taken out of the paths they name."""
    return json.loads((root / RECORDS).read_text().replace(str(root), "RESULTS"))


def test_unreadable_run_records_are_refused_naming_the_file_and_kept(tmp_path):
    # Cut short by another tool: the study must neither start over (retraining every run) nor overwrite it.
    records = tmp_path / RECORDS
    text = '{"about": "...", "runs": {"baseline-2cc2440111": {"steps": 1'
    records.write_text(text)
    r = rosa_subprocess(*EXPERIMENT, "--results", tmp_path)
    assert r.code == 2, r.output[-3000:]
    assert f"error: run records {records} are not valid JSON" in r.output and "Traceback" not in r.output
    assert records.read_text() == text
    assert not (tmp_path / "work-tiny" / "runs").exists()


@pytest.mark.parametrize("text", ["", "{not json", "\udcff"])
def test_a_put_refuses_records_made_unreadable_meanwhile(tmp_path, text):
    records = tmp_path / RECORDS
    rec = RunRecords(records)
    rec.put("run-a", "steps", 1)
    records.write_bytes(text.encode("utf-8", "surrogateescape"))  # another process broke it since
    with pytest.raises(ValueError, match="run records .* (are not valid JSON|cannot be read)") as e:
        rec.put("run-b", "steps", 2)
    assert str(records) in str(e.value)
    assert records.read_bytes() == text.encode("utf-8", "surrogateescape")  # never reset
