"""A refused command leaves the folder as it found it: what it created from nothing is removed, and what existed
before (a half-finished run's resume state) is never touched. rosa.cli.cleanup holds the rule."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest
import typer
from typer.main import get_command
from typer.testing import CliRunner

from rosa.cli import app, cleanup
from rosa.cli.cleanup import removed_if_refused
from rosa.experiments.registry import EXPERIMENTS

runner = CliRunner()

# Each runs in a folder holding HALF (a half-finished run with resume state), EMPTY (an empty directory) and
# MISSING paths only; every invocation must be refused (exit 2) and leave every file and directory as it was.
HALF, EMPTY = "runs/half", "existing/empty"
CASES: list[tuple[str, list[str]]] = [
    ("eval-missing-policy", ["eval", "--policy", "runs/missing", "--tasks", "pick_place"]),
    (
        "eval-missing-policy-into-empty-out",
        ["eval", "--policy", "runs/missing", "--tasks", "pick_place", "--out", EMPTY],
    ),
    ("eval-half-finished-run", ["eval", "--policy", HALF, "--tasks", "pick_place"]),
    ("eval-unknown-task", ["eval", "--policy", "oracle", "--tasks", "nope", "--out", "results/oracle"]),
    ("eval-oracle-without-out", ["eval", "--policy", "oracle", "--tasks", "pick_place"]),
    ("train-missing-data", ["train", "--data", "missing", "--out", "runs/new"]),
    ("train-missing-data-deep-out", ["train", "--data", "missing", "--out", "a/b/c/run"]),
    ("train-rerun-of-half-finished", ["train", "--data", "missing", "--out", HALF]),
    ("train-into-empty-dir", ["train", "--data", "missing", "--out", EMPTY]),
    ("pretrain-unknown-task", ["pretrain", "--out", "runs/vlm", "--tasks", "nope"]),
    ("demo-unknown-task", ["demo", "--out", "outputs/demo", "--tasks", "nope"]),
    ("collect-demos-unknown-task", ["collect", "demos", "--tasks", "nope", "--out", "data/demos"]),
    ("collect-states-unknown-scenes", ["collect", "states", "--scenes", "nope", "--out", "data/states"]),
    ("collect-states-bad-margin", ["collect", "states", "--workspace-margin", "x", "--out", "data/states"]),
    ("collect-robot-states-unknown-robot", ["collect", "robot-states", "--robot", "nope", "--out", "data/r"]),
    ("collect-robot-states-no-out", ["collect", "robot-states", "--robot", "sim"]),
    ("sim-render-unknown-task", ["sim", "render", "--task", "nope", "--out", "img/scene.png"]),
    (
        "sim-render-unknown-variation",
        ["sim", "render", "--task", "pick_place", "--variation", "x", "--out", "i/s.png"],
    ),
    ("sim-expert-scene", ["sim", "expert", "--task", "clutter", "--video", "videos/x.mp4"]),
    ("sim-expert-held-out-on-train", ["sim", "expert", "--task", "pick_place", "--variant", "unseen_object"]),
    ("data-mix-missing", ["data", "mix", "--actions", "a", "--states", "s", "--out", "data/mixed"]),
    ("data-export-llava-missing", ["data", "export-llava", "missing", "--out", "exports/llava"]),
    ("data-export-lerobot-missing", ["data", "export-lerobot", "missing", "--out", "exports/lerobot"]),
    ("data-import-lerobot-missing", ["data", "import-lerobot", "missing", "--out", "data/real"]),
    ("data-show-missing", ["data", "show", "missing"]),
    ("data-show-missing-out", ["data", "show", "missing", "--out", "sheets/s.png"]),
    ("plot-missing", ["plot", "missing", "--out", "figs/curves.png"]),
    ("plot-no-records-yet", ["plot", HALF]),
    *[(f"experiment-{e.name}-unknown-scale", ["experiment", e.name, "--scale", "nope"]) for e in EXPERIMENTS],
    ("experiment-bad-rungs", ["experiment", "data-scale", "--rungs", "x"]),
    ("experiment-all-unknown-scale", ["experiment", "all", "--scale", "nope", "--results", "res/all"]),
    ("run-missing-policy", ["run", "--robot", "sim", "--policy", "missing", "--log", "logs/run.json"]),
    ("tasks-unknown", ["tasks", "nope"]),
]


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its bytes (None for a directory)."""
    return {str(p.relative_to(root)): None if p.is_dir() else p.read_bytes() for p in sorted(root.rglob("*"))}


