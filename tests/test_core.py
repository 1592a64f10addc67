import numpy as np
import pytest

from rosa.core import grasp_yaw_error_deg, wrap_angle


def test_grasp_yaw_error_is_taken_modulo_a_half_turn() -> None:
    # A parallel gripper grasps the same at y and y + 180: across the experts' wrap at +-90 the error is small.
    assert np.isclose(grasp_yaw_error_deg(np.radians(89.0), np.radians(-89.0)), 2.0)
    assert np.isclose(grasp_yaw_error_deg(np.radians(10.0), np.radians(190.0)), 0.0)
    assert np.isclose(grasp_yaw_error_deg(0.0, np.radians(90.0)), 90.0)  # the largest error there is
    e = grasp_yaw_error_deg(np.radians([0.0, 30.0, -45.0]), np.radians([20.0, -30.0, 135.0]))
    np.testing.assert_allclose(e, [20.0, 60.0, 0.0], atol=1e-9)
    assert np.all(e >= 0) and np.all(e <= 90)


def test_wrap_angle_lands_in_minus_pi_to_pi() -> None:
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi / 2, 0.1]))
    np.testing.assert_allclose(a, [-np.pi, -np.pi, -np.pi / 2, 0.1])


def test_bounds_widen_adds_the_margin_and_keeps_the_gripper() -> None:
    import numpy as np

    from rosa.core import Bounds

    b = Bounds.fit(np.array([[0.3, -0.1, 0.05, 0.0, 0.0, -1.0, 0.0], [0.5, 0.1, 0.2, 0.01, 0.02, 1.0, 1.0]]))
    w = b.widen(0.02, 0.05)
    assert np.allclose(w.low_array[:6], b.low_array[:6] - [0.02, 0.02, 0.02, 0.05, 0.05, 0.05])
    assert np.allclose(w.high_array[:6], b.high_array[:6] + [0.02, 0.02, 0.02, 0.05, 0.05, 0.05])
    assert (w.low[6], w.high[6]) == (0.0, 1.0)
    # An arc never grows past a full turn.
    full = b.widen(0.0, 4.0)
    assert all(abs(full.high[d] - full.low[d] - 2 * np.pi) < 1e-9 for d in (3, 4, 5))
    with pytest.raises(ValueError, match="margins must be >= 0"):
        b.widen(-0.01, 0.0)
