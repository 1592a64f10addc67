"""The env: registration, API shape, determinism, projection, errors, scenes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rosa  # noqa: F401
from rosa.core import STATE_INSTRUCTION
from rosa.sim import list_tasks, make_env


def test_gym_ids_registered_without_mujoco() -> None:
    import subprocess
    import sys

    code = "import sys, rosa.sim, gymnasium as g; print('mujoco' in sys.modules, 'rosa/PickPlace-v0' in g.registry)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["False", "True"]


def test_gym_make_reset_step() -> None:
    env = gym.make("rosa/PickPlace-v0", variation="strawberry_bowl", image_size=96)
    obs, info = env.reset(seed=3)
    assert obs["image"].shape == (96, 96, 3) and obs["image"].dtype == np.uint8
    assert obs["state"].shape == (7,) and obs["state"].dtype == np.float32
    assert "strawberry" in obs["instruction"] and "bowl" in obs["instruction"]
    assert info["variation"] == "strawberry_bowl"
    obs, reward, term, trunc, info = env.step(obs["state"])  # stay put
    assert info["invalid"] is None and info["success"] is False and reward == 0.0
    env.close()


def test_list_tasks_separates_scenes() -> None:
    bench, scenes = list_tasks(), list_tasks("scene")
    assert {"pick_place", "two_in_container", "close_jar"} <= set(bench)
    assert {"clutter", "towers", "empty"} <= set(scenes)
    assert not set(bench) & set(scenes)
    assert "banana_plate" in bench["pick_place"]


def test_unknown_task_and_variation_errors() -> None:
    with pytest.raises(KeyError, match="valid tasks.*pick_place"):
        make_env("no_such_task")
    with pytest.raises(KeyError, match="banana_plate"):
        make_env("pick_place", variation="pear_plate")
    with pytest.raises(ValueError, match="split='unseen'"):
        make_env("pick_place", variant="unseen_object")
    with pytest.raises(KeyError, match="unseen_both"):
        make_env("pick_place", split="unseen", variant="nope")
    with pytest.raises(ValueError, match="96, 336"):
        make_env("pick_place", image_size=64)


def test_determinism_by_seed(envs) -> None:
    a, b = make_env("pick_place"), make_env("pick_place")
    try:
        oa, ia = a.reset(seed=11)
        ob, ib = b.reset(seed=11)
        assert oa["image"].tobytes() == ob["image"].tobytes()
        assert oa["instruction"] == ob["instruction"] and ia["variation"] == ib["variation"]
        pa, pb = a.object_poses(), b.object_poses()
        assert all(np.array_equal(pa[k], pb[k]) for k in pa)
        oc, _ = a.reset(seed=12)
        assert oc["image"].tobytes() != oa["image"].tobytes()
        # Resetting again with the first seed reproduces it exactly, cached model or not.
        od, _ = a.reset(seed=11)
        assert od["image"].tobytes() == oa["image"].tobytes()
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("size", [96, 336])
def test_render_size(envs, size) -> None:
    env = envs("close_jar", image_size=size)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (size, size, 3)
    assert env.render().shape == (size, size, 3)
    assert env.camera_matrix().shape == (3, 4)


def test_projection_matches_render(envs) -> None:
    """The projected centre of the red jar lands on red pixels in the rendered image."""
    env = envs("close_jar", variation="red", image_size=128)
    obs, _ = env.reset(seed=5)
    jar = env.task.target
    top = env.sim.body_pos(jar) + [0, 0, 0.035]  # centre of the glass
    u, v = env.project(top[None])[0]
    img = obs["image"].astype(int)
    px = img[int(v), int(u)]
    assert px[0] > 120 and px[1] < 80 and px[2] < 80, f"pixel at projected jar centre is {px}"
    # The 3x4 matrix is consistent with project() and scales with the image size.
    p = env.camera_matrix(size=256)
    h = p @ np.append(top, 1.0)
    np.testing.assert_allclose(h[:2] / h[2], [2 * u, 2 * v], atol=1e-6)


def test_dense_trajectory_and_current_frame() -> None:
    env = make_env("pick_place", record_dense=True, dense_images=True, image_size=96)
    try:
        env.reset(seed=0)
        start = env.current_frame()
        a = env.robot_state().pose.copy()
        a[2] -= 0.1
        _, _, _, _, info = env.step(a)
        traj = info["trajectory"]
        assert len(traj) > 5
        np.testing.assert_array_equal(traj[0]["pose"], start["pose"])
        assert traj[-1]["image"].shape == (96, 96, 3)
        assert abs(traj[-1]["pose"][2] - a[2]) < 0.005
    finally:
        env.close()


def test_invalid_action_never_raises(envs) -> None:
    env = envs("pick_place")
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.array([2.0, 0, 0.2, 0, 0, 0, 1]))
    assert info["invalid"] == "unreachable" and not term
    _, _, _, _, info = env.step(np.full(7, np.nan))
    assert info["invalid"] == "out_of_workspace"
    with pytest.raises(ValueError, match="7 values"):
        env.step(np.zeros(6))


def test_contacts_and_object_poses(envs) -> None:
    env = envs("pick_place", variation="banana_plate")
    env.reset(seed=2)
    assert env.contacts() == []
    poses = env.object_poses()
    assert set(poses) == {"banana", "plate"} and all(v.shape == (7,) for v in poses.values())
    p = env.sim.body_pos("banana")
    yaw = env.sim.body_yaw("banana")
    from rosa.sim.tasks.base import top_down

    env.step(top_down([p[0], p[1], 0.04], yaw, 0.0))  # grasp it
    assert {("panda0_leftfinger", "banana"), ("panda0_rightfinger", "banana")} <= set(env.contacts())


@pytest.mark.parametrize("scene", ["clutter", "towers", "empty"])
def test_irrelevant_scenes(scene) -> None:
    from rosa.sim.tasks.pick_place import CONTAINERS, ITEMS

    env = make_env(scene)
    try:
        obs, info = env.reset(seed=0)
        assert obs["instruction"] == STATE_INSTRUCTION and info["evaluable"] is False
        names = set(env.object_poses()) | {env.sim.model.body(i).name for i in range(env.sim.model.nbody)}
        assert not names & (set(ITEMS) | set(CONTAINERS) | {"jar_a", "jar_b", "lid"})
        with pytest.raises(ValueError, match="no expert"):
            env.expert()
        _, _, _, _, info = env.step(np.array([0.5, 0.1, 0.25, 0, 0, 0.3, 0.0]))
        assert info["invalid"] is None and info["success"] is False
    finally:
        env.close()
