"""rosa.provenance: provenance names the code a process loaded."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from types import SimpleNamespace

import pytest

from rosa import provenance as prov


@pytest.fixture
def fake_git(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """``git`` as a dict: HEAD and the porcelain status the fake subprocess reports."""
    repo = {"head": "a" * 40, "status": ""}

    def run(cmd: list[str], **_: object) -> SimpleNamespace:
        if cmd[0] != "git":
            return SimpleNamespace(returncode=1, stdout="")
        return SimpleNamespace(returncode=0, stdout=repo["head"] if "rev-parse" in cmd else repo["status"])

    monkeypatch.setattr(subprocess, "run", run)
    prov.git_commit.cache_clear()
    prov._mesa_version.cache_clear()
    yield repo
    prov.git_commit.cache_clear()  # later tests read the real tree and packages
    prov._mesa_version.cache_clear()


def test_a_commit_made_while_a_job_runs_is_not_credited_to_it(fake_git: dict[str, str]) -> None:
    assert prov.provenance()["git_commit"] == "a" * 40
    fake_git["head"], fake_git["status"] = "b" * 40, " M src/rosa/prov.py"
    assert prov.provenance()["git_commit"] == "a" * 40


def test_a_dirty_tree_is_marked(fake_git: dict[str, str]) -> None:
    fake_git["status"] = " M src/rosa/prov.py"
    assert prov.git_commit() == "a" * 40 + "-dirty"


def test_outside_git_the_commit_is_unknown(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*_: object, **__: object) -> None:
        raise subprocess.CalledProcessError(128, "git")

    monkeypatch.setattr(subprocess, "run", fail)
    prov.git_commit.cache_clear()
    try:
        assert prov.git_commit() == "unknown"
    finally:
        prov.git_commit.cache_clear()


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
    prov.git_commit.cache_clear()
    prov._mesa_version.cache_clear()
    try:
        assert prov.provenance().get("mesa_version") == expected
    finally:
        prov.git_commit.cache_clear()
        prov._mesa_version.cache_clear()
