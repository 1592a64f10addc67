"""The Meta-World task registry: ML10's tasks by our names, their instructions, and their Gymnasium ids.

The training tasks are Meta-World's ML10 training tasks and the held-out (``split="unseen"``) tasks are ML10's test
tasks, both read from the package's own benchmark definition (``metaworld.env_dict.ML10_V3``, what
``metaworld.ML10`` builds from). Task names are ``mw_`` plus the Meta-World name without its version
(``pick-place-v3`` -> ``mw_pick_place``), Gymnasium ids ``rosa/MwPickPlace-v0`` (registered when
:mod:`rosa.sim.metaworld` is imported; :func:`rosa.sim.list_tasks` imports it). Every task has one variation,
``default``: Meta-World randomises object and goal positions per episode from the reset seed. A held-out task has the
one held-out variant ``held_out_task`` and can only be made with ``split="unseen"``, so no training collection sees it.

Without the optional ``metaworld`` package the registry is empty: nothing is listed or registered.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

import gymnasium as gym

from rosa.sim.spaces import gym_id

PREFIX = "mw_"
VARIATION = "default"
HELD_OUT_VARIANT = "held_out_task"

# Several phrasings per task; keyed by the Meta-World name so that a renamed or missing task fails loudly.
INSTRUCTIONS: dict[str, tuple[str, ...]] = {
    "reach-v3": ("reach the goal position", "move your hand to the target", "go to the goal point"),
    "push-v3": (
        "push the puck to the goal",
        "slide the puck to the target",
        "push the block to the goal spot",
    ),
    "pick-place-v3": (
        "pick up the puck and place it at the goal",
        "grasp the puck and put it on the target",
        "move the puck to the goal through the air",
    ),
    "door-open-v3": ("open the door", "pull the door open", "swing the door open by its handle"),
    "drawer-close-v3": ("close the drawer", "push the drawer shut", "slide the drawer closed"),
    "button-press-topdown-v3": (
        "press the button from the top",
        "push the button down",
        "press down on the button",
    ),
    "peg-insert-side-v3": (
        "insert the peg into the hole from the side",
        "put the peg in the hole",
        "pick up the peg and push it into the hole",
    ),
    "window-open-v3": ("open the window", "slide the window open", "push the window sideways to open it"),
    "sweep-v3": (
        "sweep the puck off the table",
        "push the puck off the edge",
        "sweep the block off the table",
    ),
    "basketball-v3": (
        "put the ball into the basket",
        "dunk the basketball",
        "pick up the ball and drop it in the hoop",
    ),
    "drawer-open-v3": ("open the drawer", "pull the drawer open", "slide the drawer out"),
    "door-close-v3": ("close the door", "push the door shut", "swing the door closed"),
    "shelf-place-v3": (
        "place the puck on the shelf",
        "put the block onto the shelf",
        "pick up the puck and set it on the shelf",
    ),
    "sweep-into-v3": (
        "sweep the puck into the hole",
        "push the puck into the hole",
        "slide the block into the hole",
    ),
    "lever-pull-v3": ("pull the lever up", "raise the lever", "lift the lever"),
}

# Tasks whose keyframe replay falls short of 95 % (results/metaworld/replay.md says why): not offered.
EXCLUDED: frozenset[str] = frozenset({"mw_sweep_into", "mw_lever_pull"})


def left_out(names: Iterable[str]) -> str:
    """For an error about unknown task names: which of them ML10 has but rosa leaves out, and why ("" if none)."""
    out = sorted(set(names) & EXCLUDED)
    if not out:
        return ""
    return (
        f"; {out} left out of the Meta-World tasks because their keyframe replay falls short of 95 % "
        "(docs/benchmark.md, Meta-World)"
    )


def available() -> bool:
    """Whether the optional ``metaworld`` package can be imported (``pip install --no-deps metaworld``)."""
    try:
        import metaworld  # noqa: F401
    except ImportError:
        return False
    return True


def task_name(env_name: str) -> str:
    """``pick-place-v3`` -> ``mw_pick_place``."""
    return PREFIX + env_name.rsplit("-v", 1)[0].replace("-", "_")


@dataclass(frozen=True)
class MetaWorldTask:
    """One Meta-World task as the task registry sees it (the attributes :func:`rosa.sim.list_tasks` reads)."""

    name: str
    env_name: str
    held_out: bool
    instructions: tuple[str, ...]
    evaluable: bool = True
    max_steps: int = 25  # keyframe moves per episode, as for our tabletop tasks

    @property
    def variations(self) -> tuple[str, ...]:
        return (VARIATION,)

    @property
    def unseen_variants(self) -> tuple[str, ...]:
        return (HELD_OUT_VARIANT,) if self.held_out else ()


@lru_cache(maxsize=1)
def ml10_tasks() -> dict[str, MetaWorldTask]:
    """``{name: task}``: all of ML10's training tasks, then its held-out test tasks; empty without ``metaworld``."""
    if not available():
        return {}
    # The optional extra: imported only once available() has said it is there.
    from metaworld.env_dict import ML10_V3

    out = {}
    for split, held_out in (("train", False), ("test", True)):
        for env_name in ML10_V3[split]:
            if env_name not in INSTRUCTIONS:
                raise KeyError(
                    f"Meta-World task {env_name!r} of ML10 has no instructions in rosa.sim.metaworld"
                )
            name = task_name(env_name)
            out[name] = MetaWorldTask(name, env_name, held_out, INSTRUCTIONS[env_name])
    return out


def tasks() -> dict[str, MetaWorldTask]:
    """The ML10 tasks rosa offers (:func:`ml10_tasks` without :data:`EXCLUDED`): listed, registered, collectable."""
    return {k: v for k, v in ml10_tasks().items() if k not in EXCLUDED}


def gym_ids() -> dict[str, str]:
    """``{task: Gymnasium id}`` of every Meta-World task."""

    return {name: gym_id(name) for name in tasks()}


def _register_gym_ids() -> None:
    # An entry-point string, so registering loads no env code; the package front re-exports MetaWorldEnv.
    for name, tid in gym_ids().items():
        if tid not in gym.registry:
            gym.register(id=tid, entry_point="rosa.sim.metaworld:MetaWorldEnv", kwargs={"task": name})


_register_gym_ids()
