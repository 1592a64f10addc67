"""The Panda: state readout vs forward kinematics, the orientation convention, reaching, invalid moves."""

from __future__ import annotations

import numpy as np
import pytest

import rosa  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from rosa.core import euler_to_mat, rotation_angle_between
from rosa.sim.robot import HOME_POSE, HOME_ROT, INVALID_REASONS, TCP_OFFSET, pose_to_rot
from rosa.sim.world import SceneXML, Sim, build_model


@pytest.fixture(scope="module")
def sim() -> Sim:
    s = Sim(build_model(SceneXML()))
    s.reset()
    return s


def test_home_is_top_down_zero(sim: Sim) -> None:
    sim.reset()
    st = sim.robot.state()
    np.testing.assert_allclose(st.pose[:3], HOME_POSE[:3], atol=1e-3)
    np.testing.assert_allclose(st.pose[3:6], 0.0, atol=1e-3)
    assert st.pose[6] == 1.0 and st.gripper == 1.0
    assert st.finger_distance == pytest.approx(0.08, abs=1e-3)
    _, rot = sim.robot.tcp()
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-3)  # approach axis points down
    # The fingers open along base y at home.
    d = sim.body_pos("panda0_leftfinger") - sim.body_pos("panda0_rightfinger")
    assert abs(d[1]) > 0.05 and abs(d[0]) < 1e-3


def test_state_matches_forward_kinematics(sim: Sim) -> None:
    import mujoco

    rng = np.random.default_rng(0)
    r = sim.robot
    for _ in range(5):
        q = rng.uniform(r.q_low, r.q_high)
        sim.data.qpos[r.qadr] = q
        mujoco.mj_forward(sim.model, sim.data)
        st = r.state()
        np.testing.assert_allclose(st.qpos, q)
        # Independent FK: link7 frame, then the documented TCP offset and the +135 deg tool twist.
        b = sim.body_id("panda0_link7")
        l7_pos, l7_rot = sim.data.xpos[b], sim.data.xmat[b].reshape(3, 3)
        tcp_pos = l7_pos + l7_rot @ np.array([0, 0, TCP_OFFSET])
        tcp_rot = l7_rot @ euler_to_mat([0, 0, 3 * np.pi / 4])
        np.testing.assert_allclose(st.pose[:3], tcp_pos, atol=1e-5)
        assert rotation_angle_between(euler_to_mat(st.pose[3:6]) @ HOME_ROT, tcp_rot) < 1e-4
    sim.reset()


@pytest.mark.parametrize(
    "target",
    [
        [0.5, 0.1, 0.25, 0.0, 0.0, 0.0, 1.0],
        [0.4, -0.18, 0.08, 0.0, 0.0, 1.0, 1.0],
        [0.6, 0.15, 0.2, 0.3, -0.25, -0.8, 0.0],
    ],
)
def test_reachable_target_reached(sim: Sim, target) -> None:
    sim.reset()
    res = sim.robot.move(np.array(target))
    assert res.invalid is None
    st = sim.robot.state()
    assert np.linalg.norm(st.pose[:3] - target[:3]) < 0.005
    assert rotation_angle_between(pose_to_rot(st.pose[3:6]), pose_to_rot(np.array(target[3:6]))) < np.deg2rad(
        3
    )
    assert st.gripper == target[6]
    if target[6] == 0.0:
        assert st.finger_distance < 0.005  # closed on nothing


@pytest.mark.parametrize(
    ("target", "reason"),
    [
        ([1.6, 0.0, 0.2, 0, 0, 0, 1], "unreachable"),
        ([0.5, 0.0, -0.1, 0, 0, 0, 1], "out_of_workspace"),
        ([0.5, 0.0, np.nan, 0, 0, 0, 1], "out_of_workspace"),
        ([0.1, 0.0, 0.3, 0, 0, 0, 1], "ik_failure"),  # within reach, but inside the arm's own column
    ],
)
def test_invalid_target_reports_and_keeps_still(sim: Sim, target, reason) -> None:
    sim.reset()
    before = sim.robot.state().pose.copy()
    res = sim.robot.move(np.array(target, dtype=float))
    assert res.invalid == reason and reason in INVALID_REASONS
    np.testing.assert_allclose(sim.robot.state().pose[:3], before[:3], atol=2e-3)


def test_dense_frames_recorded(sim: Sim) -> None:
    sim.reset()
    res = sim.robot.move(np.array([0.5, 0.0, 0.2, 0, 0, 0.5, 0.0]), record=lambda: sim.robot.state().frame())
    assert len(res.frames) > 10
    f = res.frames[-1]
    assert set(f) == {"pose", "gripper", "finger_distance", "qpos", "qvel"}
    assert f["pose"].shape == (7,) and f["qpos"].shape == (7,) and f["qvel"].shape == (7,)
    z = [fr["pose"][2] for fr in res.frames]
    assert z[0] > z[-1]  # descending from home (z=0.38) to 0.2


def test_arm_table_collision_aborts_move(sim: Sim) -> None:
    sim.reset()
    # Rolled 80 degrees this close to the table, the hand must hit it before the TCP arrives.
    res = sim.robot.move(np.array([0.5, 0.0, 0.02, 1.4, 0.0, 0.0, 1.0]))
    assert res.invalid == "collision"
    assert res.pos_error > 0.01
    # The arm stops where it hit instead of pressing on towards the target.
    before = sim.robot.state().pose[:3].copy()
    sim.settle(0.3)
    assert np.linalg.norm(sim.robot.state().pose[:3] - before) < 0.005
