"""pick_place, two_in_container, close_jar: experts succeed, objects are visible, success needs release."""

from __future__ import annotations

import numpy as np
import pytest

import rosa  # noqa: F401
from rosa.sim import make_env
from rosa.sim.tasks import load_all
from rosa.sim.tasks.base import top_down

TASKS = load_all()

MY_TASKS = ("pick_place", "two_in_container", "close_jar")


@pytest.mark.parametrize("task", MY_TASKS)
def test_expert_succeeds_on_five_seeds(envs, run_expert, task) -> None:
    env = envs(task)
    results = [run_expert(env, seed) for seed in range(100, 105)]
    assert all(r["success"] for r in results), [(r.get("invalid"), r["success"]) for r in results]


@pytest.mark.parametrize("variant", TASKS["pick_place"].unseen_variants)
def test_pick_place_held_out_variants(envs, run_expert, variant) -> None:
    env = envs("pick_place", split="unseen", variant=variant)
    for seed in (7, 8):
        _, info = env.reset(seed=seed)
        assert info["variant"] == variant and info["split"] == "unseen"
        assert run_expert(env, seed)["success"]
    task = env.task
    if variant in ("unseen_object", "unseen_both"):
        assert task.item.name == "cube"
    if variant in ("unseen_container", "unseen_both"):
        assert task.container.name == "box"
    if variant == "distractors":
        assert len(task.distractors) == 2


def test_train_split_never_produces_held_out_objects(envs) -> None:
    env = envs("pick_place")
    for seed in range(30):
        _, info = env.reset(seed=seed)
        assert info["variant"] is None
        assert env.task.item.name != "cube" and env.task.container.name != "box" and not env.task.distractors


@pytest.mark.parametrize("task", MY_TASKS)
def test_objects_at_least_8px_at_128(envs, task) -> None:
    env = envs(task, image_size=128)
    for seed in range(6):
        env.reset(seed=seed)
        for body in env.task.object_bodies():
            w, h = env.pixel_extent(body)
            assert min(w, h) >= 8, f"{task} seed {seed}: {body} spans only {w:.1f}x{h:.1f} px"


def test_small_objects_in_every_pick_place_variant_visible(envs) -> None:
    env = envs("pick_place", split="unseen", variant="unseen_both")
    env.reset(seed=0)
    # The smallest graspables at the far corner of the workspace (worst case for the camera).
    for body in ("cube",):
        env.sim.set_free_pose(body, [0.35, 0.2, 0.0])
        env.sim.forward()
        assert min(env.pixel_extent(body)) >= 8


def test_instructions_vary_with_seed(envs) -> None:
    env = envs("close_jar", variation="green")
    phrasings = {env.reset(seed=s)[0]["instruction"] for s in range(12)}
    assert len(phrasings) >= 3 and all("green" in p for p in phrasings)


def test_success_requires_release(envs) -> None:
    env = envs("pick_place", variation="strawberry_bowl")
    env.reset(seed=4)
    ex = env.expert()
    for _ in range(3):  # above, grasp, lift
        env.step(ex.next_action(env))
    c = env.sim.body_pos("bowl")
    yaw = env.sim.body_yaw("strawberry")
    # Hold the strawberry down inside the bowl without letting go.
    _, _, term, _, info = env.step(top_down([c[0], c[1], 0.045 + 0.012], yaw, 0.0))
    from rosa.sim.tasks.pick_place import inside

    assert inside(env.sim, "strawberry", env.task.container) and env.sim.grasped("strawberry")
    assert not info["success"] and not term
    _, reward, term, _, info = env.step(top_down([c[0], c[1], 0.057], yaw, 1.0))
    assert info["success"] and term and reward == 1.0


def test_close_jar_wrong_jar_is_failure(envs) -> None:
    env = envs("close_jar", variation="blue")
    env.reset(seed=3)
    env.task.target = (
        "jar_b" if env.task.target == "jar_a" else "jar_a"
    )  # the expert now closes the other jar
    ex = env.expert()
    while (a := ex.next_action(env)) is not None:
        env.step(a)
    env.task.target = "jar_b" if env.task.target == "jar_a" else "jar_a"
    assert not env.task.success(env.sim)


def test_layout_within_workspace(envs) -> None:
    from rosa.sim.world import WORKSPACE

    env = envs("two_in_container")
    for seed in range(10):
        env.reset(seed=seed)
        for body in env.task.object_bodies():
            x, y, _ = env.sim.body_pos(body)
            assert WORKSPACE["x"][0] <= x <= WORKSPACE["x"][1] and WORKSPACE["y"][0] <= y <= WORKSPACE["y"][1]
            assert np.isfinite(x)


def test_make_env_variation_none_samples_all(envs) -> None:
    env = envs("pick_place")
    seen = {env.reset(seed=s)[1]["variation"] for s in range(40)}
    assert seen == set(TASKS["pick_place"].variations)


def test_two_in_container_unseen_box(run_expert) -> None:
    env = make_env("two_in_container", split="unseen")
    try:
        assert run_expert(env, 1)["success"] and env.task.container.name == "box"
    finally:
        env.close()


def test_symmetric_yaw_is_the_equivalent_yaw_nearest_zero() -> None:
    from rosa.sim.tasks.base import symmetric_yaw

    deg = np.radians
    assert symmetric_yaw(deg(123.0), 0) == 0.0  # round: any yaw
    assert symmetric_yaw(deg(50.0), 8) == pytest.approx(deg(5.0))  # eight-pointed star: period 45
    assert symmetric_yaw(deg(-40.0), 8) == pytest.approx(deg(5.0))
    assert symmetric_yaw(deg(100.0), 4) == pytest.approx(deg(10.0))  # square: period 90
    assert symmetric_yaw(deg(200.0), 1) == pytest.approx(deg(-160.0))  # no symmetry: only wrapped
    with pytest.raises(ValueError, match="order"):
        symmetric_yaw(0.0, -1)


def _first_yaw(env, seed: int, body_yaw: float | None = None) -> float:
    """The expert's pre-grasp yaw, with the item turned to ``body_yaw`` first where given."""
    env.reset(seed=seed)
    item = env.task.item.name
    if body_yaw is not None:
        env.sim.set_free_pose(item, env.sim.body_pos(item), yaw=body_yaw)
        env.sim.forward()
    return float(next(env.task.expert(env.sim))[5])


def test_pick_place_expert_yaw_is_one_the_image_shows(envs) -> None:
    """Round and star-shaped items look the same turned by their symmetry, so the expert's yaw must be too; the
    banana's follows its body."""
    berry, star, banana = (
        envs("pick_place", variation=f"{i}_plate") for i in ("strawberry", "starfruit", "banana")
    )
    for seed in range(3):
        assert _first_yaw(berry, seed) == 0.0
        assert _first_yaw(berry, seed, 0.7) == 0.0
        y = _first_yaw(star, seed, 0.3)
        assert abs(y) <= np.pi / 8 + 1e-6
        assert _first_yaw(star, seed, 0.3 + np.pi / 4) == pytest.approx(y, abs=1e-4)
        assert _first_yaw(banana, seed, 0.3) == pytest.approx(0.3, abs=1e-4)
        assert _first_yaw(banana, seed, 0.3 + np.pi / 4) == pytest.approx(0.3 + np.pi / 4, abs=1e-4)
