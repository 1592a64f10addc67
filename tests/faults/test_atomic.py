"""rosa.atomic on a full disk and under kill -9: the target keeps its old content, no temp copy survives a failed
write, the error names the target, and a directory moved aside by a kill is put back."""

from __future__ import annotations

import errno
import json
import multiprocessing as mp
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import typer

from rosa.atomic import (
    DiskFullError,
    atomic_dir,
    atomic_write_bytes,
    atomic_write_json,
    find_disk_full,
    names_disk_full,
)
from rosa.faults import FAULT_ENV
from tests.faults.disk import SimulatedDisk, leftovers

MESSAGE = "no space left on device (disk full); free space and rerun, finished work is kept"


@pytest.fixture
def full(tmp_path):
    d = SimulatedDisk(tmp_path / "disk")
    d.install()
    yield d
    d.close()


def test_a_file_write_on_a_full_disk_keeps_the_old_file_and_names_it(full):
    path = full.root / "results.json"
    atomic_write_json(path, {"v": 1})
    full.fill(10)
    with pytest.raises(DiskFullError) as e:
        atomic_write_json(path, {"v": 2, "pad": "x" * 100})
    assert str(e.value) == f"{path}: {MESSAGE}" and e.value.errno == errno.ENOSPC
    assert path.read_text() == '{\n  "v": 1\n}\n' and leftovers(full.root) == []


def test_a_directory_write_on_a_full_disk_keeps_the_old_directory(full):
    path = full.root / "ckpt"
    with atomic_dir(path) as tmp:
        (tmp / "w.bin").write_bytes(b"old")
    full.fill(1000)
    with pytest.raises(DiskFullError, match=f"^{path}: no space left") as e, atomic_dir(path) as tmp:
        (tmp / "w.bin").write_bytes(b"new" * 1000)
    assert isinstance(e.value.__cause__, OSError)
    assert (path / "w.bin").read_bytes() == b"old" and leftovers(full.root) == []


def test_disk_full_is_found_however_a_library_reports_it():
    def chained(inner: BaseException) -> BaseException:
        try:
            try:
                raise inner
            except Exception:
                raise ValueError("writing the dataset failed")  # noqa: B904 (chained implicitly, as libraries do)
        except ValueError as e:
            return e

    assert find_disk_full(OSError(errno.ENOSPC, "No space left on device", "/d/f")).filename == "/d/f"
    assert find_disk_full(OSError(errno.EDQUOT, "Disk quota exceeded")) is not None
    # safetensors (Rust) and pyarrow raise no OSError with errno set
    assert find_disk_full(RuntimeError("I/O error: No space left on device (os error 28)")) is not None
    assert find_disk_full(chained(OSError(errno.ENOSPC, "No space left on device"))) is not None
    assert find_disk_full(OSError(errno.EACCES, "Permission denied")) is None
    assert find_disk_full(chained(KeyError("x"))) is None and find_disk_full(None) is None


def test_names_disk_full_names_what_an_append_writes(tmp_path):
    log = tmp_path / "metrics.jsonl"
    with pytest.raises(DiskFullError, match=f"^{log}: no space left"), names_disk_full(log):
        raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(KeyError), names_disk_full(log):
        raise KeyError("not a disk error")


def _raise_full(_: int) -> None:
    raise DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/data/demos/shards/unit-000001")


def test_disk_full_comes_back_whole_from_a_worker_process():
    e = pickle.loads(pickle.dumps(DiskFullError(errno.ENOSPC, "x", "/a/b")))
    assert type(e) is DiskFullError and str(e) == f"/a/b: {MESSAGE}"
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ctx.Pool(1) as pool, pytest.raises(DiskFullError, match="unit-000001: no space left"):
        pool.map(_raise_full, [0])


def test_a_full_disk_is_no_refusal_so_a_commands_outputs_are_kept(tmp_path):
    """A command that turns an OSError into ``fail`` (exit 2, which removes the outputs a refused command created)
    stops on a full disk with exit 1 and keeps them: they are finished or resumable work."""
    from typer.testing import CliRunner

    from rosa.cli.app import DISK_FULL, _PipelineGroup, fail
    from rosa.cli.cleanup import cleans_up

    out = tmp_path / "new" / "run"
    app = typer.Typer(cls=_PipelineGroup)

    @app.command()
    @cleans_up("out")
    def work(out: Path = typer.Option(...)) -> None:
        (out / "resume").mkdir(parents=True)
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as e:
            fail(str(e))

    @app.command()
    def other() -> None:
        pass

    r = CliRunner().invoke(app, ["work", "--out", str(out)])
    assert r.exit_code == DISK_FULL == 1 and (out / "resume").is_dir()
    assert f"error: {MESSAGE}" in r.output and "Traceback" not in r.output


_SWAP = """
import sys
from rosa.atomic import atomic_dir

with atomic_dir(sys.argv[1]) as tmp:
    (tmp / "state").write_text("new")
"""


def test_a_kill_between_the_renames_of_a_replace_is_undone(tmp_path):
    path = tmp_path / "run" / "resume"
    with atomic_dir(path) as tmp:
        (tmp / "state").write_text("old")
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_SWAP), str(path)],
        env={**os.environ, FAULT_ENV: "swap:run/resume"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == -9, r.stderr[-2000:]
    assert not path.exists() and (path.parent / ".resume.old" / "state").read_text() == "old"
    from rosa.atomic import restore_interrupted

    restore_interrupted(path)  # what the trainer and the collection writer do first
    assert (path / "state").read_text() == "old"
    with atomic_dir(path) as tmp:
        (tmp / "state").write_text("newer")
    assert (path / "state").read_text() == "newer" and not (path.parent / ".resume.old").exists()


def test_a_failed_write_leaves_nothing_behind(full):
    # Not even its partial copy, which on a real disk would hold the space that a rerun needs.
    full.fill(5000)
    with pytest.raises(DiskFullError):
        atomic_write_bytes(full.root / "big.bin", b"x" * 10_000)
    assert not list(full.root.iterdir())


def test_a_rerun_of_a_training_run_removes_only_its_own_temp_copies(tmp_path):
    from rosa.train import TrainConfig
    from rosa.train.run_dir import prepare_run_dir

    run = tmp_path / "run"
    cfg = TrainConfig(data=("d",), out=str(run))
    (run / ".final.k2j4.tmp").mkdir(parents=True)  # a checkpoint a kill stopped before its rename
    (run / ".train_config.json.x8s1.tmp").write_text("{")
    (run / "train_config.json").write_text(json.dumps({"config": cfg.to_dict()}))
    (run / ".resume.old").mkdir()  # a resume save killed between its two renames
    (run / ".resume.old" / "trainer_state.json").write_text("{}")
    (run / ".data.a1b2.tmp").mkdir()  # the pretrain stage keeps its data in the run (foreign_ok)
    (run / ".curves.png.z9.tmp").write_text("")  # a `rosa plot` of the run, perhaps writing right now
    prepare_run_dir(run, cfg, overwrite=False, foreign_ok=("data",))
    assert sorted(p.name for p in run.iterdir()) == [".curves.png.z9.tmp", "resume", "train_config.json"]
    assert (run / "resume" / "trainer_state.json").is_file()
