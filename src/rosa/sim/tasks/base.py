"""The Task base class, the task registry, and helpers for layouts and scripted experts.

A task is one Python file ``rosa/sim/tasks/<name>.py`` holding one :class:`Task` subclass decorated
with :func:`register`; the file name is the task name (the Gymnasium id is derived from it without
importing the file, see :mod:`rosa.sim.envs`). A Task instance lives for one episode: the env builds
it with the episode's variation and variant, compiles (and caches, keyed by :meth:`Task.scene_key`)
the model from :meth:`Task.scene`, then calls :meth:`Task.reset` to lay the scene out.

This module imports no MuJoCo so that discovering tasks stays cheap.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterator
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from rosa.core import wrap_angle

if TYPE_CHECKING:
    from rosa.sim.world import SceneXML, Sim

TASKS: dict[str, type[Task]] = {}

EXPERT_VERSION = 2
"""Bumped whenever a scripted expert changes the actions it records, so that cached demo sets are not reused
across it (``rosa.experiments.harness.runner.DemoSpec`` is keyed by it). 2: symmetric objects are grasped at the
equivalent yaw nearest 0 (:func:`symmetric_yaw`)."""


def register(cls: type[Task]) -> type[Task]:
    """Class decorator adding a Task subclass to :data:`TASKS` under ``cls.name``."""
    if not cls.name or not cls.variations:
        raise ValueError(f"{cls.__name__}: a registered Task needs a name and at least one variation")
    if cls.name in TASKS and TASKS[cls.name] is not cls:
        raise ValueError(
            f"task name {cls.name!r} registered twice ({TASKS[cls.name].__name__}, {cls.__name__})"
        )
    TASKS[cls.name] = cls
    return cls


class Task:
    """One benchmark task (or, with ``evaluable = False``, a scene for robot-state collection).

    Subclasses set the class attributes and implement :meth:`scene`, :meth:`reset`,
    :meth:`instruction`, :meth:`success` and :meth:`expert`.
    """

    name: ClassVar[str] = ""
    variations: ClassVar[tuple[str, ...]] = ()
    # Held-out variants, only ever produced by split="unseen" (e.g. "unseen_object", "distractors").
    unseen_variants: ClassVar[tuple[str, ...]] = ()
    # False for irrelevant scenes: no success predicate, no expert, not in the benchmark.
    evaluable: ClassVar[bool] = True
    # Keyframe moves an episode may take before it is truncated.
    max_steps: ClassVar[int] = 12
    # Language templates per variation ("*" = any variation); instruction() picks one with the
    # episode's rng and fills it with words().
    templates: ClassVar[dict[str, tuple[str, ...]]] = {}

    def __init__(self, variation: str, variant: str | None = None) -> None:
        if variation not in self.variations:
            raise KeyError(
                f"task {self.name!r} has no variation {variation!r}; valid: {list(self.variations)}"
            )
        if variant is not None and variant not in self.unseen_variants:
            raise KeyError(
                f"task {self.name!r} has no held-out variant {variant!r}; valid: {list(self.unseen_variants) or 'none'}"
            )
        self.variation = variation
        self.variant = variant

    # -------------------------------------------------------------- to implement
    def scene_key(self) -> Hashable:
        """Episodes with equal keys share one compiled model. Return the part of (variation, variant)
        that changes the model's *contents*; colours and poses are set in :meth:`reset` instead."""
        return (self.variation, self.variant)

    def scene(self) -> SceneXML:
        """MJCF fragments for this episode's objects (static content only)."""
        raise NotImplementedError

    def reset(self, sim: Sim, rng: np.random.Generator) -> None:
        """Randomise the layout: place free bodies, set joints and colours. The arm is already home."""
        raise NotImplementedError

    def instruction(self, rng: np.random.Generator) -> str:
        options = self.templates.get(self.variation) or self.templates.get("*")
        if not options:
            raise NotImplementedError(f"{type(self).__name__}: no templates for variation {self.variation!r}")
        return options[int(rng.integers(len(options)))].format(**self.words())

    def words(self) -> dict[str, str]:
        """Values substituted into the templates (e.g. {"object": "banana"})."""
        return {}

    def success(self, sim: Sim) -> bool:
        """The end state asked for, *including* release (gripper open, not holding anything)."""
        raise NotImplementedError

    def expert(self, sim: Sim) -> Iterator[np.ndarray]:
        """Generator of 7-DoF keyframe actions; reads privileged state lazily between yields."""
        raise NotImplementedError

    def object_bodies(self) -> tuple[str, ...]:
        """Bodies a policy must see (checked to be >= 8 px wide in the front view at 128 px)."""
        return ()

    def object_word(self, body: str) -> str:
        """What the VLM's captions call ``body`` (``rosa.pretrain``): the words a user's instruction uses."""
        return body.replace("_", " ")


