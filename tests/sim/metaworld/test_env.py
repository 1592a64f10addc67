"""rosa.sim.metaworld.env: the camera's half turn, the 7-DoF state, keyframe moves, refusals, read-backs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)")

from rosa.core import FEASIBLE_MARGIN  # noqa: E402
from rosa.sim import make_env  # noqa: E402
from rosa.sim.metaworld.env import CAMERA, WORKSPACE_MARGIN, MoveConfig, flip  # noqa: E402

SIZE = 96


@pytest.fixture(scope="module")
def reach():
    env = make_env("mw_reach", image_size=SIZE)
    yield env
    env.close()


def test_held_out_tasks_need_the_unseen_split() -> None:
    with pytest.raises(ValueError, match="held-out tasks: pass split='unseen'"):
        make_env("mw_drawer_open")
    with pytest.raises(ValueError, match="no held-out variants"):
        make_env("mw_reach", split="unseen")


def _segmentation(env) -> np.ndarray:
    import mujoco

    r = mujoco.Renderer(env.sim.model, SIZE, SIZE)
    r.enable_segmentation_rendering()
    r.update_scene(env.sim.data, camera=CAMERA)
    seg = flip(r.render())[..., 0]
    r.close()
    return seg


def test_the_image_is_the_right_way_up(reset) -> None:
    import mujoco

    env = reset
    m = env.sim.model
    raw = env._renderers.render(env.sim.data, SIZE, CAMERA)
    np.testing.assert_array_equal(env.render(), raw[::-1, ::-1])
    seg = _segmentation(env)

    def rows_cols(body: str) -> tuple[float, float]:
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        v, u = np.nonzero(np.isin(seg, np.flatnonzero(m.geom_bodyid == bid)))
        return float(v.mean()), float(u.mean())

    # The robot's head is above its feet, and the table lies to the right of the robot's base.
    assert rows_cols("head")[0] < rows_cols("pedestal_feet")[0]
    assert rows_cols("pedestal")[1] < rows_cols("tablelink")[1]
    # The projection matches the turned image: world up is image up.
    p = env.tcp_position()
    (_, v_hand), (_, v_above) = env.project(np.stack([p, p + [0, 0, 0.2]]))
    assert v_above < v_hand - 5


@pytest.fixture
def reset(reach):
    reach.reset(seed=3)
    return reach


def test_state_is_the_tcp_with_a_fixed_orientation(reset) -> None:
    s = reset.state()
    np.testing.assert_allclose(s[:3], reset.sim.tcp_center, atol=1e-6)
    np.testing.assert_array_equal(s[3:], [0, 0, 0, 1])


def test_a_keyframe_move_servos_the_hand_within_its_step_cap(reset) -> None:
    env = reset
    target = env.state().astype(np.float64)
    target[:3] += [0.05, 0.03, -0.04]
    _, _, _, _, info = env.step(target)
    assert info["invalid"] is None and info["pos_error"] < env.move_config.tolerance
    # An unreachable move stops at the cap and is not refused.
    cfg = MoveConfig(max_control_steps=2)
    capped = make_env("mw_reach", image_size=SIZE, move_config=cfg)
    capped.reset(seed=3)
    start = capped.tcp_position()
    _, _, _, _, info = capped.step([*(start + [0.1, 0, 0]), 0, 0, 0, 1])
    assert info["invalid"] is None and 0 < np.linalg.norm(capped.tcp_position() - start) < 0.05
    capped.close()


def test_refused_moves_name_why_and_move_nothing(reset) -> None:
    env = reset
    before = env.tcp_position()
    _, _, _, _, info = env.step([0.0, 0.6, 2.0, 0, 0, 0, 1])
    assert info["invalid"] == "out_of_workspace" and info["success"] is False
    _, _, _, _, info = env.step([*before, 0.5, 0, 0, 1])
    assert info["invalid"] == "unreachable"
    np.testing.assert_allclose(env.tcp_position(), before, atol=1e-3)
    with pytest.raises(ValueError, match="expected 7 values"):
        env.step([0.0, 0.6, 0.2])


def test_the_gripper_closes_after_the_move(reset) -> None:
    env = reset
    _, _, _, _, info = env.step([*env.tcp_position(), 0, 0, 0, 0])
    assert env.state()[6] == 0.0
    finger_gap = np.linalg.norm(env.sim.data.body("rightclaw").xpos - env.sim.data.body("leftclaw").xpos)
    assert finger_gap < 0.06


def test_success_comes_from_meta_worlds_info(reset) -> None:
    env = reset
    goal = np.asarray(env.sim._target_pos, dtype=np.float64)
    _, reward, terminated, _, info = env.step([*goal, 0, 0, 0, 1])
    assert info["success"] is True and terminated and reward == 1.0


def test_read_back_and_object_poses(reset) -> None:
    env = reset
    st = env.robot_state()
    assert st.pose[6] == 1.0 and st.finger_distance > st.open_distance
    poses = env.object_poses()
    assert poses and all(p.shape == (7,) for p in poses.values())


def test_every_angle_bin_of_bounds_fitted_to_its_keyframes_is_accepted(reset) -> None:
    from rosa.core import Bounds
    from rosa.tokenizer import ActionTokenizer

    env = reset
    # Keyframes' angles are all 0: the training bounds (fitted, then widened by the feasible margin) span
    # +-(CONSTANT_HALF_WIDTH + margin), and a decoded edge bin must not read as a rotation.
    keys = np.tile(env.state().astype(np.float64), (4, 1))
    keys[:, :3] += np.linspace(-0.02, 0.02, 4)[:, None]
    tok = ActionTokenizer(Bounds.fit(keys).widen(*FEASIBLE_MARGIN))
    pose = tok.encode(keys[:1])[0]
    for edge in (0, tok.bins - 1):
        bins = pose.copy()
        bins[3:6] = edge
        target = tok.decode(bins[None])[0].astype(np.float32)
        assert env.validate(target) is None, target


def test_a_target_just_below_the_table_is_a_move_and_one_far_below_is_refused(reset) -> None:
    env = reset
    # The hand's lowest keyframes press a few mm past the box's floor; the training bounds add the feasible margin.
    offset = env.sim.data.body("hand").xpos - env.tcp_position()
    floor = env.sim.mocap_low[2] - offset[2]  # the TCP's z with the hand on the box's floor
    target = env.state().astype(np.float64)
    target[2] = floor - FEASIBLE_MARGIN[0] - 0.005
    assert env.validate(target) is None
    target[2] = floor - WORKSPACE_MARGIN - 0.01
    assert env.validate(target) == "out_of_workspace"


def test_an_object_without_an_orientation_reads_as_not_turned() -> None:
    # Meta-World gives drawer-close's object the quaternion 0: push detection must see no turn, not nan.
    from rosa.core import quat_to_mat, rotation_angle_between

    env = make_env("mw_drawer_close", image_size=SIZE)
    try:
        env.reset(seed=0)
        for pose in env.object_poses().values():
            assert np.linalg.norm(pose[3:]) == pytest.approx(1.0)
            assert rotation_angle_between(quat_to_mat(pose[3:]), quat_to_mat(pose[3:])) == pytest.approx(0.0)
    finally:
        env.close()
