"""A disk that fills up under ``rosa collect``, ``rosa train`` and ``rosa experiment``.

Each command must stop with one line that names the path it was writing and says the disk is full (exit 1, no
traceback), leave no temp copy behind and nothing finished corrupted, keep its resumable work (the refused-command
cleanup must not take a full disk for a refusal), and -- once space is freed -- finish, on rerun, with exactly
the result of a run that never failed.

Every case runs on a real size-limited tmpfs where this user may mount one, and always on a simulated disk
(tests/faults/disk.py) whose writes fail with ENOSPC past a budget.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from safetensors.torch import load_file

from rosa.data.store import load_dataset, read_meta
from rosa.experiments.harness.records import RunRecords
from tests.faults.conftest import DEMOS, EXPERIMENT, STATES, TRAIN, rosa, rosa_subprocess
from tests.faults.disk import leftovers

FULL = re.compile(
    r"error: (?P<path>/\S+): no space left on device \(disk full\); free space and rerun, finished work is kept"
)


def _data_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def _check_stopped_on_a_full_disk(r, disk) -> Path:
    """The failed command's output: one error line naming a path on the full disk; returns that path."""
    assert r.code == 1, r.output[-3000:]
    assert "Traceback" not in r.output, r.output[-3000:]
    m = FULL.search(r.output)
    assert m, r.output[-3000:]
    path = Path(m["path"])
    assert path.is_relative_to(disk.root), path
    assert leftovers(disk.root) == []  # every failed write removed its temp copy (and gave its space back)
    return path


def _same_dataset(a: Path, b: Path) -> None:
    """Today's resumed collection is byte-identical to an uninterrupted one, bar the time in meta.json."""
    assert load_dataset(a).data.table.equals(load_dataset(b).data.table)
    files = sorted(p.relative_to(a) for p in (a / "data").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in (b / "data").rglob("*") if p.is_file())
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)
    ma, mb = read_meta(a), read_meta(b)
    assert {**ma, "created_unix": 0} == {**mb, "created_unix": 0}


def _check_shards(out: Path) -> int:
    """Every finished shard of an unfinished collection loads; returns how many there are."""
    import datasets

    done = [p for p in (out / "shards").glob("unit-*") if (p / "unit.json").is_file()]
    for p in done:
        info = json.loads((p / "unit.json").read_text())
        if info["num_samples"]:
            assert len(datasets.load_from_disk(str(p / "data"))) == info["num_samples"]
    return len(done)


# --------------------------------------------------------------------------- rosa collect
# Free space as a fraction of the finished dataset: the shards of the first units fit, or all shards but not their
# join into the dataset (which holds a second copy until the shards go).
@pytest.mark.parametrize("free, phase", [(0.6, "units"), (1.4, "join")])
def test_collect_demos_on_a_full_disk_keeps_its_finished_units(disk, ref_demos, capsys, free, phase):
    out = disk.root / "demos"
    disk.fill(int(free * _data_bytes(ref_demos)))
    r = rosa(capsys, *DEMOS, "--out", out)
    _check_stopped_on_a_full_disk(r, disk)
    # Unfinished, and not removed as the output of a refused command.
    assert out.is_dir() and not (out / "meta.json").exists()
    n = _check_shards(out)
    assert (n == 3) if phase == "join" else (0 < n < 3), n
    disk.free()
    r = rosa(capsys, *DEMOS, "--out", out)
    assert r.code == 0, r.output[-3000:]
    _same_dataset(out, ref_demos)
    assert not (out / "shards").exists() and leftovers(disk.root) == []


def test_collect_states_on_a_full_disk_resumes_to_the_same_dataset(disk, ref_states, capsys):
    out = disk.root / "states"
    disk.fill(int(0.6 * _data_bytes(ref_states)))
    _check_stopped_on_a_full_disk(rosa(capsys, *STATES, "--out", out), disk)
    assert 0 < _check_shards(out) < 3
    disk.free()
    r = rosa(capsys, *STATES, "--out", out)
    assert r.code == 0, r.output[-3000:]
    _same_dataset(out, ref_states)


