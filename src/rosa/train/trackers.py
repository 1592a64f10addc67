"""Experiment trackers (tensorboard, wandb, trackio) through accelerate: checked before the run, one tracker run
per rosa run, the run's summary as flat scalars."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

TRACKER_PROJECT = "rosa"
"""The project name runs report under (wandb / trackio project; RUN/tensorboard/rosa for tensorboard)."""
_TRACKER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "trackio": "trackio"}


def check_trackers(names: tuple[str, ...]) -> tuple[str, ...]:
    """The trackers, each importable (a clear error naming the missing package otherwise)."""
    for name in names:
        package = _TRACKER_PACKAGES[name]
        if importlib.util.find_spec(package) is None:
            raise ImportError(
                f"--report-to {name}: the {package!r} package is not installed; "
                f"pip install {package} (or rosa-vla[tracking]), or pick another tracker"
            )
    return names


def tracker_kwargs(run: Path) -> dict[str, dict[str, Any]]:
    # One tracker run per rosa run, named after its directory; wandb keeps its (offline) files in the run.
    return {"wandb": {"name": run.name, "dir": str(run)}, "trackio": {"name": run.name}}


def flat_scalars(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested summary as ``a/b`` keys with int/float/str/bool values (what every tracker's config takes)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat_scalars(v, f"{key}/"))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = json.dumps(v)
    return out
