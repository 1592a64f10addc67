"""``--help`` teaches by example, flags show no metavar, the layout uses the width, ``rosa --version``, and
``rosa tasks`` never cuts the names a user copies."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.main import get_command
from typer.testing import CliRunner

import rosa
from rosa.cli import app
from rosa.cli.app import PIPELINE

runner = CliRunner()


def _paths(cmd=None, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command and group of the tree, the root included."""
    cmd = cmd if cmd is not None else get_command(app)
    out = [path]
    for name, sub in getattr(cmd, "commands", {}).items():
        out += _paths(sub, (*path, name))
    return out


PATHS = _paths()


def _help(path: tuple[str, ...], monkeypatch: pytest.MonkeyPatch, columns: int = 120) -> str:
    monkeypatch.setenv("COLUMNS", str(columns))
    r = runner.invoke(app, [*path, "--help"])
    assert r.exit_code == 0, r.output
    return r.output


def test_the_tree_is_walked() -> None:
    assert ("train",) in PATHS and ("sim", "render") in PATHS and ("experiment", "confirmatory") in PATHS
    assert len(PATHS) > 25


@pytest.mark.parametrize("path", PATHS, ids=[" ".join(p) or "rosa" for p in PATHS])
def test_every_help_has_an_example_and_no_bool_metavar(path, monkeypatch) -> None:
    text = _help(path, monkeypatch)
    assert "Example" in text, text
    assert "<bool>" not in text, text
    # The example runs the command it documents.
    assert f"rosa {' '.join(path)}".strip() in text.split("Example", 1)[1], text


def test_train_help_wraps_at_the_terminal_width_not_at_30_columns() -> None:
    # A real process: CliRunner pins click's width at 80 columns.
    rosa_script = Path(sys.executable).with_name("rosa")
    if not rosa_script.is_file():
        pytest.skip("the rosa console script is not installed beside this Python")
    env = {**os.environ, "COLUMNS": "120"}
    text = subprocess.run(
        [str(rosa_script), "train", "--help"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 120
    assert any("Run directory (rerun the same command to resume a killed run)." in line for line in lines)
    out = next(line for line in lines if line.lstrip().startswith("--out "))
    assert out.index("Run directory") <= 34  # the option column stays narrow...
    assert (
        max(len(line) for line in lines if line.startswith(" " * 30)) > 100
    )  # ...and the help uses the width


def test_flags_show_no_metavar(monkeypatch) -> None:
    text = _help(("train",), monkeypatch)
    assert re.search(r"^\s+--help\s+Show this message", text, re.M)
    assert re.search(r"^\s+--lora / --no-lora\s+Train LoRA", text, re.M)


def test_top_level_commands_are_listed_in_pipeline_order(monkeypatch) -> None:
    text = _help((), monkeypatch).split("Commands:", 1)[1]
    listed = [m.group(1) for m in re.finditer(r"^  (\S+)\s", text, re.M) if m.group(1) in PIPELINE]
    assert listed == [n for n in PIPELINE if n in listed] and len(listed) == len(PIPELINE)
    assert listed.index("sim") < listed.index("collect") < listed.index("train") < listed.index("eval")


@pytest.mark.parametrize("cmd", ["render", "expert"])
def test_sim_help_explains_variation_and_variant(cmd, monkeypatch) -> None:
    text = " ".join(_help(("sim", cmd), monkeypatch).split())
    variation = text.split("--variation <str>", 1)[1].split("--split", 1)[0]
    variant = text.split("--variant <str>", 1)[1][:200]
    assert "rosa tasks" in variation and "random one per episode" in variation
    assert "--split unseen" in variant and "held-out" in variant


def test_version() -> None:
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"rosa {rosa.__version__}"


# --------------------------------------------------------------------------- rosa tasks


def test_tasks_at_80_columns_prints_every_name_and_gym_id_in_full(monkeypatch) -> None:
    from rosa.sim import gym_id, list_tasks

    monkeypatch.setenv("COLUMNS", "80")
    r = runner.invoke(app, ["tasks"])
    assert r.exit_code == 0, r.output
    words = set(re.split(r"[\s,():;]+", r.output))
    for name in [*list_tasks(), *list_tasks("scene")]:
        assert name in words, name
    for name in list_tasks():
        assert gym_id(name) in words, gym_id(name)
    assert "…" not in r.output and max(len(line) for line in r.output.splitlines()) <= 80


def test_a_long_variation_list_is_summarised_and_listed_in_full_on_request(monkeypatch) -> None:
    from rosa.sim import list_tasks

    monkeypatch.setenv("COLUMNS", "80")
    variations = list_tasks()["push_buttons"]
    assert len(variations) > 20
    overview = runner.invoke(app, ["tasks"]).output
    assert f"{len(variations)} variations" in overview and "rosa tasks push_buttons" in " ".join(
        overview.split()
    )
    assert variations[-1] not in re.split(r"[\s,]+", overview)
    full = runner.invoke(app, ["tasks", "push_buttons"])
    assert full.exit_code == 0
    assert set(variations) <= set(re.split(r"[\s,:]+", full.output))


def test_tasks_with_an_unknown_name_is_refused() -> None:
    r = runner.invoke(app, ["tasks", "nope"])
    assert r.exit_code == 2 and "unknown task 'nope'" in r.output


def test_the_experiment_commands_and_their_help_come_from_the_table() -> None:
    from rosa.experiments.registry import EXPERIMENTS

    group = get_command(app).commands["experiment"]
    assert set(group.commands) == {e.name for e in EXPERIMENTS} | {"all"}
    for e in EXPERIMENTS:
        assert group.commands[e.name].help == e.help
    # `all` is listed after the tables it runs, the studies run on their own after it.
    names = list(group.commands)
    assert names.index("all") == sum(e.in_all for e in EXPERIMENTS)


def test_the_command_tree_loads_no_heavy_package():
    """`rosa --help` builds every command; the heavy packages (and the optional Meta-World) wait until a command
    runs, so help and bad-flag errors come in about a second. Checked in a fresh interpreter."""
    heavy = ("torch", "transformers", "mujoco", "datasets", "metaworld", "matplotlib")
    code = (
        "import sys\n"
        "from typer.main import get_command\n"
        "from rosa.cli import app\n"
        "get_command(app)\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_a_command_that_needs_no_model_loads_no_model_library_and_the_bars_stay_off():
    """`rosa tasks` (like the collectors) needs neither torch nor transformers, and importing transformers costs
    seconds on every call; the root still turns the libraries' own progress bars off for when they come."""
    code = (
        "import sys\n"
        "from rosa.cli import main\n"
        "sys.argv = ['rosa', 'tasks']\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as e:\n"
        "    assert not e.code, e.code\n"
        "print('LOADED', sorted(m for m in ('torch', 'transformers') if m in sys.modules))\n"
        "import transformers\n"
        "print('BARS', transformers.utils.logging.is_progress_bar_enabled())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "HF_HUB_DISABLE_PROGRESS_BARS"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith(("LOADED", "BARS"))]
    assert lines == ["LOADED []", "BARS False"], r.stdout[-2000:]