def _folder(root: Path) -> None:
    half = root / HALF
    (half / "resume").mkdir(parents=True)
    (half / "resume" / "state.bin").write_bytes(b"optimizer, scheduler, RNG")
    (half / "metrics.jsonl").write_text("")  # a run killed before its first logged step
    (half / "train_config.json").write_text('{"config": {"epochs": 99}}\n')
    (root / EMPTY).mkdir(parents=True)


def test_the_table_covers_every_command_that_writes() -> None:
    invoked = [tuple(itertools.takewhile(lambda a: not a.startswith("-"), args)) for _, args in CASES]
    for path, _ in _writers():
        assert any(c[: len(path)] == path for c in invoked), f"no failure case for rosa {' '.join(path)}"


@pytest.mark.parametrize(("name", "args"), CASES, ids=[c[0] for c in CASES])
def test_a_refused_command_leaves_the_folder_unchanged(tmp_path, monkeypatch, name, args) -> None:
    _folder(tmp_path)
    monkeypatch.chdir(tmp_path)
    before = _tree(tmp_path)
    r = runner.invoke(app, args)
    assert r.exit_code == 2, (name, r.output)
    assert "Traceback" not in r.output, r.output
    assert _tree(tmp_path) == before, name


def _writers() -> list[tuple[tuple[str, ...], object]]:
    """(command path, click command) of every command with an output-path parameter."""
    out_names = {"out", "video", "log", "results"}

    def walk(cmd, path: tuple[str, ...]):
        for name, sub in getattr(cmd, "commands", {}).items():
            yield from walk(sub, (*path, name))
        if not hasattr(cmd, "commands") and {p.name for p in cmd.params} & out_names:
            yield path, cmd

    return list(walk(get_command(app), ()))


# Commands whose output path is only known in their body, which they guard with removed_if_refused themselves.
GUARDED_INLINE = {("eval",), ("data", "show")}


def test_every_command_that_writes_declares_its_outputs() -> None:
    writers = _writers()
    assert len(writers) >= 20
    for path, cmd in writers:
        if path in GUARDED_INLINE:
            continue
        declared = getattr(cmd.callback, "outputs", None)
        assert declared, f"rosa {' '.join(path)}: decorate it with rosa.cli.cleanup.cleans_up"
        assert set(declared) <= {p.name for p in cmd.params}, path


# --------------------------------------------------------------------------- the rule itself


def _refuse() -> None:
    raise typer.Exit(code=2)


def test_the_output_and_the_parents_made_for_it_go(tmp_path) -> None:
    (tmp_path / "a").mkdir()
    with pytest.raises(typer.Exit), removed_if_refused(tmp_path / "a" / "b" / "c"):
        (tmp_path / "a" / "b" / "c" / "resume").mkdir(parents=True)
        _refuse()
    assert (tmp_path / "a").is_dir() and not (tmp_path / "a" / "b").exists()


def test_a_created_parent_that_another_command_writes_into_is_kept(tmp_path) -> None:
    with pytest.raises(typer.Exit), removed_if_refused(tmp_path / "data" / "states"):
        (tmp_path / "data" / "states").mkdir(parents=True)
        (tmp_path / "data" / "demos").mkdir()  # a collection started beside this one
        _refuse()
    assert (tmp_path / "data" / "demos").is_dir() and not (tmp_path / "data" / "states").exists()


def test_an_existing_directory_keeps_what_the_command_added(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(typer.Exit), removed_if_refused(run):
        (run / "new.json").write_text("{}")
        _refuse()
    assert (run / "new.json").is_file()


@pytest.mark.parametrize(
    "end",
    [KeyboardInterrupt(), RuntimeError("a crash"), typer.Exit(code=1), typer.Exit(code=0)],
    ids=["interrupted", "crashed", "exit-1", "success"],
)
def test_anything_but_a_refusal_keeps_what_was_made(tmp_path, end) -> None:
    out = tmp_path / "out"
    with pytest.raises(type(end)), removed_if_refused(out):
        (out / "resume").mkdir(parents=True)
        raise end
    assert (out / "resume").is_dir()


def test_a_refusal_after_long_work_keeps_it(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(cleanup, "KEEP_AFTER_S", 0.0)
    out = tmp_path / "out"
    with pytest.raises(typer.Exit), removed_if_refused(out):
        out.mkdir()
        _refuse()
    assert out.is_dir()


def test_a_refused_file_output_is_removed_and_none_is_skipped(tmp_path) -> None:
    png = tmp_path / "x.png"
    with pytest.raises(typer.BadParameter), removed_if_refused(None, png):
        png.write_bytes(b"png")
        raise typer.BadParameter("bad")  # a usage error raised in a command's body exits 2 as well
    assert not os.path.lexists(png)
