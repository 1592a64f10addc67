"""two_in_container: long-horizon "put the {first} and the {second} in the {container}".

The paper's *Banana and Strawberry in Bowl*, widened to other fruit pairs. The expert moves the
first-named item, then the second, dropping them on opposite sides of the centre along the line
that the second release's fingers do *not* open along (so opening them cannot knock the first item),
with the first item turned lengthwise across that line. Success: both inside the
container and neither held. Held-out variant ``unseen_container`` swaps the container for a box.

Layout per seed: container and both items at non-overlapping uniform positions in the workspace,
uniform yaws.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rosa.sim.tasks.base import Task, register, sample_layout
from rosa.sim.tasks.pick_place import CONTAINERS, ITEMS, body_xml, inside, item_grasp_yaw, pick_and_place


@register
class TwoInContainer(Task):
    name = "two_in_container"
    variations = (
        "banana_strawberry_bowl",
        "strawberry_starfruit_bowl",
        "banana_starfruit_bowl",
        "strawberry_starfruit_plate",
    )
    unseen_variants = ("unseen_container",)
    max_steps = 16
    templates = {
        "*": (
            "put the {first} and the {second} {prep} the {container}",
            "place both the {first} and the {second} {prep} the {container}",
            "put the {first} {prep} the {container}, then the {second}",
            "{first} and {second} {prep} {container}",
        )
    }

    def __init__(self, variation: str, variant: str | None = None) -> None:
        super().__init__(variation, variant)
        first, second, container = variation.split("_")
        if variant == "unseen_container":
            container = "box"
        self.items = (ITEMS[first], ITEMS[second])
        self.container = CONTAINERS[container]

    def scene_key(self):
        return (self.items[0].name, self.items[1].name, self.container.name)

    def scene(self):
        from rosa.sim.world import SceneXML

        bodies = [body_xml(self.container.name, self.container.geoms)]
        bodies += [body_xml(i.name, i.geoms) for i in self.items]
        return SceneXML(worldbody="\n".join(bodies))

    def object_bodies(self) -> tuple[str, ...]:
        return (self.container.name, *(i.name for i in self.items))

    def words(self) -> dict[str, str]:
        a, b = self.items
        return {
            "first": a.name,
            "second": b.name,
            "container": self.container.name,
            "prep": self.container.prep,
        }

    def reset(self, sim, rng: np.random.Generator) -> None:
        names = [self.container.name, *(i.name for i in self.items)]
        radii = [self.container.radius, *(i.radius for i in self.items)]
        for name, xy in zip(names, sample_layout(rng, radii), strict=True):
            sim.set_free_pose(name, [xy[0], xy[1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))

    def success(self, sim) -> bool:
        return all(inside(sim, i.name, self.container) and sim.released(i.name) for i in self.items)

    def expert(self, sim) -> Iterator[np.ndarray]:
        first, second = self.items
        c = sim.body_pos(self.container.name)[:2]
        yaw2 = item_grasp_yaw(sim, second)
        along = np.array([np.cos(yaw2), np.sin(yaw2)])  # tool x of the second grasp: fingers open across it
        # The first item's long axis (tool x) goes across `along`: it then only needs its width there.
        gap = 0.0075  # each side of the centre: 1.5 cm between the two items
        yield from pick_and_place(
            sim,
            first,
            self.container,
            place_xy=c + (first.half_width + gap) * along,
            place_yaw=yaw2 + np.pi / 2,
        )
        yield from pick_and_place(sim, second, self.container, place_xy=c - (second.half_width + gap) * along)
