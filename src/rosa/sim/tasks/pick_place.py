"""pick_place: "put the {object} in/on the {container}" (the paper's real-robot tasks, in sim).

Train variations are every pair of a fruit (banana, strawberry, starfruit) and a container (plate,
bowl). Held-out variants, produced only by split="unseen", follow the paper's generalisation set:
``unseen_object`` (the fruit becomes a cube), ``unseen_container`` (the container becomes a box),
``unseen_both`` (cube in box) and ``distractors`` (the two other fruits lie on the table too).

Layout per seed: container and objects at non-overlapping uniform positions in the workspace,
each with a uniform yaw. The catalogue below is shared with two_in_container.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from rosa.sim.tasks.base import (
    PRE_GRASP_HEIGHT,
    Task,
    grasp_height,
    register,
    sample_layout,
    symmetric_yaw,
    top_down,
)


@dataclass(frozen=True)
class Item:
    """A graspable object: MJCF geoms (in its body frame), footprint radius, height, grasp yaw offset."""

    name: str
    geoms: str
    radius: float  # footprint radius for layout sampling (m)
    height: float  # resting height of its top (m)
    grasp_yaw: float = 0.0  # tool yaw relative to the body's yaw for a grasp across its width
    half_width: float = 0.03  # extent across the grasp's tool x axis (what two items side by side need)
    # Rotational symmetry in plan view (1: none, 4: square, 8: eight-pointed star, 0: round): the expert grasps
    # at the equivalent yaw nearest 0 (base.symmetric_yaw), so its yaw is one the image shows.
    symmetry: int = 1


@dataclass(frozen=True)
class Container:
    name: str
    geoms: str
    radius: float  # footprint radius for layout sampling
    inner: float  # an object whose centre is within this horizontal distance counts as inside
    top: float  # rim height
    square: bool = False  # inner is a half side (checked in the container's frame), not a radius
    prep: str = "in"


def _ring_walls(n: int, r: float, h: float, t: float, rgba: str, z0: float) -> str:
    """``n`` wall segments around a circle of radius ``r`` (height ``h``, thickness ``t``)."""
    half = np.pi * r / n * 1.08
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        out.append(
            f'<geom class="object" type="box" size="{t / 2:g} {half:.4f} {h / 2:g}" '
            f'pos="{r * np.cos(a):.4f} {r * np.sin(a):.4f} {z0 + h / 2:g}" euler="0 0 {a:.4f}" rgba="{rgba}" density="800"/>'
        )
    return "\n".join(out)


ITEMS: dict[str, Item] = {
    # A gently curved banana: three capsules lying flat; grasped across its middle segment.
    "banana": Item(
        "banana",
        '<geom class="object" type="capsule" size="0.019 0.022" pos="0 0 0.019" euler="0 1.5708 0" rgba="0.96 0.84 0.18 1"/>'
        '<geom class="object" type="capsule" size="0.016 0.018" pos="0.04 0.011 0.019" euler="0 1.5708 0.5" rgba="0.96 0.84 0.18 1"/>'
        '<geom class="object" type="capsule" size="0.016 0.018" pos="-0.04 0.011 0.019" euler="0 1.5708 -0.5" rgba="0.96 0.84 0.18 1"/>'
        '<geom type="sphere" size="0.007" pos="0.068 0.027 0.019" rgba="0.35 0.25 0.1 1" class="visual"/>',
        radius=0.074,
        height=0.038,
        half_width=0.03,
    ),
    "strawberry": Item(
        "strawberry",
        # An upright ellipsoid on a short flat foot: it stands instead of rolling, and its widest
        # section is level with the lowest grasp the fingertips allow, so it hangs straight when held.
        '<geom class="object" type="ellipsoid" size="0.024 0.024 0.034" pos="0 0 0.037" rgba="0.85 0.08 0.12 1"/>'
        '<geom class="object" type="cylinder" size="0.017 0.006" pos="0 0 0.006" rgba="0.85 0.08 0.12 1"/>'
        '<geom class="visual" type="cylinder" size="0.013 0.003" pos="0 0 0.071" rgba="0.15 0.6 0.15 1"/>',
        radius=0.03,
        height=0.071,
        half_width=0.024,
        symmetry=0,
    ),
    # Starfruit: two square prisms turned 45 degrees, an eight-pointed star in plan view.
    "starfruit": Item(
        "starfruit",
        '<geom class="object" type="box" size="0.023 0.023 0.02" pos="0 0 0.02" rgba="0.72 0.86 0.22 1"/>'
        '<geom class="object" type="box" size="0.023 0.023 0.02" pos="0 0 0.02" euler="0 0 0.7854" rgba="0.72 0.86 0.22 1"/>',
        radius=0.036,
        height=0.04,
        half_width=0.033,
        symmetry=8,
    ),
    "cube": Item(
        "cube",
        '<geom class="object" type="box" size="0.025 0.025 0.025" pos="0 0 0.025" rgba="0.22 0.42 0.88 1"/>',
        radius=0.038,
        height=0.05,
        half_width=0.036,
        symmetry=4,
    ),
}

CONTAINERS: dict[str, Container] = {
    "plate": Container(
        "plate",
        '<geom class="object" type="cylinder" size="0.085 0.005" pos="0 0 0.005" rgba="0.93 0.93 0.9 1" density="1500"/>'
        '<geom class="visual" type="cylinder" size="0.06 0.0008" pos="0 0 0.0102" rgba="0.83 0.83 0.8 1"/>',
        radius=0.088,
        inner=0.07,
        top=0.011,
        prep="on",
    ),
    "bowl": Container(
        "bowl",
        '<geom class="object" type="cylinder" size="0.086 0.004" pos="0 0 0.004" rgba="0.18 0.52 0.6 1" density="1500"/>'
        + _ring_walls(16, 0.088, 0.045, 0.008, "0.18 0.52 0.6 1", 0.0),
        radius=0.097,
        inner=0.078,
        top=0.045,
    ),
    "box": Container(
        "box",
        '<geom class="object" type="box" size="0.08 0.08 0.004" pos="0 0 0.004" rgba="0.78 0.62 0.4 1" density="1000"/>'
        '<geom class="object" type="box" size="0.004 0.084 0.025" pos="0.08 0 0.025" rgba="0.72 0.56 0.35 1" density="800"/>'
        '<geom class="object" type="box" size="0.004 0.084 0.025" pos="-0.08 0 0.025" rgba="0.72 0.56 0.35 1" density="800"/>'
        '<geom class="object" type="box" size="0.08 0.004 0.025" pos="0 0.08 0.025" rgba="0.72 0.56 0.35 1" density="800"/>'
        '<geom class="object" type="box" size="0.08 0.004 0.025" pos="0 -0.08 0.025" rgba="0.72 0.56 0.35 1" density="800"/>',
        radius=0.115,
        inner=0.068,
        top=0.05,
        square=True,
    ),
}

TRAIN_ITEMS = ("banana", "strawberry", "starfruit")
TRAIN_CONTAINERS = ("plate", "bowl")


def body_xml(name: str, geoms: str) -> str:
    """A free body holding ``geoms``; placed properly by reset()."""
    return f'<body name="{name}" pos="0 0 -1"><freejoint/>{geoms}</body>'


def inside(sim, item: str, container: Container) -> bool:
    """Item's centre horizontally within the container and resting low in it (not on a rim)."""
    rel = sim.body_pos(item) - sim.body_pos(container.name)
    if container.square:
        local = sim.body_mat(container.name).T @ rel
        horiz_ok = bool(np.all(np.abs(local[:2]) < container.inner))
    else:
        horiz_ok = float(np.linalg.norm(rel[:2])) < container.inner
    return horiz_ok and rel[2] < container.top + 0.01


