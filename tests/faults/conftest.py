"""Fixtures of the fault tests: small disks that fill up, the ``rosa`` CLI in this process or a subprocess, and
reference outputs of runs that never failed (made once per session and shared by every fault test)."""

from __future__ import annotations

import os
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.faults.disk import SimulatedDisk, TmpfsDisk

REPO = Path(__file__).resolve().parents[2]
TMPFS_BYTES = 160 << 20  # room for the tiny experiment (about 60 MB) and a ballast that fills the rest

# The smallest runs of each command that still write everything a real one does.
DEMOS = ["collect", "demos", "--tasks", "pick_place", "--episodes-per-task", "3", "--image-size", "96"]
STATES = ["collect", "states", "--tasks", "pick_place", "--num-scenes", "3", "--samples-per-scene", "3"]
STATES += ["--image-size", "96"]
# Random init, 6 optimizer steps per epoch; a resumable save at step 2, the final checkpoint at step 4.
TRAIN = ["train", "--preset", "xs", "--max-steps", "4", "--save-every-steps", "2", "--batch-size", "2"]
TRAIN += ["--val-fraction", "0", "--no-progress"]
# The quickest paper experiment at the tiny scale: three one-step arms, two evaluation episodes each.
EXPERIMENT = ["experiment", "one-shot", "--scale", "tiny", "--workers", "1", "--no-progress"]


@dataclass
class Result:
    code: int | None  # None: the command raised (its traceback is in ``output``)
    output: str


def rosa(capsys: pytest.CaptureFixture, *args: object) -> Result:
    """``rosa ARGS`` in this process, through the console script's entry point."""
    from rosa.cli import main

    argv, sys.argv = sys.argv, ["rosa", *map(str, args)]
    code: int | None
    try:
        main()
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else int(e.code is not None)
    except Exception:
        code = None
        print(traceback.format_exc(), file=sys.stderr)
    finally:
        sys.argv = argv
    out = capsys.readouterr()
    return Result(code, out.out + out.err)


# A simulated disk (if the environment names one) is installed before rosa runs.
SUBPROCESS_MAIN = "import tests.faults.disk as d; d.install_from_env(); import rosa.cli as c; c.main()"


def rosa_subprocess(*args: object, env: dict[str, str] | None = None, timeout: float = 600) -> Result:
    """``rosa ARGS`` in a new process (a simulated disk installs itself from ``env``); killed: code -9."""
    r = subprocess.run(
        [sys.executable, "-c", SUBPROCESS_MAIN, *map(str, args)],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return Result(r.returncode, r.stdout + r.stderr)


@pytest.fixture(params=["tmpfs", "simulated"])
def disk(request: pytest.FixtureRequest, tmp_path: Path):
    """A small disk under ``tmp_path``: a real tmpfs where this user may mount one, and always a simulated one."""
    if request.param == "tmpfs":
        try:
            d: TmpfsDisk | SimulatedDisk = TmpfsDisk(tmp_path / "disk", TMPFS_BYTES)
        except (OSError, PermissionError) as e:
            pytest.skip(f"cannot mount a size-limited tmpfs here (needs root or CAP_SYS_ADMIN: {e}); the simulated disk covers the same cases")  # fmt: skip
    else:
        d = SimulatedDisk(tmp_path / "disk")
        d.install()
    try:
        yield d
    finally:
        d.close()


@pytest.fixture(scope="session")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory for the outputs of runs that never failed (each made by the first test that needs it)."""
    return tmp_path_factory.mktemp("reference")


@pytest.fixture(scope="session")
def ref_demos(reference: Path) -> Path:
    out = reference / "demos"
    r = _session_rosa(*DEMOS, "--out", out)
    assert r.code == 0, r.output
    return out


@pytest.fixture(scope="session")
def ref_states(reference: Path) -> Path:
    out = reference / "states"
    r = _session_rosa(*STATES, "--out", out)
    assert r.code == 0, r.output
    return out


@pytest.fixture(scope="session")
def ref_run(reference: Path, ref_demos: Path) -> Path:
    out = reference / "run"
    r = _session_rosa(*TRAIN, "--data", ref_demos, "--out", out)
    assert r.code == 0, r.output
    return out


@pytest.fixture(scope="session")
def ref_experiment(reference: Path) -> Path:
    """The tiny one-shot experiment, uninterrupted, in a subprocess like the killed ones (same thread count)."""
    root = reference / "experiment"
    r = rosa_subprocess(*EXPERIMENT, "--results", root)
    assert r.code == 0, r.output[-3000:]
    return root


def _session_rosa(*args: object) -> Result:
    # capsys is function-scoped; a session fixture captures by hand.
    import contextlib
    import io

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        from rosa.cli import main

        argv, sys.argv = sys.argv, ["rosa", *map(str, args)]
        try:
            main()
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else int(e.code is not None)
        finally:
            sys.argv = argv
    return Result(code, out.getvalue() + err.getvalue())
