"""Dataset storage: round trips, meta.json, errors, sharded + resumable collection."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from rosa.core import Bounds
from rosa.data.store import (
    DatasetError,
    ShardedWriter,
    bounds_of,
    load_dataset,
    read_meta,
    run_units,
    sample_from_row,
    target_array,
    write_dataset,
)
from tests.data.helpers import make_samples


def test_round_trip_and_meta(tmp_path) -> None:
    samples = make_samples(10) + make_samples(3, kind="state", seed=1)
    out = write_dataset(samples, tmp_path / "ds", {"seeds": {"base": 7}, "camera": None})
    ds = load_dataset(out)
    assert len(ds) == 13
    for i in (0, 5, 12):
        back = sample_from_row(ds[i])
        np.testing.assert_array_equal(back.image, samples[i].image)
        np.testing.assert_array_equal(back.target, samples[i].target)
        assert (back.instruction, back.kind, back.task, back.episode, back.step, back.scene) == (
            samples[i].instruction,
            samples[i].kind,
            samples[i].task,
            samples[i].episode,
            samples[i].step,
            samples[i].scene,
        )
    meta = read_meta(out)
    assert meta["counts"]["by_kind"] == {"action": 10, "state": 3}
    assert meta["counts"]["by_kind_task"]["action"] == {"pick_cube": 10}
    assert meta["seeds"] == {"base": 7}
    assert {"rosa_version", "git_commit", "cpu", "torch_version", "mujoco_version"} <= set(meta["provenance"])
    b = bounds_of(out)
    t = np.stack([s.target for s in samples])
    np.testing.assert_allclose(b.low[:3], t[:, :3].min(axis=0), atol=1e-6)
    assert b == Bounds.fit(t, source="ds")
    np.testing.assert_array_equal(target_array(ds), t)


def test_not_a_dataset_errors(tmp_path) -> None:
    with pytest.raises(DatasetError, match="not a directory"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="not a rosa dataset: missing meta.json"):
        load_dataset(tmp_path / "empty")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "meta.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(DatasetError, match="format 'something-else'"):
        read_meta(foreign)
    (foreign / "meta.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        read_meta(foreign)
    out = write_dataset(make_samples(3), tmp_path / "ok")
    meta = json.loads((out / "meta.json").read_text())
    meta["counts"]["num_samples"] = 99
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="says 99 samples"):
        load_dataset(out)
    import shutil

    shutil.rmtree(out / "data")
    with pytest.raises(DatasetError, match="missing data/"):
        load_dataset(out)


@dataclass(frozen=True)
class _Unit:
    index: int
    seed: int


def _work(unit: _Unit):
    # Unit 2 yields nothing (like a dropped expert episode); others a few samples from their own seed.
    samples = [] if unit.index == 2 else make_samples(3, seed=unit.seed)
    return samples, {"index": unit.index, "kept": bool(samples)}


class _Boom(RuntimeError):
    pass


def _work_crashing_after(n_ok: int):
    calls = {"n": 0}

    def work(unit: _Unit):
        if calls["n"] >= n_ok:
            raise _Boom("killed")
        calls["n"] += 1
        return _work(unit)

    return work


def _collect(out, work, plan=None) -> ShardedWriter:
    units = [_Unit(i, 100 + i) for i in range(6)]
    w = ShardedWriter(out, plan or {"what": "test", "n": 6}, len(units))
    run_units(w, units, work, workers=1, progress=False)
    w.finalize({"collection": {"units": w.unit_infos()}})
    return w


def _same_dataset(a, b) -> None:
    da, db = load_dataset(a), load_dataset(b)
    assert len(da) == len(db)
    assert da.data.table.equals(db.data.table)  # images (PNG bytes), targets and all metadata columns


def test_kill_and_resume_equals_uninterrupted(tmp_path) -> None:
    _collect(tmp_path / "full", _work)
    out = tmp_path / "resumed"
    units = [_Unit(i, 100 + i) for i in range(6)]
    w = ShardedWriter(out, {"what": "test", "n": 6}, len(units))
    with pytest.raises(_Boom):
        run_units(w, units, _work_crashing_after(3), workers=1, progress=False)
    assert w.done() == {0, 1, 2}
    with pytest.raises(DatasetError, match="unfinished collection"):
        load_dataset(out)
    # A half-written shard left by a kill is a hidden temp dir: ignored and cleaned on restart.
    (out / "shards" / ".unit-000003.abc.tmp").mkdir()
    w2 = ShardedWriter(out, {"what": "test", "n": 6}, len(units))
    assert w2.pending() == [3, 4, 5]
    assert not (out / "shards" / ".unit-000003.abc.tmp").exists()
    ran = run_units(w2, units, _work, workers=1, progress=False)
    assert ran == 3
    w2.finalize({"collection": {"units": w2.unit_infos()}})
    _same_dataset(tmp_path / "full", out)
    assert read_meta(out)["collection"] == read_meta(tmp_path / "full")["collection"]
    assert read_meta(out)["counts"]["num_samples"] == 15
    assert not (out / "shards").exists()
    # Rerunning a finished collection does nothing; a different config is refused.
    w3 = ShardedWriter(out, {"what": "test", "n": 6}, 6)
    assert w3.complete and w3.pending() == []
    with pytest.raises(DatasetError, match=r"different config \(differs in \['n'\]\)"):
        ShardedWriter(out, {"what": "test", "n": 7}, 7)


def test_resume_refuses_other_config_and_foreign_dirs(tmp_path) -> None:
    out = tmp_path / "c"
    units = [_Unit(i, i) for i in range(6)]
    w = ShardedWriter(out, {"seed": 1}, 6)
    with pytest.raises(_Boom):
        run_units(w, units, _work_crashing_after(1), progress=False)
    with pytest.raises(DatasetError, match="unfinished collection with a different config"):
        ShardedWriter(out, {"seed": 2}, 6)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("hi")
    with pytest.raises(DatasetError, match="not empty and is not a rosa collection"):
        ShardedWriter(other, {"seed": 1}, 6)


def test_workers_are_spawned_once_this_process_has_rendered_even_after_closing() -> None:
    # A worker forked after EGL initialised hung at its first render, with every renderer already closed.
    import subprocess
    import sys

    code = (
        "import multiprocessing as mp\n"
        "from rosa.data.store import _start_method\n"
        "from rosa.sim import make_env\n"
        "before = _start_method()\n"
        "env = make_env('open_drawer', image_size=96)\n"
        "env.reset(seed=0)\n"
        "env.close()\n"
        "print(before, _start_method(), 'fork' in mp.get_all_start_methods())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    before, after, has_fork = out.stdout.split()[-3:]
    assert after == "spawn"
    assert before == ("fork" if has_fork == "True" else "spawn")
