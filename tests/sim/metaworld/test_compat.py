"""rosa.sim.metaworld.compat: the weld fix lets Meta-World build and reset beside our MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)")

from rosa.sim import make_env  # noqa: E402

SIZE = 96


def test_mocap_weld_fix_lets_the_env_build_and_reset(reset_seed: int = 0) -> None:
    # Without the fix, Meta-World writes 11 numbers into MuJoCo 3.17's 12-wide weld rows and raises.
    env = make_env("mw_reach", image_size=SIZE)
    env.reset(seed=reset_seed)
    row = env.sim.model.eq_data[0]
    np.testing.assert_array_equal(row[:11], [0, 0, 0, 0, 0, 0, -1, 0, 0, 0, 5])
    assert np.all(row[11:] == 0)
    env.close()
