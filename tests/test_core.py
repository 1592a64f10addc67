import numpy as np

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
