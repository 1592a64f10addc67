"""``rosa <verb>``: a thin layer over the stage APIs (built with Typer)."""

from __future__ import annotations

from rosa.cli import collect as _collect  # noqa: F401,E402
from rosa.cli import data as _data  # noqa: F401,E402
from rosa.cli import deploy as _deploy  # noqa: F401,E402
from rosa.cli import evaluation as _evaluation  # noqa: F401,E402
from rosa.cli import experiments as _experiments  # noqa: F401,E402
from rosa.cli import learn as _learn  # noqa: F401,E402
from rosa.cli import lerobot as _lerobot  # noqa: F401,E402
from rosa.cli import robots as _robots  # noqa: F401,E402

# Importing each module attaches its commands to `app`.
from rosa.cli import sim as _sim  # noqa: F401,E402
from rosa.cli import tasks as _tasks  # noqa: F401,E402
from rosa.cli.app import app


def main() -> None:
    app()
