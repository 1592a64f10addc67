from __future__ import annotations

import numpy as np
import pytest

from rosa.core import Bounds
from rosa.tokenizer import ActionTokenizer


class FakePolicy:
    """Deterministic stand-in: the action encodes the image mean and the instruction length, so a test can tell
    that the server really passed *this* image and *this* instruction through. Decoded through a real tokenizer
    so actions sit on bin centres, like a VLA's."""

    def __init__(self) -> None:
        self.tokenizer = ActionTokenizer(
            Bounds(
                low=(-1.0, -1.0, 0.0, -np.pi, -np.pi, -np.pi, 0.0),
                high=(1.0, 1.0, 1.0, np.pi, np.pi, np.pi, 1.0),
            )
        )
        self.bounds = self.tokenizer.bounds
        self.calls: list[int] = []  # batch size of each call

    def _one(self, image: np.ndarray, instruction: str) -> np.ndarray:
        m = float(np.asarray(image, dtype=np.float64).mean()) / 255.0
        raw = np.array([m * 2 - 1, 0.5, m, 0.1, -0.2, 0.3, 1.0 if len(instruction) % 2 else 0.0])
        return self.tokenizer.decode(self.tokenizer.encode(raw))

    def predict(self, image, instruction):
        if isinstance(image, np.ndarray) and image.ndim == 3:
            self.calls.append(1)
            return self._one(image, instruction)
        self.calls.append(len(image))
        return np.stack([self._one(i, s) for i, s in zip(image, instruction, strict=True)])

    def describe(self) -> dict:
        return {"name": "fake", "preset": "none"}


class BrokenPolicy(FakePolicy):
    def predict(self, image, instruction):
        raise RuntimeError("model exploded")


@pytest.fixture
def policy() -> FakePolicy:
    return FakePolicy()


@pytest.fixture
def image() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
