"""turn_tap: "turn the {side} tap" (RLBench's turn_tap).

A tap stands on the table: a base plate, a central column with a spout, and two handles on short
posts, each a flat paddle on a vertical ``hinge`` joint (with dry friction, so a turned handle
stays turned). Left and right follow the tap's own orientation: the spout points away from the
robot, towards the camera, and the *left* handle is on the tap's left seen from the robot (the
tap frame's +y side), whatever the tap's yaw.

The expert grasps the paddle of the named handle top-down across its thickness with the tool
centre on the hinge axis, turns the gripper a quarter turn about the vertical (in whichever
direction keeps the wrist nearer its middle), opens and lifts.

Variations: ``left``, ``right``. No held-out variants.

Layout per seed: tap centre x in [0.45, 0.55], y in [-0.08, 0.08]; tap yaw in [-40, 40] deg
(0 = spout along +x); both handles start at angle 0 (paddles along the spout direction).

Success: the named handle is turned at least :data:`TURNED` (either way), the other less than
:data:`UNTOUCHED`, and the gripper is open and touches neither handle.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rosa.sim.tasks.base import Task, grasp_yaw, register, top_down

SIDES = ("left", "right")
TAP = "tap"
HANDLE_OFFSET = 0.09  # handle axes at +-this along the tap's y
POST_H = 0.07
PADDLE = (0.035, 0.008, 0.016)  # half length, half thickness, half height
HINGE_RANGE = np.deg2rad(110.0)
TURNED = np.deg2rad(60.0)
UNTOUCHED = np.deg2rad(20.0)
GRASP_DEPTH = 0.018  # TCP this far below the paddle top
METAL = "0.72 0.74 0.78 1"


def _side_y(side: str) -> float:
    return HANDLE_OFFSET if side == "left" else -HANDLE_OFFSET


def tap_xml() -> str:
    """The tap: a mocap body (placed per seed) with two hinged handles."""
    px, pt, ph = PADDLE
    parts = [
        '<geom class="fixture" type="box" size="0.035 0.125 0.006" pos="0 0 0.006" rgba="0.3 0.3 0.33 1"/>',
        f'<geom class="fixture" type="cylinder" size="0.016 0.055" pos="0 0 0.061" rgba="{METAL}"/>',
        f'<geom class="fixture" type="capsule" size="0.011" fromto="0 0 0.105 0.07 0 0.105" rgba="{METAL}"/>',
        f'<geom class="fixture" type="capsule" size="0.009" fromto="0.07 0 0.105 0.07 0 0.085" rgba="{METAL}"/>',
    ]
    for side in SIDES:
        y = _side_y(side)
        parts.append(
            f'<geom class="fixture" type="cylinder" size="0.007 {POST_H / 2}" pos="0 {y} {POST_H / 2}" rgba="{METAL}"/>'
        )
        parts.append(
            f'<body name="{side}_handle" pos="0 {y} {POST_H}">'
            f'<joint name="{side}_hinge" type="hinge" axis="0 0 1" range="{-HINGE_RANGE:.4f} {HINGE_RANGE:.4f}" '
            f'damping="0.05" frictionloss="0.05" armature="0.002"/>'
            f'<geom name="{side}_paddle" class="object" type="box" size="{px} {pt} {ph}" pos="0 0 {ph + 0.004}" '
            f'rgba="0.85 0.86 0.9 1"/>'
            f'<geom class="object" type="cylinder" size="0.007 0.004" pos="0 0 0.002" rgba="{METAL}"/>'
            f"</body>"
        )
    return f'<body name="{TAP}" mocap="true" pos="0.5 0 0">' + "\n".join(parts) + "</body>"


@register
class TurnTap(Task):
    name = "turn_tap"
    variations = SIDES
    max_steps = 8
    templates = {
        "*": (
            "turn the {side} tap",
            "turn the {side} handle of the tap",
            "rotate the {side} tap handle",
            "open the {side} tap",
            "{side} tap",
        )
    }

    def scene_key(self):
        return "tap"

    def scene(self):
        from rosa.sim.world import SceneXML

        return SceneXML(worldbody=tap_xml())

    def object_bodies(self) -> tuple[str, ...]:
        return (TAP,)

    def words(self) -> dict[str, str]:
        return {"side": self.variation}

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = float(rng.uniform(0.45, 0.55)), float(rng.uniform(-0.08, 0.08))
        yaw = float(rng.uniform(-np.deg2rad(40.0), np.deg2rad(40.0)))
        mid = sim.model.body_mocapid[sim.body_id(TAP)]
        sim.data.mocap_pos[mid] = [x, y, 0.0]
        sim.data.mocap_quat[mid] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        for side in SIDES:
            sim.set_joint_qpos(f"{side}_hinge", 0.0)

    def success(self, sim) -> bool:
        other = SIDES[1 - SIDES.index(self.variation)]
        turned = abs(sim.joint_qpos(f"{self.variation}_hinge")) >= TURNED
        still = abs(sim.joint_qpos(f"{other}_hinge")) < UNTOUCHED
        return (
            turned and still and sim.released(f"{self.variation}_handle") and sim.released(f"{other}_handle")
        )

    def expert(self, sim) -> Iterator[np.ndarray]:
        body = f"{self.variation}_handle"
        axis = sim.body_pos(body)  # on the hinge axis
        top = axis[2] + 0.004 + 2 * PADDLE[2]
        # Fingers close across the paddle: the finger line is perpendicular to the paddle's length.
        yaw = grasp_yaw(sim.body_yaw(body))
        turn = -np.pi / 2 if yaw >= 0 else np.pi / 2
        z = top - GRASP_DEPTH
        yield top_down([axis[0], axis[1], z + 0.1], yaw, 1.0)
        yield top_down([axis[0], axis[1], z], yaw, 0.0)
        # top_down would fold yaw + turn back into [-pi/2, pi/2), which is the same here.
        yield top_down([axis[0], axis[1], z], yaw + turn, 0.0)
        yield top_down([axis[0], axis[1], z], yaw + turn, 1.0)
        yield top_down([axis[0], axis[1], z + 0.1], yaw + turn, 1.0)
