"""put_item_in_drawer: "put the block in the {which} drawer" (RLBench's put_item_in_drawer).

The cabinet of :mod:`open_drawer` (same layout ranges: left or right of the robot, turned towards
the centre line and the camera) with every drawer closed and a 4 cm block lying on its top. As in
RLBench the drawer starts *closed*: the expert first opens the named drawer (grasp the handle,
pull it 15 cm out, let go, slide the open fingers up off the bar), then picks the block top-down,
carries it over the pulled-out part of the drawer with the fingers closing along the cabinet face
(so the hand's long side never faces the cabinet) and the tool leaning 25 deg into the cabinet (so
the forearm stays out over the drawer front), lowers it in and lets go (13 keyframes).

Variations: ``top``, ``middle``, ``bottom`` (the target drawer). Held-out variant (split="unseen"
only): ``unseen_object``, a cylinder of another colour instead of the cube.

Block layout per seed: on the cabinet top at cabinet-frame x in [-0.035, 0.025], y in [-0.04, 0.04]
(the top is 0.16 x 0.18 m), yaw uniform.

Success: the block's centre lies inside the named drawer's box (in the drawer's frame, above its
floor and below its rim + 3 cm), the gripper is open and touches neither the block nor the cabinet.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rosa.core import wrap_angle
from rosa.sim.tasks.base import (
    FINGERTIP_BELOW_TCP,
    PRE_GRASP_HEIGHT,
    Task,
    grasp_height,
    grasp_yaw,
    register,
    top_down,
)
from rosa.sim.tasks.open_drawer import (
    CABINET,
    DRAWERS,
    GEOM,
    cabinet_frame,
    cabinet_xml,
    handle_grasp_rpy,
    open_drawer_keyframes,
    place_cabinet,
    pose_to_rot,
    sample_cabinet_pose,
)

ITEM = "item"
ITEM_HALF = 0.02  # half side of the cube / radius and half height of the cylinder
ITEM_GEOMS = {
    "cube": f'<geom name="item_geom" class="object" type="box" size="{ITEM_HALF} {ITEM_HALF} {ITEM_HALF}" '
    f'pos="0 0 {ITEM_HALF}" rgba="0.15 0.62 0.25 1"/>',
    "cylinder": f'<geom name="item_geom" class="object" type="cylinder" size="{ITEM_HALF} {ITEM_HALF}" '
    f'pos="0 0 {ITEM_HALF}" rgba="0.85 0.45 0.1 1"/>',
}
PLACE_OUT = 0.09  # m in front of the cabinet face where the item is lowered into the pulled-out drawer
PLACE_DOWN = np.deg2rad(65.0)  # tool axis below the horizontal while placing (leaning into the cabinet)


def item_in_drawer(sim, which: str) -> bool:
    """The item's centre inside ``which`` drawer's box (checked in the drawer's frame)."""
    x_min, x_max, y_half, floor = GEOM.interior()
    rel = sim.body_mat(f"{which}_drawer").T @ (
        sim.body_pos(ITEM) + [0, 0, ITEM_HALF] - sim.body_pos(f"{which}_drawer")
    )
    return bool(x_min < rel[0] < x_max and abs(rel[1]) < y_half and floor < rel[2] < floor + 0.022 + 0.03)


@register
class PutItemInDrawer(Task):
    name = "put_item_in_drawer"
    variations = DRAWERS
    unseen_variants = ("unseen_object",)
    max_steps = 16
    templates = {
        "*": (
            "put the {item} in the {which} drawer",
            "put the {item} away in the {which} drawer",
            "open the {which} drawer and place the {item} inside",
            "store the {item} in the {which} drawer",
            "{item} into {which} drawer",
        )
    }

    def __init__(self, variation: str, variant: str | None = None) -> None:
        super().__init__(variation, variant)
        self.item = "cylinder" if variant == "unseen_object" else "cube"

    def scene_key(self):
        return self.item

    def scene(self):
        from rosa.sim.world import SceneXML

        item = f'<body name="{ITEM}" pos="0 0 -1"><freejoint/>{ITEM_GEOMS[self.item]}</body>'
        return SceneXML(worldbody=cabinet_xml() + item)

    def object_bodies(self) -> tuple[str, ...]:
        return (CABINET, ITEM)

    def words(self) -> dict[str, str]:
        return {"which": self.variation, "item": "block" if self.item == "cube" else "cylinder"}

    def reset(self, sim, rng: np.random.Generator) -> None:
        pos, yaw = sample_cabinet_pose(rng)
        place_cabinet(sim, pos, yaw)
        for d in DRAWERS:
            sim.set_joint_qpos(f"{d}_slide", 0.0)
        sim.forward()
        origin, rot = cabinet_frame(sim)
        local = np.array([rng.uniform(-0.035, 0.025), rng.uniform(-0.04, 0.04), GEOM.height + 0.0005])
        sim.set_free_pose(ITEM, origin + rot @ local, yaw=float(rng.uniform(-np.pi, np.pi)))

    def success(self, sim) -> bool:
        return item_in_drawer(sim, self.variation) and sim.released(ITEM) and not sim.grasped(CABINET)

    def expert(self, sim) -> Iterator[np.ndarray]:
        which = self.variation
        # Open it: onto the handle, pull, let go, then slide the open fingers up off the bar
        # (straight up stays within reach, unlike backing off along the tool axis).
        last = None
        for last in open_drawer_keyframes(sim, which):
            yield last
        up = last.copy()
        up[2] += 0.07
        yield up
        # Pick the item top-down, across two faces (any yaw works for the cylinder). The fingertips
        # must stay above the cabinet top, so the grasp is near the item's top.
        p = sim.body_pos(ITEM)
        # Of the item's equivalent grasp yaws (every quarter turn), the one nearest the current
        # tool yaw: a small turn on the way keeps the fingers clear of the cabinet.
        now = float(last[5])
        yaw = sim.body_yaw(ITEM)
        yaw = min((grasp_yaw(yaw + k * np.pi / 2) for k in range(4)), key=lambda a: abs(wrap_angle(a - now)))
        z = max(grasp_height(p[2] + 2 * ITEM_HALF, ITEM_HALF), p[2] + FINGERTIP_BELOW_TCP + 0.006)
        yield top_down([p[0], p[1], z + PRE_GRASP_HEIGHT], yaw, 1.0)
        yield top_down([p[0], p[1], z], yaw, 0.0)
        origin, rot = cabinet_frame(sim)
        lift = origin[2] + GEOM.height + 0.12
        yield top_down([p[0], p[1], lift], yaw, 0.0)
        # Over the pulled-out part of the drawer, fingers closing along the cabinet face and the tool
        # leaning into the cabinet: the wrist and forearm then stay out over the drawer front
        # instead of sweeping over the cabinet top.
        normal = rot[:, 0]
        rpy = handle_grasp_rpy(normal, down=PLACE_DOWN)
        approach = pose_to_rot(rpy)[:, 2]
        floor_z = origin[2] + GEOM.slot_z(which) + GEOM.interior()[3]
        centre = origin + rot @ np.array([GEOM.depth / 2 + PLACE_OUT, 0.0, 0.0])
        # Item centre ~1 cm above the floor at its lowest (tilted) corner; the TCP sits ~z - p[2] -
        # ITEM_HALF behind the centre along the tool axis.
        centre[2] = floor_z + 0.01 + ITEM_HALF * 1.45
        tcp = centre - (z - p[2] - ITEM_HALF) * approach
        above = tcp.copy()
        above[2] = lift

        def pose(q, g):
            return np.array([*q, *rpy, g], dtype=np.float32)

        yield pose(above, 0.0)
        yield pose(tcp, 0.0)
        yield pose(tcp, 1.0)
        yield pose(above, 1.0)
