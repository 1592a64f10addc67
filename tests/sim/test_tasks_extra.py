"""open_drawer, put_item_in_drawer, slide_block, push_buttons, turn_tap: they build and render, the
experts succeed, objects are visible, and the success predicates reject the start and wrong end states."""

from __future__ import annotations

import numpy as np
import pytest

import rosa  # noqa: F401
from rosa.sim.tasks import load_all
from rosa.sim.tasks.base import top_down

TASKS = load_all()
EXTRA = ("open_drawer", "put_item_in_drawer", "slide_block", "push_buttons", "turn_tap")


def _other(task: str, variation: str) -> str:
    """A different variation of ``task`` (for push_buttons: the same colours in reverse order)."""
    if task == "push_buttons" and "_" in variation:
        return "_".join(reversed(variation.split("_")))
    vs = TASKS[task].variations
    return vs[(vs.index(variation) + 1) % len(vs)]


def _wrong_task(env, task: str):
    """A task instance asking for a different variation, sharing the episode's layout state."""
    t = TASKS[task](_other(task, env.task.variation))
    if task == "push_buttons":
        t.colours, t.pressed = list(env.task.colours), list(env.task.pressed)
    return t


@pytest.mark.parametrize("task", EXTRA)
def test_builds_renders_and_expert_succeeds(envs, run_expert, task) -> None:
    env = envs(task, image_size=128)
    for seed in range(200, 205):
        obs, info = env.reset(seed=seed)
        assert obs["image"].shape == (128, 128, 3) and obs["image"].dtype == np.uint8
        assert obs["image"].std() > 5  # not a blank frame
        assert info["variant"] is None and obs["instruction"]
        assert not env.task.success(env.sim), f"{task} seed {seed}: success at reset"
        last = run_expert(env, seed)
        assert last["success"], f"{task} seed {seed} ({env.task.variation}): expert failed, {last}"
        # The same end state does not satisfy another variation's instruction.
        if task == "push_buttons" and len(env.task.sequence) == 1:
            continue  # a single press: reversing changes nothing; covered by test_push_buttons_order
        assert not _wrong_task(env, task).success(env.sim), f"{task} seed {seed}: wrong variation succeeds"


@pytest.mark.parametrize("task", EXTRA)
def test_objects_at_least_8px_at_128(envs, task) -> None:
    env = envs(task, image_size=128)
    for seed in range(3):
        env.reset(seed=seed)
        for body in env.task.object_bodies():
            w, h = env.pixel_extent(body)
            assert min(w, h) >= 8, f"{task} seed {seed}: {body} spans only {w:.1f}x{h:.1f} px"


@pytest.mark.parametrize("task", EXTRA)
def test_same_seed_same_scene_and_instruction(envs, task) -> None:
    env = envs(task, image_size=128)
    a, ia = env.reset(seed=11)
    b, ib = env.reset(seed=11)
    assert ia["instruction"] == ib["instruction"] and ia["variation"] == ib["variation"]
    assert np.array_equal(a["image"], b["image"])


def test_open_drawer_needs_release_and_distance(envs) -> None:
    env = envs("open_drawer", image_size=128, variation="middle")
    env.reset(seed=3)
    sim, task = env.sim, env.task
    sim.set_joint_qpos("middle_slide", 0.05)  # not far enough
    sim.forward()
    assert not task.success(sim)
    sim.set_joint_qpos("middle_slide", 0.12)
    sim.set_joint_qpos("top_slide", 0.12)  # two drawers out: not what was asked
    sim.forward()
    assert not task.success(sim)
    sim.set_joint_qpos("top_slide", 0.0)
    sim.forward()
    assert task.success(sim)


def test_push_buttons_order(envs) -> None:
    env = envs("push_buttons", image_size=128, variation="red_green")
    env.reset(seed=5)
    task = env.task
    assert env.instruction
    assert task.words()["seq_the_button"] == "red button, then the green button"
    # Press green first, then red: the presses are registered in that (wrong) order.
    for colour in ("green", "red"):
        p = env.sim.body_pos(f"button{task.colours.index(colour)}")
        for z in (0.12, 0.057, 0.12):
            _, _, term, _, info = env.step(top_down([p[0], p[1], z], 0.0, 0.0))
    assert task.pressed == ["green", "red"] and not info["success"] and not term


def test_slide_block_rejects_pick_and_place(envs) -> None:
    env = envs("slide_block", image_size=128, variation="blue")
    env.reset(seed=4)
    b = env.sim.body_pos("block")
    t = env.sim.body_pos("target_blue")
    yaw = env.sim.body_yaw("block")
    info = {}
    for a in (
        top_down([b[0], b[1], 0.14], yaw, 1.0),
        top_down([b[0], b[1], 0.045], yaw, 0.0),
        top_down([b[0], b[1], 0.14], yaw, 0.0),
        top_down([t[0], t[1], 0.05], yaw, 0.0),
        top_down([t[0], t[1], 0.05], yaw, 1.0),
        top_down([t[0], t[1], 0.14], yaw, 1.0),
    ):
        _, _, _, _, info = env.step(a)
    assert env.task.lifted
    assert np.all(np.abs((env.sim.body_pos("block") - t)[:2]) < 0.045)  # it is on the square...
    assert not info["success"]  # ...but was carried, not slid


@pytest.mark.parametrize(
    ("task", "variant"),
    [(t, v) for t in EXTRA for v in TASKS[t].unseen_variants],
)
def test_held_out_variants(envs, run_expert, task, variant) -> None:
    env = envs(task, image_size=128, split="unseen", variant=variant)
    _, info = env.reset(seed=21)
    assert info["variant"] == variant and info["split"] == "unseen"
    for body in env.task.object_bodies():
        assert min(env.pixel_extent(body)) >= 8
    assert run_expert(env, 21)["success"]


def test_train_split_never_produces_held_out_variants(envs) -> None:
    for task in ("slide_block", "push_buttons", "put_item_in_drawer"):
        env = envs(task, image_size=128)
        for seed in range(10):
            _, info = env.reset(seed=seed)
            assert info["variant"] is None
        bodies = set(env.task.object_bodies())
        assert not bodies & {"mug", "can", "button3"}
    assert envs("push_buttons", image_size=128).task.n_buttons == 3
