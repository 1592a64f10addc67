"""rosa.sim.metaworld: ML10's tasks from the package, the weld fix, the camera's half turn, keyframe moves."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("metaworld", reason="metaworld is not installed (make setup installs it with --no-deps)")

from rosa.sim import list_tasks, list_variants, make_env, metaworld  # noqa: E402

SIZE = 96


@pytest.fixture(scope="module")
def reach():
    env = make_env("mw_reach", image_size=SIZE)
    yield env
    env.close()


def test_tasks_are_ml10s_train_and_test_classes() -> None:
    from metaworld.env_dict import ML10_V3

    ml10 = metaworld.ml10_tasks()
    assert [t.env_name for t in ml10.values() if not t.held_out] == list(ML10_V3["train"])
    assert [t.env_name for t in ml10.values() if t.held_out] == list(ML10_V3["test"])
    assert all(len(set(t.instructions)) >= 3 for t in ml10.values())
    # Offered: all but the tasks whose keyframe replay falls short (results/metaworld/replay.md).
    tasks = metaworld.tasks()
    assert set(tasks) == set(ml10) - metaworld.EXCLUDED and set(ml10) > metaworld.EXCLUDED
    bench = list_tasks()
    assert set(tasks) <= set(bench) and "pick_place" in bench and not metaworld.EXCLUDED & set(bench)
    assert not set(tasks) & set(list_tasks("tabletop"))
    assert (
        list_variants()["mw_drawer_open"] == [metaworld.HELD_OUT_VARIANT]
        and "mw_reach" not in list_variants()
    )


def test_held_out_tasks_need_the_unseen_split() -> None:
    with pytest.raises(ValueError, match="held-out tasks: pass split='unseen'"):
        make_env("mw_drawer_open")
    with pytest.raises(ValueError, match="no held-out variants"):
        make_env("mw_reach", split="unseen")


def test_mocap_weld_fix_lets_the_env_build_and_reset(reset_seed: int = 0) -> None:
    # Without the fix, Meta-World writes 11 numbers into MuJoCo 3.17's 12-wide weld rows and raises.
    env = make_env("mw_reach", image_size=SIZE)
    env.reset(seed=reset_seed)
    row = env.sim.model.eq_data[0]
    np.testing.assert_array_equal(row[:11], [0, 0, 0, 0, 0, 0, -1, 0, 0, 0, 5])
    assert np.all(row[11:] == 0)
    env.close()


def test_gym_ids_are_registered() -> None:
    assert gym.registry["rosa/MwPush-v0"].kwargs == {"task": "mw_push"}
    assert "rosa/MwPickPlace-v0" not in gym.registry  # left out: its keyframe replay falls short
    env = gym.make("rosa/MwReach-v0", image_size=SIZE)
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (SIZE, SIZE, 3) and info["instruction"] in metaworld.INSTRUCTIONS["reach-v3"]
    env.close()


def _segmentation(env) -> np.ndarray:
    import mujoco

    r = mujoco.Renderer(env.sim.model, SIZE, SIZE)
    r.enable_segmentation_rendering()
    r.update_scene(env.sim.data, camera=metaworld.CAMERA)
    seg = metaworld.flip(r.render())[..., 0]
    r.close()
    return seg


def test_the_image_is_the_right_way_up(reset) -> None:
    import mujoco

    env = reset
    m = env.sim.model
    raw = env._renderers.render(env.sim.data, SIZE, metaworld.CAMERA)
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
    cfg = metaworld.MoveConfig(max_control_steps=2)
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


def test_the_dense_expert_rests_at_waypoints_and_records_the_grasp() -> None:
    env = make_env("mw_push", image_size=SIZE)
    env.reset(seed=5)
    frames, success = env.expert().rollout(env)
    assert success
    tcp = np.array([f["pose"][:3] for f in frames])
    grip = np.array([f["pose"][6] for f in frames])
    steps = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
    assert (steps < 5e-4).sum() >= 2  # it comes to rest, so Algorithm 1 has stops to find
    # The recorded close is where the fingers stopped: at the puck, well below where the policy commanded it.
    close = int(np.flatnonzero(np.diff(grip) < 0)[0]) + 1
    assert tcp[close, 2] < 0.03
    env.close()


def test_read_back_and_object_poses(reset) -> None:
    env = reset
    st = env.robot_state()
    assert st.pose[6] == 1.0 and st.finger_distance > st.open_distance
    poses = env.object_poses()
    assert poses and all(p.shape == (7,) for p in poses.values())


def test_every_angle_bin_of_bounds_fitted_to_its_keyframes_is_accepted(reset) -> None:
    from rosa.core import FEASIBLE_MARGIN, Bounds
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
    target[2] = floor - metaworld.FEASIBLE_MARGIN[0] - 0.005
    assert env.validate(target) is None
    target[2] = floor - metaworld.WORKSPACE_MARGIN - 0.01
    assert env.validate(target) == "out_of_workspace"
