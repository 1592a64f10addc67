"""What the demo's tests share."""

from __future__ import annotations

import pytest

from rosa.sim import metaworld

needs_metaworld = pytest.mark.skipif(
    not metaworld.available(), reason="metaworld is not installed (make setup installs it with --no-deps)"
)
