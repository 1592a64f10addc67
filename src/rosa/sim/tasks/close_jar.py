"""close_jar: "close the {colour} jar" — put the lid on the jar of the named colour, gripper empty.

Two jars of different colours (the target colour is the variation; the other jar's colour is drawn
from the rest of the palette per seed) and one lid. The lid is a cap whose skirt drops over the jar's
neck, which leaves about 4 mm of horizontal tolerance. Success: the lid sits on the target jar
(centred within 1.2 cm, upright, resting on the shoulder) and the gripper is open and not touching it.

Layout per seed: jars and lid at non-overlapping uniform positions in the workspace. One compiled
model serves every variation: colours are set at reset.
"""

from __future__ import annotations

from collections.abc import Iterator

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
from rosa.sim.tasks.pick_place import _ring_walls, body_xml

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "green": (0.15, 0.65, 0.2),
    "blue": (0.15, 0.3, 0.85),
    "yellow": (0.92, 0.82, 0.12),
    "purple": (0.55, 0.2, 0.7),
    "orange": (0.95, 0.5, 0.1),
}
JAR_BODY_H, JAR_R = 0.07, 0.032  # glass body: height, radius
NECK_R, NECK_H = 0.02, 0.015
LID_SKIRT_R, LID_SKIRT_H, LID_TOP_T = 0.029, 0.02, 0.02  # a tall solid top gives the pads a cylinder to hold
LID_HEIGHT = LID_SKIRT_H + LID_TOP_T


def _jar(name: str) -> str:
    return body_xml(
        name,
        f'<geom name="{name}_glass" class="object" type="cylinder" size="{JAR_R} {JAR_BODY_H / 2}" pos="0 0 {JAR_BODY_H / 2}" '
        f'rgba="1 1 1 1" density="600"/>'
        f'<geom name="{name}_neck" class="object" type="cylinder" size="{NECK_R} {NECK_H / 2}" pos="0 0 {JAR_BODY_H + NECK_H / 2}" '
        f'rgba="0.85 0.85 0.85 1"/>',
    )


LID_GEOMS = (
    _ring_walls(12, LID_SKIRT_R, LID_SKIRT_H, 0.006, "0.7 0.7 0.72 1", 0.0)
    + f'<geom class="object" type="cylinder" size="{LID_SKIRT_R + 0.003} {LID_TOP_T / 2}" '
    f'pos="0 0 {LID_SKIRT_H + LID_TOP_T / 2}" rgba="0.62 0.62 0.65 1"/>'
)


@register
class CloseJar(Task):
    name = "close_jar"
    variations = tuple(PALETTE)
    max_steps = 8
    templates = {
        "*": (
            "close the {colour} jar",
            "put the lid on the {colour} jar",
            "screw the lid onto the {colour} jar",
            "cover the {colour} jar with the lid",
            "close the {colour} jar with the lid",
        )
    }

    def scene_key(self):
        return "jars"

    def scene(self):
        from rosa.sim.world import SceneXML

        return SceneXML(worldbody="\n".join([_jar("jar_a"), _jar("jar_b"), body_xml("lid", LID_GEOMS)]))

    def object_bodies(self) -> tuple[str, ...]:
        return ("jar_a", "jar_b", "lid")

    def words(self) -> dict[str, str]:
        return {"colour": self.variation}

    def reset(self, sim, rng: np.random.Generator) -> None:
        others = [c for c in PALETTE if c != self.variation]
        self.other = others[int(rng.integers(len(others)))]
        # Which body carries the target colour is random too, so "jar_a" means nothing to a policy.
        self.target = "jar_a" if rng.random() < 0.5 else "jar_b"
        distractor = "jar_b" if self.target == "jar_a" else "jar_a"
        sim.set_rgba(f"{self.target}_glass", (*PALETTE[self.variation], 1.0))
        sim.set_rgba(f"{distractor}_glass", (*PALETTE[self.other], 1.0))
        for name, xy in zip(
            ("jar_a", "jar_b", "lid"), sample_layout(rng, [0.045, 0.045, 0.045], gap=0.03), strict=True
        ):
            sim.set_free_pose(name, [xy[0], xy[1], 0.0005], yaw=float(rng.uniform(-np.pi, np.pi)))

    def success(self, sim) -> bool:
        rel = sim.body_pos("lid") - sim.body_pos(self.target)
        upright = sim.body_mat("lid")[2, 2] > 0.97
        seated = abs(rel[2] - JAR_BODY_H) < 0.008
        return bool(np.linalg.norm(rel[:2]) < 0.012 and upright and seated and sim.released("lid"))

    def expert(self, sim) -> Iterator[np.ndarray]:
        p = sim.body_pos("lid")
        yaw = symmetric_yaw(sim.body_yaw("lid"), 0)  # the lid is round: its body yaw is invisible
        z = grasp_height(LID_HEIGHT, 0.02)
        yield top_down([p[0], p[1], z + PRE_GRASP_HEIGHT], yaw, 1.0)
        yield top_down([p[0], p[1], z], yaw, 0.0)
        above = JAR_BODY_H + NECK_H + z + 0.03  # skirt clears the neck by 3 cm
        yield top_down([p[0], p[1], above + 0.03], yaw, 0.0)
        # Aim the *lid* (not the gripper) at the jar: the lid may sit off-centre between the fingers.
        offset = sim.robot.tcp()[0][:2] - sim.body_pos("lid")[:2]
        jar = sim.body_pos(self.target)
        jar[:2] += offset
        yield top_down([jar[0], jar[1], above], yaw, 0.0)
        # Lower until the skirt is 5 mm above the shoulder, then let go: it drops over the neck.
        yield top_down([jar[0], jar[1], JAR_BODY_H + z + 0.005], yaw, 0.0)
        yield top_down([jar[0], jar[1], JAR_BODY_H + z + 0.005], yaw, 1.0)
        yield top_down([jar[0], jar[1], above + 0.05], yaw, 1.0)
