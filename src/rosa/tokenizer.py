"""Robot tokenization (paper Sec. 3.2): a 7-DoF vector <-> 7 integer bins <-> the text "183 180 36 0 127 49 255".

Quantisation, per dimension ``d`` with range ``[min_d, max_d]`` taken from :class:`rosa.core.Bounds`::

    encode:  X = floor((x - min) / (max - min) * (bins - 1))
    decode:  x = min + X / (bins - 1) * (max - min)

so ``decode(encode(x))`` is never above ``x`` and at most one bin width ``(max - min) / (bins - 1)`` below it.
A value exactly on a bin edge (for instance a decoded value fed back in) must map back to its own bin, but the
division -- and the float32 rounding of decoded values -- can land a hair under the integer; a tolerance of
1e-3 bin is added before the floor for that reason only, so ``encode(decode(X)) == X`` always holds.

Angles (roll, pitch, yaw) are circular. :meth:`Bounds.unwrap` first maps every angle onto the arc
``[low, high]`` that the bounds cover (``high`` may exceed pi when the arc crosses the +-pi seam), so
``pi - 0.01`` and ``-pi + 0.01`` are neighbours on that arc and land in adjacent bins, not in 0 and 255.
Angles in the gap the arc does not cover go to the circularly nearer end and are counted as clipped.
Decoded angles are wrapped back to ``[-pi, pi)``, the range of the 7-DoF convention.

A zero-width dimension (``low == high``: a constant the robot cannot change, such as the fixed orientation of
Meta-World's hand, :mod:`rosa.sim.metaworld`) holds one value: every value encodes to bin 0, which decodes to
``low``, and a value more than 1e-6 off ``low`` counts as clipped. No bin width or division is involved, so float
noise around the constant cannot flip its token between 0 and ``bins - 1``. (:meth:`rosa.core.Bounds.fit` never
makes such a dimension: it widens a constant one by :data:`rosa.core.CONSTANT_HALF_WIDTH` on each side; hand-written
bounds can.)

The gripper is binary: ``g >= 0.5`` (open) -> ``bins - 1``, otherwise ``0``; decoding gives 1.0 for bins in
the upper half and 0.0 for the lower half.

Out-of-range values are clipped to the nearest end and counted per dimension (:attr:`ActionTokenizer.clip_counts`
accumulates over calls; ``encode(..., return_stats=True)`` also returns the counts of that one call), because
a silently saturated dimension is the usual symptom of bounds fitted on the wrong data. NaN or inf is a
``ValueError`` naming the sample index and the dimension.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from rosa.atomic import atomic_write_json
from rosa.core import ANGLE_DIMS, DIM_NAMES, GRIPPER_DIM, POSE_DIM, Bounds, wrap_angle

DEFAULT_BINS = 256
_EDGE_TOLERANCE = 1e-3  # in bins; see the module docstring
_RANGE_TOLERANCE = 1e-6  # fraction of the range; float32 rounding of bounds is not "out of range"


@dataclass(frozen=True)
class EncodeStats:
    """What one :meth:`ActionTokenizer.encode` call did: how many values it clipped, per dimension."""

    n_samples: int
    clipped: tuple[int, ...]  # per dimension, in DIM_NAMES order

    @property
    def total_clipped(self) -> int:
        return int(sum(self.clipped))

    def as_dict(self) -> dict[str, int]:
        return {name: int(c) for name, c in zip(DIM_NAMES, self.clipped, strict=True)}


class ActionTokenizer:
    """Quantise 7-DoF actions/states into ``bins`` integer tokens with per-dimension :class:`Bounds`."""

    def __init__(self, bounds: Bounds, bins: int = DEFAULT_BINS) -> None:
        if not isinstance(bounds, Bounds):
            raise TypeError(f"ActionTokenizer: expected rosa.core.Bounds, got {type(bounds).__name__}")
        if not isinstance(bins, (int, np.integer)) or bins < 2:
            raise ValueError(f"ActionTokenizer: bins must be an integer >= 2, got {bins!r}")
        self.bounds = bounds
        self.bins = int(bins)
        self._low = bounds.low_array
        # A zero-width dimension is one value (module docstring): it gets no division, only a distance check.
        self._constant = bounds.high_array - bounds.low_array <= 0
        self._span = np.where(self._constant, 1.0, bounds.high_array - bounds.low_array)
        self._clip_counts = np.zeros(POSE_DIM, dtype=np.int64)
        self._n_encoded = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def fit(
        cls,
        targets: np.ndarray,
        bins: int = DEFAULT_BINS,
        quantiles: tuple[float, float] = (0.0, 1.0),
        margin: float = 0.0,
        source: str = "",
    ) -> ActionTokenizer:
        """Tokenizer with bounds fitted on training targets (min/max, or e.g. ``quantiles=(0.01, 0.99)``)."""
        return cls(Bounds.fit(targets, quantiles=quantiles, margin=margin, source=source), bins=bins)

    def to_dict(self) -> dict:
        return {"bins": self.bins, "bounds": self.bounds.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> ActionTokenizer:
        if "bounds" not in d:
            raise ValueError("ActionTokenizer: malformed tokenizer dict; expected keys 'bins' and 'bounds'")
        return cls(Bounds.from_dict(d["bounds"]), bins=int(d.get("bins", DEFAULT_BINS)))

    def save(self, path: str | os.PathLike) -> None:

        atomic_write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> ActionTokenizer:
        with open(path) as f:
            return cls.from_dict(json.load(f))

    def __repr__(self) -> str:
        return f"ActionTokenizer(bins={self.bins}, low={self.bounds.low}, high={self.bounds.high})"

    # ------------------------------------------------------------------ statistics
    @property
    def clip_counts(self) -> dict[str, int]:
        """Values clipped so far, per dimension, over every :meth:`encode` call since the last reset."""
        return {name: int(c) for name, c in zip(DIM_NAMES, self._clip_counts, strict=True)}

    @property
    def n_encoded(self) -> int:
        """Samples encoded since the last :meth:`reset_stats`."""
        return self._n_encoded

    def reset_stats(self) -> None:
        self._clip_counts[:] = 0
        self._n_encoded = 0

    @property
    def bin_width(self) -> np.ndarray:
        """Per-dimension width of one bin, ``(max - min) / (bins - 1)`` (angles in radians)."""
        return (self.bounds.high_array - self.bounds.low_array) / (self.bins - 1)

    @property
    def vocabulary(self) -> list[str]:
        """The token strings the tokenizer can emit: ``"0" ... str(bins - 1)``."""
        return [str(i) for i in range(self.bins)]

    # ------------------------------------------------------------------ encode / decode
    def encode(
        self, values: np.ndarray, return_stats: bool = False
    ) -> np.ndarray | tuple[np.ndarray, EncodeStats]:
        """``(7,)`` or ``(N, 7)`` floats -> int64 bins of the same shape, each in ``[0, bins - 1]``."""
        v, single = _as_batch(values, "ActionTokenizer.encode")
        bad = np.argwhere(~np.isfinite(v))
        if len(bad):
            row, col = (int(i) for i in bad[0])
            raise ValueError(
                f"ActionTokenizer.encode: non-finite value {v[row, col]} in sample {row}, dimension '{DIM_NAMES[col]}'"
            )
        v = self.bounds.unwrap(v)
        u = (v - self._low) / self._span  # in [0, 1] when inside the bounds
        # Bounds are stored as float32 (like the targets), so a float64 value at the data's own min/max can sit a
        # rounding error outside them; only a real excursion counts as clipped.
        out_of_range = (u < -_RANGE_TOLERANCE) | (u > 1.0 + _RANGE_TOLERANCE)
        out_of_range[:, self._constant] = np.abs(u[:, self._constant]) > _RANGE_TOLERANCE
        u[:, self._constant] = 0.0
        g = v[:, GRIPPER_DIM]
        out_of_range[:, GRIPPER_DIM] = (g < -_RANGE_TOLERANCE) | (g > 1.0 + _RANGE_TOLERANCE)
        u = np.clip(u, 0.0, 1.0)
        x = np.floor(u * (self.bins - 1) + _EDGE_TOLERANCE).astype(np.int64)
        x = np.clip(x, 0, self.bins - 1)
        x[:, GRIPPER_DIM] = np.where(v[:, GRIPPER_DIM] >= 0.5, self.bins - 1, 0)
        clipped = out_of_range.sum(axis=0).astype(np.int64)
        self._clip_counts += clipped
        self._n_encoded += len(v)
        out = x[0] if single else x
        if return_stats:
            return out, EncodeStats(n_samples=len(v), clipped=tuple(int(c) for c in clipped))
        return out

    def decode(self, bins: np.ndarray) -> np.ndarray:
        """``(7,)`` or ``(N, 7)`` integer bins -> float32 7-DoF vectors (angles wrapped to ``[-pi, pi)``)."""
        b, single = _as_batch(bins, "ActionTokenizer.decode")
        if not np.all(np.isfinite(b)) or np.any(b != np.round(b)):
            raise ValueError("ActionTokenizer.decode: bins must be integers")
        if b.min(initial=0) < 0 or b.max(initial=0) > self.bins - 1:
            raise ValueError(
                f"ActionTokenizer.decode: bins must lie in [0, {self.bins - 1}], got {b.min()}..{b.max()}"
            )
        x = self._low + b / (self.bins - 1) * (self.bounds.high_array - self._low)
        for d in ANGLE_DIMS:
            x[:, d] = wrap_angle(x[:, d])
        x[:, GRIPPER_DIM] = np.where(b[:, GRIPPER_DIM] >= self.bins / 2, 1.0, 0.0)
        x = x.astype(np.float32)
        return x[0] if single else x

    # ------------------------------------------------------------------ text
    def to_text(self, bins: np.ndarray) -> str | list[str]:
        """Bins -> ``"183 180 36 0 127 49 255"`` (a list of such strings for ``(N, 7)``)."""
        b, single = _as_batch(bins, "ActionTokenizer.to_text")
        if np.any(b != np.round(b)) or b.min(initial=0) < 0 or b.max(initial=0) > self.bins - 1:
            raise ValueError(f"ActionTokenizer.to_text: bins must be integers in [0, {self.bins - 1}]")
        texts = [" ".join(str(int(t)) for t in row) for row in b]
        return texts[0] if single else texts

    def from_text(self, text: str) -> np.ndarray:
        """``"183 180 36 0 127 49 255"`` -> int64 ``(7,)``; anything else is a ValueError saying what is wrong."""
        if not isinstance(text, str):
            raise TypeError(f"ActionTokenizer.from_text: expected a string, got {type(text).__name__}")
        parts = text.split()
        if len(parts) != POSE_DIM:
            raise ValueError(
                f"ActionTokenizer.from_text: expected {POSE_DIM} integers separated by spaces, got {text!r}"
            )
        try:
            b = np.array([int(p) for p in parts], dtype=np.int64)
        except ValueError as e:
            raise ValueError(f"ActionTokenizer.from_text: expected integers, got {text!r}") from e
        if b.min() < 0 or b.max() > self.bins - 1:
            raise ValueError(
                f"ActionTokenizer.from_text: tokens must lie in [0, {self.bins - 1}], got {text!r}"
            )
        return b

    def values_to_text(self, values: np.ndarray) -> str | list[str]:
        """Shortcut: floats -> bins -> text."""
        return self.to_text(self.encode(values))

    def text_to_values(self, text: str) -> np.ndarray:
        """Shortcut: text -> bins -> floats."""
        return self.decode(self.from_text(text))


def _as_batch(a: np.ndarray, what: str) -> tuple[np.ndarray, bool]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[-1] != POSE_DIM:
        raise ValueError(
            f"{what}: expected shape (7,) or (N, 7) as [x, y, z, roll, pitch, yaw, gripper], got {arr.shape}"
        )
    single = arr.ndim == 1
    return arr.reshape(-1, POSE_DIM), single
