"""rosa.io: provenance names the code a process loaded; a worker dies with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from rosa import io


@pytest.fixture
def fake_git(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """``git`` as a dict: HEAD and the porcelain status the fake subprocess reports."""
    repo = {"head": "a" * 40, "status": ""}

    def run(cmd: list[str], **_: object) -> SimpleNamespace:
        if cmd[0] != "git":
            return SimpleNamespace(returncode=1, stdout="")
        return SimpleNamespace(returncode=0, stdout=repo["head"] if "rev-parse" in cmd else repo["status"])

    monkeypatch.setattr(subprocess, "run", run)
    io.git_commit.cache_clear()
    io._mesa_version.cache_clear()
    yield repo
    io.git_commit.cache_clear()  # later tests read the real tree and packages
    io._mesa_version.cache_clear()


def test_a_commit_made_while_a_job_runs_is_not_credited_to_it(fake_git: dict[str, str]) -> None:
    assert io.provenance()["git_commit"] == "a" * 40
    fake_git["head"], fake_git["status"] = "b" * 40, " M src/rosa/io.py"
    assert io.provenance()["git_commit"] == "a" * 40


def test_a_dirty_tree_is_marked(fake_git: dict[str, str]) -> None:
    fake_git["status"] = " M src/rosa/io.py"
    assert io.git_commit() == "a" * 40 + "-dirty"


def test_outside_git_the_commit_is_unknown(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*_: object, **__: object) -> None:
        raise subprocess.CalledProcessError(128, "git")

    monkeypatch.setattr(subprocess, "run", fail)
    io.git_commit.cache_clear()
    try:
        assert io.git_commit() == "unknown"
    finally:
        io.git_commit.cache_clear()


@pytest.mark.parametrize(("dpkg", "expected"), [("22.3.6-1+deb12u1", "22.3.6-1+deb12u1"), (None, None)])
def test_the_mesa_package_is_recorded_where_dpkg_knows_it(
    monkeypatch: pytest.MonkeyPatch, dpkg: str | None, expected: str | None
) -> None:
    def run(cmd: list[str], **_: object) -> SimpleNamespace:
        if cmd[0] == "dpkg-query":
            if dpkg is None:
                raise FileNotFoundError("dpkg-query")  # not a Debian system
            return SimpleNamespace(returncode=0, stdout=dpkg)
        return SimpleNamespace(returncode=0, stdout="a" * 40 if "rev-parse" in cmd else "")

    monkeypatch.setattr(subprocess, "run", run)
    io.git_commit.cache_clear()
    io._mesa_version.cache_clear()
    try:
        assert io.provenance().get("mesa_version") == expected
    finally:
        io.git_commit.cache_clear()
        io._mesa_version.cache_clear()


def _alive(pid: int) -> bool:
    """Running (a zombie that no init has reaped yet is dead)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in status


_ORPHAN_SCRIPT = """
import multiprocessing as mp, os, sys, time
from rosa.io import die_with_parent

def child(parent):
    die_with_parent(parent)
    print(os.getpid(), flush=True)  # only once armed: the test kills the parent after reading this
    time.sleep(120)

if __name__ == "__main__":
    mp.get_context("spawn").Process(target=child, args=(os.getpid(),)).start()
    time.sleep(120)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_dies_with_a_killed_parent(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert _alive(child)  # while its parent is
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    for _ in range(100):
        if not _alive(child):
            return
        time.sleep(0.1)
    os.kill(child, signal.SIGKILL)
    pytest.fail("the worker outlived its killed parent")