def item_grasp_yaw(sim, item: Item) -> float:
    """The tool yaw that grasps ``item`` across its width, reduced by its symmetry (:func:`symmetric_yaw`)."""
    return symmetric_yaw(sim.body_yaw(item.name) + item.grasp_yaw, item.symmetry)


def pick_and_place(
    sim, item: Item, container: Container, place_xy=None, place_yaw=None
) -> Iterator[np.ndarray]:
    """Keyframes: above the item, down and close, lift, over the container (turned to ``place_yaw``),
    down, open, up."""
    p = sim.body_pos(item.name)
    yaw = item_grasp_yaw(sim, item)
    z = grasp_height(item.height, item.height / 2)
    yield top_down([p[0], p[1], z + PRE_GRASP_HEIGHT], yaw, 1.0)
    yield top_down([p[0], p[1], z], yaw, 0.0)
    yield top_down([p[0], p[1], z + 0.16], yaw, 0.0)
    c = sim.body_pos(container.name) if place_xy is None else np.array([*place_xy, 0.0])
    # Lower until the item's bottom clears the rim by 2 cm (TCP sits z above the item's bottom).
    release_z = container.top + z + 0.02
    yaw = yaw if place_yaw is None else place_yaw
    # Over the drop point at carrying height first, then straight down: a diagonal descent would
    # sweep the carried item through whatever already stands in the container.
    yield top_down([c[0], c[1], z + 0.16], yaw, 0.0)
    yield top_down([c[0], c[1], release_z], yaw, 0.0)
    yield top_down([c[0], c[1], release_z], yaw, 1.0)
    yield top_down([c[0], c[1], release_z + 0.1], yaw, 1.0)


