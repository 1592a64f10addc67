"""open_drawer: "open the {which} drawer" (RLBench's open_drawer).

A cabinet with top, middle and bottom drawers stands on the robot's left or right (chosen per seed)
with its front turned towards the robot's centre line and partly towards the front camera, so both
the drawer faces and their pulled-out state are visible. Each drawer slides on a ``slide`` joint and
carries a vertical bar handle on stand-offs. The expert turns the gripper above the cabinet to
point into the cabinet face, 50 deg below the horizontal (a level approach would sit on the Euler
convention's gimbal lock, pitch = +-pi/2, and push the wrist out of reach), comes down onto the
bar with the fingers straddling the handle line and closing sideways across it, pulls 15 cm straight
out along the slide axis and lets go (4 keyframes).

Variations: ``top``, ``middle``, ``bottom`` (which drawer to open). No held-out variants.

Layout per seed (base frame): side = left (cabinet centre y in [0.11, 0.15]) or right (y in
[-0.15, -0.11]); centre x in [0.44, 0.50]; the front faces the centre line, turned by
alpha in [15, 35] deg towards the camera. All drawers start closed.

Success: the named drawer is pulled out at least :data:`OPEN_DISTANCE`, the others less than that,
and the gripper has let go of the cabinet (open, not touching any drawer).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from rosa.sim.tasks.base import Task, register

DRAWERS = ("top", "middle", "bottom")
OPEN_DISTANCE = 0.10  # m the named drawer must be out (its travel is 0.17)
PULL_DISTANCE = 0.15  # m the expert pulls
PRE_GRASP_DISTANCE = 0.14  # m back along the tool axis from the handle
CABINET = "cabinet"


@dataclass(frozen=True)
class CabinetGeometry:
    """Cabinet dimensions in its own frame: origin at the bottom centre, front face towards +x."""

    width: float = 0.18  # along the face (local y)
    depth: float = 0.16  # front to back (local x)
    plinth: float = 0.04  # height of the base under the bottom drawer
    slot: float = 0.08  # height of each drawer slot
    wall: float = 0.008
    travel: float = 0.17  # slide range of each drawer
    handle_out: float = 0.035  # handle bar centre in front of the drawer face
    handle_half: float = 0.032  # half height of the handle bar
    handle_thick: float = 0.006  # half width (along the face) of the bar: the gripper closes on 1.2 cm

    @property
    def height(self) -> float:
        return self.plinth + 3 * self.slot + self.wall

    def slot_z(self, which: str) -> float:
        """Height of the centre of a drawer's slot."""
        k = 2 - DRAWERS.index(which)  # bottom = 0
        return self.plinth + (k + 0.5) * self.slot

    def handle_local(self, which: str) -> np.ndarray:
        """Handle bar centre in the cabinet frame with the drawer closed."""
        return np.array([self.depth / 2 + self.handle_out, 0.0, self.slot_z(which)])

    def interior(self) -> tuple[float, float, float, float]:
        """Drawer box interior in the drawer frame: (x_min, x_max, y_half, floor_z)."""
        w = self.wall
        return (
            -self.depth / 2 + 2 * w,
            self.depth / 2 - 2 * w,
            self.width / 2 - 3 * w,
            -self.slot / 2 + 2 * w,
        )


GEOM = CabinetGeometry()
CABINET_RGBA = "0.82 0.80 0.74 1"
DRAWER_RGBA = "0.55 0.38 0.24 1"
HANDLE_RGBA = "0.2 0.2 0.22 1"


def _box(size, pos, rgba: str, cls: str = "fixture", name: str = "", extra: str = "") -> str:
    n = f' name="{name}"' if name else ""
    s = " ".join(f"{v:.4f}" for v in size)
    p = " ".join(f"{v:.4f}" for v in pos)
    return f'<geom{n} class="{cls}" type="box" size="{s}" pos="{p}" rgba="{rgba}" {extra}/>'


