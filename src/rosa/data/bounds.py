"""The tokenizer's Bounds of a training run: the one rule that ``rosa train`` and ``rosa data export-llava`` apply.

It reads datasets only (their target and kind columns, never an image), so it sits in the data layer: the trainer
(:func:`rosa.train.data.prepare_data`) and the LLaVA export (:func:`rosa.data.export.export_llava`) both call it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from rosa.core import FEASIBLE_MARGIN, Bounds
from rosa.data.store import load_dataset, read_meta

BOUNDS_MODES = ("actions", "all")


def training_bounds(
    data: Sequence[str | os.PathLike],
    states: Sequence[str | os.PathLike] = (),
    bounds: str = "actions",
    bounds_margin: tuple[float, float] = FEASIBLE_MARGIN,
    bounds_from: Sequence[str | os.PathLike] = (),
) -> Bounds:
    """The tokenizer's Bounds of a training run on ``data`` (+ the on-the-fly ``states`` pool).

    The one rule, applied by :func:`rosa.train.data.prepare_data` (``rosa train``) and by
    :func:`rosa.data.export.export_llava`:

    * ``bounds="actions"`` (:attr:`rosa.train.TrainConfig.bounds`' default): min/max over every action sample of
      ``data`` (training and validation episodes alike), widened by ``bounds_margin`` (m, rad); states never enter,
      neither the ``states`` pool nor those of a mixed dataset. ``data`` without actions: its state samples instead.
    * ``bounds="actions"`` with ``bounds_from``: the same over the action samples of ``bounds_from`` instead;
      every action sample of ``data`` must lie inside.
    * ``bounds="all"``: one dataset and no ``states``: the Bounds in its meta.json; else min/max over every sample
      of ``data`` and ``states``.

    Only the target and kind columns are read (no image is decoded)."""
    if bounds not in BOUNDS_MODES:
        raise ValueError(f"bounds: expected one of {BOUNDS_MODES}, got {bounds!r}")
    data, states, bounds_from = (tuple(str(d) for d in ds) for ds in (data, states, bounds_from))
    if bounds_from and bounds != "actions":
        raise ValueError(f"bounds_from {list(bounds_from)}: only with bounds 'actions', got {bounds!r}")
    parts = {d: _targets_and_kinds(d) for d in (*data, *states)}
    for d, (t, kinds) in parts.items():  # load_table's refusals, for callers that decode no images
        if not len(t):
            raise ValueError(f"dataset {d}: holds no samples")
        if bad := sorted(set(kinds.tolist()) - {"action", "state"}):
            raise ValueError(f"dataset {d}: unknown sample kind(s) {bad}; expected 'action' or 'state'")
    targets = np.concatenate([parts[d][0] for d in data])
    is_state = np.concatenate([parts[d][1] == "state" for d in data])
    if not (~is_state).any() and (states or not is_state.any()):
        raise ValueError(f"--data {list(data)}: holds no action samples; expected expert keyframes")
    # prepare_data refuses these runs too (before it gets here): Bounds of a run that cannot exist match nothing.
    if states and is_state.any():
        raise ValueError(
            f"--data {list(data)} already holds {int(is_state.sum())} state samples (a mixed dataset) and "
            f"--states was given too; pass an actions-only dataset or drop --states"
        )
    if states and any((parts[d][1] != "state").any() for d in states):
        raise ValueError(f"--states {list(states)}: holds action samples; expected robot-state samples only")
    if bounds == "actions" and bounds_from:
        b = _bounds_from(bounds_from, bounds_margin)
        t = b.unwrap(targets[~is_state])
        outside = ((t < b.low_array - 1e-6) | (t > b.high_array + 1e-6)).any(axis=1)
        if outside.any():
            raise ValueError(
                f"bounds_from {list(bounds_from)}: {int(outside.sum())} action sample(s) of --data {list(data)} lie "
                "outside the range those datasets fix; name datasets that include this run's demos"
            )
        return b
    if bounds == "actions":
        # States alone (no actions to take the range from): their own range, widened the same way.
        rows, kind = (~is_state, "action") if (~is_state).any() else (is_state, "state")
        fitted = Bounds.fit(targets[rows]).widen(*bounds_margin)
        return replace(
            fitted,
            source=f"the {kind} samples of {json.dumps(list(data))} widened by {list(bounds_margin)} (m, rad)",
        )
    if len(data) == 1 and not states and (meta_bounds := read_meta(data[0]).get("bounds")):
        return Bounds.from_dict(meta_bounds)
    # The tokenizer must cover actions *and* states; the data stage fits bounds the same way when it mixes.
    every = np.concatenate([targets, *(parts[d][0] for d in states)])
    return Bounds.fit(every, source="fitted by rosa.train on " + json.dumps(list((*data, *states))))


def _targets_and_kinds(d: str) -> tuple[np.ndarray, np.ndarray]:
    """Targets (float32 ``(N, 7)``, as :func:`load_table` reads them) and kinds of dataset ``d``, images untouched."""
    cols = load_dataset(d).select_columns(["kind", "target"])[:]
    return np.asarray(cols["target"], dtype=np.float32).reshape(-1, 7), np.asarray(cols["kind"])


def _bounds_from(dirs: tuple[str, ...], margin: tuple[float, float]) -> Bounds:
    """The action samples of ``dirs`` (all of them together) fitted and widened by ``margin``."""
    parts = []
    for d in dirs:  # targets only: decoding every image just for the range would cost minutes
        t, kinds = _targets_and_kinds(d)
        parts.append(t[kinds == "action"])
    targets = np.concatenate(parts)
    if not len(targets):
        raise ValueError(f"bounds_from {list(dirs)}: holds no action samples to fix the range from")
    fitted = Bounds.fit(targets).widen(*margin)
    return replace(
        fitted, source=f"the action samples of {json.dumps(list(dirs))} widened by {list(margin)} (m, rad)"
    )
