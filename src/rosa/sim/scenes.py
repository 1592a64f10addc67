"""Irrelevant scenes for robot-state collection (paper Tab. 6, "irrelevant" rows).

These share the table, robot and cameras with the benchmark but contain **none** of its objects:
no fruit, cube, plate, bowl, box, jar or lid, and none of their colours (shapes here are upright
pegs, ellipsoid pebbles, flat tiles and block towers in pink, cyan, brown, olive, lavender and
charcoal). They behave like an env (``make_env("clutter")``) but are not evaluable: no expert, no
success, and the instruction is always :data:`rosa.core.STATE_INSTRUCTION`. ``list_tasks("scene")``
lists them; ``list_tasks()`` (the benchmark) does not.

Layout per seed: positions uniform over the workspace without overlap, yaw uniform, colours drawn
from the palette; the number of items is fixed by the variation.
"""

from __future__ import annotations

import numpy as np

from rosa.core import STATE_INSTRUCTION
from rosa.sim.tasks.base import Task, sample_layout

PALETTE = {
    "pink": (1.0, 0.5, 0.75),
    "cyan": (0.3, 0.85, 0.9),
    "brown": (0.45, 0.3, 0.15),
    "olive": (0.5, 0.5, 0.12),
    "lavender": (0.72, 0.62, 0.92),
    "charcoal": (0.2, 0.2, 0.22),
}

# (MJCF geoms for one item named {n}, footprint radius): shapes unlike any benchmark object.
SHAPES: tuple[tuple[str, float], ...] = (
    ('<geom name="{n}_g" class="object" type="cylinder" size="0.012 0.05" pos="0 0 0.05"/>', 0.03),  # peg
    (
        '<geom name="{n}_g" class="object" type="ellipsoid" size="0.035 0.022 0.015" pos="0 0 0.015"/>',
        0.04,
    ),  # pebble
    ('<geom name="{n}_g" class="object" type="box" size="0.045 0.03 0.006" pos="0 0 0.006"/>', 0.055),  # tile
    (
        '<geom name="{n}_g" class="object" type="capsule" size="0.015 0.03" pos="0 0 0.045"/>',
        0.03,
    ),  # standing capsule
)

SCENES: dict[str, type[Task]] = {}


def _register_scene(cls: type[Task]) -> type[Task]:
    SCENES[cls.name] = cls
    return cls


class StateScene(Task):
    """Base of the irrelevant scenes: no expert, no success, fixed state-estimation instruction."""

    evaluable = False
    max_steps = 1000

    def instruction(self, rng: np.random.Generator) -> str:
        return STATE_INSTRUCTION

    def success(self, sim) -> bool:
        return False

    def expert(self, sim):
        raise ValueError(f"{self.name!r} is a state-collection scene: it has no expert")


@_register_scene
class Clutter(StateScene):
    """Loose items scattered on the table; the robot may touch them (they are free bodies)."""

    name = "clutter"
    variations = ("sparse", "dense")
    COUNTS = {"sparse": 3, "dense": 6}

    def scene_key(self):
        return self.variation

    def _items(self) -> list[tuple[str, str, float]]:
        n = self.COUNTS[self.variation]
        return [(f"item{i}", *SHAPES[i % len(SHAPES)]) for i in range(n)]

    def scene(self):
        from rosa.sim.world import SceneXML

        bodies = [
            f'<body name="{n}" pos="0 0 -1"><freejoint/>{g.format(n=n)}</body>' for n, g, _ in self._items()
        ]
        return SceneXML(worldbody="\n".join(bodies))

    def object_bodies(self) -> tuple[str, ...]:
        return tuple(n for n, _, _ in self._items())

    def reset(self, sim, rng: np.random.Generator) -> None:
        items = self._items()
        colours = list(PALETTE.values())
        for (name, _, _), xy in zip(items, sample_layout(rng, [r for _, _, r in items]), strict=True):
            sim.set_free_pose(name, [xy[0], xy[1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))
            sim.set_rgba(f"{name}_g", (*colours[int(rng.integers(len(colours)))], 1.0))


@_register_scene
class Towers(StateScene):
    """Static towers of flat slabs (fixtures the arm must avoid), a different set-up entirely."""

    name = "towers"
    variations = ("two", "three")
    COUNTS = {"two": 2, "three": 3}
    LEVELS = 4

    def scene_key(self):
        return self.variation

    def scene(self):
        from rosa.sim.world import SceneXML

        bodies = []
        for t in range(self.COUNTS[self.variation]):
            slabs = "".join(
                f'<geom name="tower{t}_s{k}" class="fixture" type="box" size="0.03 0.03 0.012" '
                f'pos="0 0 {0.012 + 0.024 * k:g}" euler="0 0 {0.35 * k:g}"/>'
                for k in range(self.LEVELS)
            )
            bodies.append(f'<body name="tower{t}" pos="0.5 0 0">{slabs}</body>')
        return SceneXML(worldbody="\n".join(bodies))

    def object_bodies(self) -> tuple[str, ...]:
        return tuple(f"tower{t}" for t in range(self.COUNTS[self.variation]))

    def reset(self, sim, rng: np.random.Generator) -> None:
        colours = list(PALETTE.values())
        n = self.COUNTS[self.variation]
        for t, xy in enumerate(sample_layout(rng, [0.05] * n, gap=0.06)):
            sim.set_body_pose(f"tower{t}", [xy[0], xy[1], 0.0], yaw=float(rng.uniform(-np.pi, np.pi)))
            for k in range(self.LEVELS):
                sim.set_rgba(f"tower{t}_s{k}", (*colours[int(rng.integers(len(colours)))], 1.0))


@_register_scene
class Empty(StateScene):
    """Nothing but the table: the arm alone."""

    name = "empty"
    variations = ("plain",)

    def scene_key(self):
        return "empty"

    def scene(self):
        from rosa.sim.world import SceneXML

        return SceneXML()

    def reset(self, sim, rng: np.random.Generator) -> None:
        return None
