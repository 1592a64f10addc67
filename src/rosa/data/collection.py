"""What the two collectors (:mod:`rosa.data.episodes` for demos, :mod:`rosa.data.states` for robot states) share.

A collection's *plan* (every config field that fixes its content: the dataset's key and its resume check), the
seeds derived from its base seed (always training-side, never an evaluation episode's), the checks of its output
directory and image size made before anything is written, and the simulator envs each worker process keeps.
The simulator is imported inside the functions that use it: the CLI imports this module at startup (through the
collection configs), and ``rosa --help`` must not load mujoco.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rosa.atomic import to_jsonable
from rosa.core import EVAL_SEED_START


def collection_plan(cfg: Any, kind: str) -> dict[str, Any]:
    """Everything a collection config fixes about its content: all fields but ``out`` and ``workers``."""
    d = to_jsonable(cfg)
    for k in ("out", "workers"):
        d.pop(k)
    if d.get("fold_gripper") is False:  # added later: off, a plan is the one earlier datasets (unfolded) have
        d.pop("fold_gripper")
    if d.get("augment_span") == 1.0:  # added later: at 1.0 a plan is the one earlier datasets have
        d.pop("augment_span")
    d["kind"] = kind
    return d


def check_out_and_size(out: str, image_size: int, what: str) -> None:
    """Checks that need no simulator, done before anything is written: a refused command leaves nothing
    behind that blocks its corrected rerun."""
    from rosa.sim.render import MAX_SIZE, MIN_SIZE, check_size

    try:
        check_size(image_size)
    except ValueError:
        raise ValueError(
            f"{what}: --image-size: expected an integer in [{MIN_SIZE}, {MAX_SIZE}] (square images), "
            f"got {image_size!r}"
        ) from None
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what}: --out {out} is a file; expected a directory (new or resumable)")
    parent = next((p for p in [path, *path.parents] if p.exists()), Path("."))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{what}: --out {out}: {parent} is not writable")


def derive_seed(*parts: int | str) -> int:
    """A training-side seed from a base seed and names/indices (names hashed stably with crc32).

    It is always below :data:`rosa.core.EVAL_SEED_START` (a 30-bit value), so no collected layout
    can ever be an evaluation episode's.
    """
    ints = [zlib.crc32(p.encode()) if isinstance(p, str) else int(p) for p in parts]
    return int(np.random.SeedSequence(ints).generate_state(1)[0] % EVAL_SEED_START)


# One env per (kind, settings) per worker process: building a world costs far more than a reset.
_ENVS: dict[tuple, Any] = {}


def process_env(key: tuple, build: Callable[[], Any]) -> Any:
    """The env this process keeps under ``key``, built by ``build()`` the first time it is asked for."""
    if key not in _ENVS:
        _ENVS[key] = build()
    return _ENVS[key]
