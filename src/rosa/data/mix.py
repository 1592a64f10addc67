"""Mixing expert-action and robot-state data at a fixed ratio (paper Sec. 3.3: states : actions = 1 : 4).

One rule, used both here and by the trainer when it mixes on the fly (:func:`select_state_indices`):

* number of state samples ``k = round_half_up(ratio * n_actions)`` -- so ``ratio=0.25`` is the paper's 1:4;
* the ``k`` are drawn **without replacement** from the state dataset by ``numpy.random.default_rng(seed)``
  and returned sorted; asking for more than the state dataset holds is an error (silently repeating states
  would change the effective ratio of distinct samples).

The mixed dataset is the action samples in their order followed by the chosen state samples in index
order; training shuffles.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import datasets
import numpy as np

from rosa.data.store import DatasetError, load_dataset, read_meta, save_dataset


def n_state_samples(n_actions: int, ratio: float) -> int:
    """``round_half_up(ratio * n_actions)``, the number of state samples mixed into ``n_actions`` actions."""
    _check_ratio(ratio)
    if n_actions < 0:
        raise ValueError(f"n_actions must be >= 0, got {n_actions}")
    return int(math.floor(ratio * n_actions + 0.5 + 1e-9))


def select_state_indices(n_actions: int, n_states: int, ratio: float, seed: int = 0) -> np.ndarray:
    """Sorted int64 indices into the state dataset: ``n_state_samples(n_actions, ratio)`` of them, no repeats."""
    k = n_state_samples(n_actions, ratio)
    if k > n_states:
        raise ValueError(
            f"mix: ratio {ratio} of {n_actions} action samples needs {k} state samples, but the state dataset "
            f"holds only {n_states}; collect more states or lower the ratio"
        )
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_states, size=k, replace=False)).astype(np.int64)


def _check_ratio(ratio: float) -> None:
    if not (isinstance(ratio, (int, float)) and math.isfinite(ratio) and 0.0 <= ratio <= 1.0):
        raise ValueError(f"mix: ratio must be a number in [0, 1] (states per action sample), got {ratio!r}")


def _check_kind(ds: datasets.Dataset, kind: str, what: str) -> None:
    kinds = set(ds["kind"]) if len(ds) else set()
    if kinds - {kind}:
        raise ValueError(f"mix: {what} must hold only {kind!r} samples, found {sorted(kinds)}")


def mix(
    actions_ds: datasets.Dataset, states_ds: datasets.Dataset, ratio: float = 0.25, seed: int = 0
) -> tuple[datasets.Dataset, np.ndarray]:
    """Action samples plus ``round(ratio * len(actions_ds))`` state samples; returns (mixed, state indices)."""
    _check_ratio(ratio)
    _check_kind(actions_ds, "action", "the actions dataset")
    _check_kind(states_ds, "state", "the states dataset")
    idx = select_state_indices(len(actions_ds), len(states_ds), ratio, seed)
    chosen = states_ds.select(idx.tolist())
    mixed = datasets.concatenate_datasets([actions_ds, chosen]) if len(chosen) else actions_ds
    return mixed, idx


def mix_dirs(
    actions_dir: str | os.PathLike,
    states_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    ratio: float = 0.25,
    seed: int = 0,
) -> Path:
    """:func:`mix` two dataset directories into ``out_dir`` with provenance of both in ``meta.json``."""
    _check_ratio(ratio)
    a_meta, s_meta = read_meta(actions_dir), read_meta(states_dir)
    out = Path(out_dir)
    if out.resolve() in (Path(actions_dir).resolve(), Path(states_dir).resolve()):
        raise DatasetError(f"mix: --out {out} must differ from the input datasets")
    mixed, idx = mix(load_dataset(actions_dir), load_dataset(states_dir), ratio, seed)
    meta = {
        "mix": {
            "ratio": ratio,
            "seed": seed,
            "n_actions": len(mixed) - len(idx),
            "n_states": int(len(idx)),
            "state_indices": idx.tolist(),
        },
        "sources": {
            "actions": {"path": str(Path(actions_dir).resolve()), "meta": _source_summary(a_meta)},
            "states": {"path": str(Path(states_dir).resolve()), "meta": _source_summary(s_meta)},
        },
        "camera": a_meta.get("camera") or s_meta.get("camera"),
        "config": {"kind": "mix", "ratio": ratio, "seed": seed},
    }
    return save_dataset(mixed, out, meta)


def _source_summary(meta: dict) -> dict:
    keep = ("counts", "bounds", "seeds", "config", "provenance", "created_unix")
    return {k: meta.get(k) for k in keep}