def drawer_xml(which: str, g: CabinetGeometry = GEOM) -> str:
    """One drawer body (child of the cabinet) with its slide joint, box and handle."""
    w, d, h, hw = g.wall, g.depth, g.slot, g.width / 2
    inner_h = h - 2 * w  # the drawer box is a little lower than its slot
    half_h = inner_h / 2 - 0.003
    wall_h = 0.022  # side walls of the box: low, so a block can be lowered in from above
    parts = [
        # front panel (what one sees), floor, low side and back walls
        _box((w / 2, hw - 1.5 * w, half_h), (d / 2 - w / 2, 0, 0), DRAWER_RGBA, "object", f"{which}_front"),
        _box((d / 2 - w, hw - 1.5 * w, w / 2), (0, 0, -half_h + w / 2), DRAWER_RGBA, "object"),
        _box((d / 2 - w, w / 2, wall_h / 2), (0, hw - 2 * w, -half_h + wall_h / 2), DRAWER_RGBA, "object"),
        _box((d / 2 - w, w / 2, wall_h / 2), (0, -hw + 2 * w, -half_h + wall_h / 2), DRAWER_RGBA, "object"),
        _box(
            (w / 2, hw - 1.5 * w, wall_h / 2),
            (-d / 2 + 1.5 * w, 0, -half_h + wall_h / 2),
            DRAWER_RGBA,
            "object",
        ),
        # handle: a vertical bar on two stand-offs
        _box(
            (g.handle_thick, g.handle_thick, g.handle_half),
            (d / 2 + g.handle_out, 0, 0),
            HANDLE_RGBA,
            "object",
            f"{which}_handle",
        ),
    ]
    for sz in (-1, 1):
        zo = sz * (g.handle_half - 0.004)
        parts.append(
            _box(
                ((g.handle_out - g.handle_thick) / 2, 0.004, 0.004),
                (d / 2 + (g.handle_out - g.handle_thick) / 2, 0, zo),
                HANDLE_RGBA,
                "object",
            )
        )
    body = "\n".join(parts)
    return (
        f'<body name="{which}_drawer" pos="0 0 {g.slot_z(which):.4f}">'
        f'<joint name="{which}_slide" type="slide" axis="1 0 0" range="0 {g.travel}" damping="6" armature="0.05" '
        f'frictionloss="0.3"/>'
        f"{body}</body>"
    )


def cabinet_xml(g: CabinetGeometry = GEOM) -> str:
    """The cabinet: a mocap body (placed per seed in reset) holding the shell and three drawers."""
    w, d, hw, top = g.wall, g.depth, g.width / 2, g.height
    shell = [
        _box((d / 2, hw, g.plinth / 2), (0, 0, g.plinth / 2), CABINET_RGBA),  # plinth
        _box((d / 2, hw, w / 2), (0, 0, top - w / 2), CABINET_RGBA),  # top
        _box(
            (d / 2, w / 2, (top - g.plinth) / 2), (0, hw - w / 2, (top + g.plinth) / 2), CABINET_RGBA
        ),  # sides
        _box((d / 2, w / 2, (top - g.plinth) / 2), (0, -hw + w / 2, (top + g.plinth) / 2), CABINET_RGBA),
        _box(
            (w / 2, hw, (top - g.plinth) / 2), (-d / 2 + w / 2, 0, (top + g.plinth) / 2), CABINET_RGBA
        ),  # back
    ]
    for k in (1, 2):  # shelves between the slots
        shell.append(_box((d / 2, hw, w / 4), (0, 0, g.plinth + k * g.slot), CABINET_RGBA))
    drawers = "\n".join(drawer_xml(which, g) for which in DRAWERS)
    return f'<body name="{CABINET}" mocap="true" pos="0.5 0.3 0">' + "\n".join(shell) + drawers + "</body>"


