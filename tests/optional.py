"""Skip markers for the optional packages, one declaration each, with the reason and the install step."""

from __future__ import annotations

import pytest

from rosa.sim import metaworld

needs_metaworld = pytest.mark.skipif(
    not metaworld.available(), reason="metaworld is not installed (make setup installs it with --no-deps)"
)
