"""Run records: outcomes persist across instances, are found only under their own keys, and bad files are refused."""

from __future__ import annotations

import json

import pytest

from rosa.experiments.harness.records import RunRecords


def test_outcomes_persist_and_are_found_only_under_their_run_and_key(tmp_path):
    path = tmp_path / "results" / "run-records.json"
    rec = RunRecords(path)
    assert rec.get("baseline-abc", "steps") is None and len(rec) == 0
    rec.put("baseline-abc", "steps", 600)
    rec.put("baseline-abc", "eval-123", {"average": {"success_rate_mean": 2.7}})
    again = RunRecords(path)
    assert again.get("baseline-abc", "steps") == 600
    assert again.get("baseline-abc", "eval-123") == {"average": {"success_rate_mean": 2.7}}
    assert again.get("baseline-abd", "steps") is None and again.get("baseline-abc", "eval-124") is None
    assert "baseline-abc" in again and len(again) == 1
    data = json.loads(path.read_text())
    assert list(data["runs"]["baseline-abc"]) == ["eval-123", "steps"] and "about" in data


def test_an_unchanged_outcome_does_not_rewrite_the_file(tmp_path):
    path = tmp_path / "run-records.json"
    rec = RunRecords(path)
    rec.put("r", "steps", 3)
    path.write_text(path.read_text().replace('"about"', '"about"  '))  # a marker a rewrite would drop
    rec.put("r", "steps", 3)
    assert '"about"  ' in path.read_text()
    rec.put("r", "steps", 4)
    assert '"about"  ' not in path.read_text() and RunRecords(path).get("r", "steps") == 4


@pytest.mark.parametrize(
    "text, message",
    [
        ("{not json", "not valid JSON"),
        ('{"runs": [1, 2]}', "must be an object with a 'runs' object"),
        ('{"runs": {"r": 3}}', "must be an object with a 'runs' object"),
    ],
)
def test_a_broken_records_file_is_refused_with_its_path(tmp_path, text, message):
    path = tmp_path / "run-records.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as e:
        RunRecords(path)
    assert str(path) in str(e.value)


def test_two_writers_of_one_file_lose_nothing(tmp_path):
    from rosa.experiments.harness.records import RunRecords

    path = tmp_path / "run-records.json"
    a, b = RunRecords(path), RunRecords(path)  # two studies filling one file at once
    a.put("run-a", "eval", 1)
    b.put("run-b", "eval", 2)
    a.put("run-a", "steps", 3)
    again = RunRecords(path)
    assert (
        again.get("run-a", "eval") == 1
        and again.get("run-b", "eval") == 2
        and again.get("run-a", "steps") == 3
    )