# ------------------------------------------------------------------ layout and geometry in the base frame
def sample_cabinet_pose(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """(centre (x, y, 0), yaw) of the cabinet: side, position and turn (see the module docstring)."""
    side = 1.0 if rng.random() < 0.5 else -1.0  # +1: on the robot's left, facing -y
    x = float(rng.uniform(0.44, 0.50))
    y = side * float(rng.uniform(0.11, 0.15))
    alpha = np.deg2rad(float(rng.uniform(15.0, 35.0)))
    # Local +x (the front normal) points towards -side*y, turned by alpha towards +x (the camera).
    yaw = -side * (np.pi / 2 - alpha)
    return np.array([x, y, 0.0]), float(yaw)


def place_cabinet(sim, pos: np.ndarray, yaw: float) -> None:
    mid = sim.model.body_mocapid[sim.body_id(CABINET)]
    sim.data.mocap_pos[mid] = pos
    sim.data.mocap_quat[mid] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


def cabinet_frame(sim) -> tuple[np.ndarray, np.ndarray]:
    """(origin, rotation) of the cabinet in the base frame (read from the simulation)."""
    return sim.body_pos(CABINET), sim.body_mat(CABINET)


def drawer_opening(sim, which: str) -> float:
    return sim.joint_qpos(f"{which}_slide")


def pose_to_rot(rpy: np.ndarray) -> np.ndarray:
    from rosa.sim.robot import pose_to_rot as _p

    return _p(rpy)


def rot_to_rpy(rot: np.ndarray) -> np.ndarray:
    from rosa.sim.robot import rot_to_rpy as _r

    return _r(rot)


def handle_grasp_rpy(normal: np.ndarray, down: float = np.deg2rad(50.0)) -> np.ndarray:
    """Tool orientation (7-DoF Euler) for grasping a vertical bar on a face with outward ``normal``.

    The tool points into the face and ``down`` below the horizontal, fingers closing sideways
    across the bar. A level approach (``down`` = 0) would put pitch at +-pi/2, the Euler
    convention's gimbal lock, and push the wrist out of reach; tilting keeps |pitch| = pi/2 - down.
    """
    n = np.asarray(normal, dtype=np.float64).copy()
    n[2] = 0.0
    n /= np.linalg.norm(n)
    z = -np.cos(down) * n - np.sin(down) * np.array([0.0, 0.0, 1.0])
    y = np.cross([0.0, 0.0, 1.0], n)  # horizontal, along the face: the fingers close across the bar
    x = np.cross(y, z)
    rpy = rot_to_rpy(np.column_stack([x, y, z]))
    # Of the two finger orderings (y and -y) pick the one nearer the home wrist angle.
    alt = rot_to_rpy(np.column_stack([-x, -y, z]))
    return alt if abs(alt[2]) < abs(rpy[2]) else rpy


def open_drawer_keyframes(sim, which: str, pull: float = PULL_DISTANCE) -> Iterator[np.ndarray]:
    """Keyframes: above and back along the tool axis from the handle, onto it and close, pull out
    along the slide, open (the episode succeeds there)."""
    origin, rot = cabinet_frame(sim)
    normal = rot[:, 0]
    handle = origin + rot @ GEOM.handle_local(which)
    rpy = handle_grasp_rpy(normal)
    back = -pose_to_rot(rpy)[:, 2]  # from the grasp back along the approach axis: out and up

    def pose(p, g):
        return np.array([*p, *rpy, g], dtype=np.float32)

    # Turn the gripper above the cabinet's height, then go down onto the handle: the fingers,
    # straddling the handle line, pass the upper handles without catching them.
    pre = handle + PRE_GRASP_DISTANCE * back
    pre[2] = max(pre[2], origin[2] + GEOM.height + 0.07)
    yield pose(pre, 1.0)
    grasp = handle + 0.004 * normal
    yield pose(grasp, 0.0)
    out = grasp + pull * normal
    yield pose(out, 0.0)
    yield pose(out, 1.0)


def drawer_released(sim) -> bool:
    """Gripper open and no finger on any part of the cabinet."""
    return sim.released(CABINET)


@register
class OpenDrawer(Task):
    name = "open_drawer"
    variations = DRAWERS
    max_steps = 8
    templates = {
        "*": (
            "open the {which} drawer",
            "pull the {which} drawer open",
            "grip the {which} handle and pull the {which} drawer open",
            "slide the {which} drawer out",
            "open {which} drawer",
        )
    }

    def scene_key(self):
        return "cabinet"  # one model for every variation; only joints and the mocap pose change

    def scene(self):
        from rosa.sim.world import SceneXML

        return SceneXML(worldbody=cabinet_xml())

    def object_bodies(self) -> tuple[str, ...]:
        return (CABINET, *(f"{d}_drawer" for d in DRAWERS))

    def words(self) -> dict[str, str]:
        return {"which": self.variation}

    def reset(self, sim, rng: np.random.Generator) -> None:
        pos, yaw = sample_cabinet_pose(rng)
        place_cabinet(sim, pos, yaw)
        for d in DRAWERS:
            sim.set_joint_qpos(f"{d}_slide", 0.0)

    def success(self, sim) -> bool:
        opened = {d: drawer_opening(sim, d) >= OPEN_DISTANCE for d in DRAWERS}
        return opened[self.variation] and sum(opened.values()) == 1 and drawer_released(sim)

    def expert(self, sim) -> Iterator[np.ndarray]:
        yield from open_drawer_keyframes(sim, self.variation)