# --------------------------------------------------------------------------- rosa train
def _metrics(run: Path) -> list[dict]:
    clock = ("samples_per_s", "samples_per_cpu_s")  # wall-clock throughput differs between any two runs
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    return [{k: v for k, v in row.items() if k not in clock} for row in rows]


# Free space in model sizes: the resumable save at step 2 (weights and two Adam moments, about 3 models) does not
# fit; or it does, and the final checkpoint after it does not.
@pytest.mark.parametrize("free, phase", [(1.5, "resume"), (3.5, "final")])
def test_train_on_a_full_disk_resumes_to_the_same_weights(disk, ref_demos, ref_run, capsys, free, phase):
    out = disk.root / "run"
    model = (ref_run / "final" / "model.safetensors").stat().st_size
    disk.fill(int(free * model))
    r = rosa(capsys, *TRAIN, "--data", ref_demos, "--out", out)
    path = _check_stopped_on_a_full_disk(r, disk)
    assert path == out / phase  # the save that did not fit
    assert (out / "train_config.json").is_file() and not (out / "final").exists()
    # The resumable state of step 2 is kept (the cleanup after a refused command would delete it).
    if phase == "final":
        assert json.loads((out / "resume" / "trainer_state.json").read_text())["global_step"] == 2
    else:
        assert not (out / "resume").exists()
    disk.free()
    r = rosa(capsys, *TRAIN, "--data", ref_demos, "--out", out)
    assert r.code == 0, r.output[-3000:]
    assert ("resuming from step 2" in r.output) == (phase == "final")
    # Today's resume is bit-exact: the very same weights file, and the same log bar the throughput.
    a, b = ref_run / "final" / "model.safetensors", out / "final" / "model.safetensors"
    assert a.read_bytes() == b.read_bytes()
    assert _metrics(out) == _metrics(ref_run)
    assert not (out / "resume").exists() and leftovers(disk.root) == []


# --------------------------------------------------------------------------- rosa experiment
def _check_intact(root: Path) -> None:
    """Whatever a failed experiment finished still loads: datasets, checkpoints, run records and results."""
    from rosa.pretrain.dataset import load_vqa

    for meta in root.rglob("meta.json"):
        # The captions and VQA the tiny VLM learns from have their own format.
        if json.loads(meta.read_text())["format"] == "rosa-vqa":
            load_vqa(meta.parent, seed=0, val_fraction=0.1)
        else:
            load_dataset(meta.parent)
    for final in root.rglob("final"):
        assert load_file(str(final / "model.safetensors"))
        json.loads((final / "train_config.json").read_text())
    for records in root.glob("run-records*.json"):
        RunRecords(records)
    for f in root.rglob("*.json"):
        json.loads(f.read_text())


@pytest.mark.slow
def test_experiment_on_a_full_disk_reruns_to_the_same_table(disk, ref_experiment):
    results = disk.root / "results"
    # Less than the whole experiment writes, more than its VLM and first arm: it stops in the middle of its arms.
    disk.fill(int(0.7 * _data_bytes(ref_experiment)))
    r = rosa_subprocess(*EXPERIMENT, "--results", results, env=disk.env())
    _check_stopped_on_a_full_disk(r, disk)
    _check_intact(results)
    assert list((results / "work-tiny" / "runs").glob("*/final"))  # it got past the first arm
    assert not (results / "one-shot-tiny" / "table.md").exists()
    disk.free()
    r = rosa_subprocess(*EXPERIMENT, "--results", results, env=disk.env())
    assert r.code == 0, r.output[-3000:]
    table = (results / "one-shot-tiny" / "table.md").read_text()
    assert table == (ref_experiment / "one-shot-tiny" / "table.md").read_text()
    for ref in (ref_experiment / "work-tiny" / "runs").glob("*/final/model.safetensors"):
        got = results / ref.relative_to(ref_experiment)
        assert got.read_bytes() == ref.read_bytes(), got
    assert leftovers(disk.root) == []