class Expert:
    """The scripted expert of one episode: ``next_action(env)`` -> 7-vector, or None when done."""

    def __init__(self, plan: Iterator[np.ndarray]) -> None:
        self._plan = plan
        self.done = False

    def next_action(self, env=None) -> np.ndarray | None:
        if self.done:
            return None
        try:
            return np.asarray(next(self._plan), dtype=np.float32)
        except StopIteration:
            self.done = True
            return None


# ------------------------------------------------------------------ helpers for task authors
GRASP_CLEARANCE = 0.005  # fingertips stay this far above the table when grasping low objects
FINGERTIP_BELOW_TCP = 0.035  # fingertips reach this far below the tool centre point
PRE_GRASP_HEIGHT = 0.12  # approach from this far above the grasp


def top_down(pos, yaw: float = 0.0, gripper: float = 1.0) -> np.ndarray:
    """A 7-DoF action with the gripper pointing straight down, rotated ``yaw`` about the vertical."""
    p = np.asarray(pos, dtype=np.float64).reshape(3)
    return np.array([p[0], p[1], p[2], 0.0, 0.0, float(grasp_yaw(yaw)), gripper], dtype=np.float32)


def grasp_yaw(yaw: float) -> float:
    """A parallel gripper is symmetric under a half turn: pick the equivalent yaw in [-pi/2, pi/2)."""
    return float((wrap_angle(yaw) + np.pi / 2) % np.pi - np.pi / 2)


def symmetric_yaw(yaw: float, order: int) -> float:
    """The grasp yaw an expert should use for an object with ``order``-fold rotational symmetry in plan view: of
    its equivalent yaws the one in [-pi/order, pi/order); 0 for ``order`` 0 (round: any yaw grasps it).

    Why: a symmetric object's body frame is invisible. An expert that turns the wrist by it teaches a yaw the
    image does not show -- label noise the policy cannot learn, on the token it shares with the objects whose
    yaw does matter (measured: docs/research/2026-12-19-grasp-yaw.md).
    """
    if order < 0:
        raise ValueError(f"symmetric_yaw: order must be >= 0, got {order}")
    if order == 0:
        return 0.0
    period = 2 * np.pi / order
    return float((wrap_angle(yaw) + period / 2) % period - period / 2)


def grasp_height(object_top: float, depth: float = 0.025) -> float:
    """TCP height to grasp ``depth`` below an object's top, without the fingertips touching the table."""
    return max(object_top - depth, FINGERTIP_BELOW_TCP + GRASP_CLEARANCE)


def sample_layout(
    rng: np.random.Generator,
    radii: list[float],
    x_range: tuple[float, float] | None = None,
    y_range: tuple[float, float] | None = None,
    gap: float = 0.02,
    tries: int = 2000,
) -> list[np.ndarray]:
    """Non-overlapping (x, y) centres for discs of the given radii, each fully inside the ranges.

    Defaults to the camera-framed :data:`rosa.sim.world.WORKSPACE`. Deterministic given ``rng``.
    """
    if x_range is None or y_range is None:
        from rosa.sim.world import WORKSPACE

        x_range = x_range or WORKSPACE["x"]
        y_range = y_range or WORKSPACE["y"]
    for _ in range(tries):
        placed: list[np.ndarray] = []
        for r in radii:
            lo = np.array([x_range[0] + r, y_range[0] + r])
            hi = np.array([x_range[1] - r, y_range[1] - r])
            if np.any(hi < lo):
                raise ValueError(f"sample_layout: radius {r} does not fit in x {x_range}, y {y_range}")
            for _ in range(50):
                c = rng.uniform(lo, hi)
                if all(np.linalg.norm(c - p) >= r + q + gap for p, q in zip(placed, radii, strict=False)):
                    placed.append(c)
                    break
            else:
                break
        if len(placed) == len(radii):
            return placed
    raise ValueError(f"sample_layout: could not place {len(radii)} objects of radii {radii} without overlap")