@register
class PickPlace(Task):
    name = "pick_place"
    variations = tuple(f"{i}_{c}" for i in TRAIN_ITEMS for c in TRAIN_CONTAINERS)
    unseen_variants = ("unseen_object", "unseen_container", "unseen_both", "distractors")
    max_steps = 10
    templates = {
        "*": (
            "put the {object} {prep} the {container}",
            "place the {object} {prep} the {container}",
            "pick up the {object} and put it {prep} the {container}",
            "move the {object} {prep} the {container}",
            "{object} {prep} {container}",
        )
    }

    def __init__(self, variation: str, variant: str | None = None) -> None:
        super().__init__(variation, variant)
        item, container = variation.split("_")
        self.distractors: tuple[str, ...] = ()
        if variant in ("unseen_object", "unseen_both"):
            item = "cube"
        if variant in ("unseen_container", "unseen_both"):
            container = "box"
        if variant == "distractors":
            self.distractors = tuple(i for i in TRAIN_ITEMS if i != item)
        self.item, self.container = ITEMS[item], CONTAINERS[container]

    def scene_key(self):
        return (self.item.name, self.container.name, self.distractors)

    def scene(self):
        from rosa.sim.world import SceneXML

        bodies = [
            body_xml(self.container.name, self.container.geoms),
            body_xml(self.item.name, self.item.geoms),
        ]
        bodies += [body_xml(d, ITEMS[d].geoms) for d in self.distractors]
        return SceneXML(worldbody="\n".join(bodies))

    def object_bodies(self) -> tuple[str, ...]:
        return (self.item.name, self.container.name, *self.distractors)

    def words(self) -> dict[str, str]:
        return {"object": self.item.name, "container": self.container.name, "prep": self.container.prep}

    def reset(self, sim, rng: np.random.Generator) -> None:
        names = [self.container.name, self.item.name, *self.distractors]
        radii = [self.container.radius, self.item.radius, *(ITEMS[d].radius for d in self.distractors)]
        for name, xy in zip(names, sample_layout(rng, radii), strict=True):
            sim.set_free_pose(name, [xy[0], xy[1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))

    def success(self, sim) -> bool:
        return inside(sim, self.item.name, self.container) and sim.released(self.item.name)

    def expert(self, sim) -> Iterator[np.ndarray]:
        yield from pick_and_place(sim, self.item, self.container)
