"""``rosa <verb>``: a thin layer over the stage APIs (built with Typer)."""

from __future__ import annotations

from rosa.cli import data as _data  # noqa: F401,E402
from rosa.cli import deploy as _deploy  # noqa: F401,E402
from rosa.cli import evaluation as _evaluation  # noqa: F401,E402
from rosa.cli import experiments as _experiments  # noqa: F401,E402
from rosa.cli import learn as _learn  # noqa: F401,E402

# Importing each module attaches its commands to `app`.
from rosa.cli import sim as _sim  # noqa: F401,E402
from rosa.cli.app import app


def main() -> None:
    _quiet_library_bars()
    app()


def _quiet_library_bars() -> None:
    """Our stages draw their own progress bars; the libraries' per-save/per-load bars only add noise."""
    import os

    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    os.environ.setdefault("TRANSFORMERS_NO_ADVISORY_WARNINGS", "1")
    try:
        import datasets
        import transformers

        datasets.disable_progress_bars()
        transformers.utils.logging.disable_progress_bar()
    except ImportError:  # optional at this point; the commands that need them import them anyway
        pass
