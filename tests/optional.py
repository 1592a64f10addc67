"""Skip markers for the optional packages, one declaration each, with the reason and the install step."""

from __future__ import annotations

import importlib.util

import pytest

from rosa.sim import metaworld

needs_metaworld = pytest.mark.skipif(
    not metaworld.available(), reason="metaworld is not installed (make setup installs it with --no-deps)"
)
needs_tensorboard = pytest.mark.skipif(
    importlib.util.find_spec("tensorboard") is None,
    reason="tensorboard is not installed (make setup installs it: the tensorboard extra)",
)
needs_wandb = pytest.mark.skipif(
    importlib.util.find_spec("wandb") is None,
    reason="wandb is not installed (pip install -e '.[tracking]'; make setup leaves it out)",
)
