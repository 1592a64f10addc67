"""The tabletop world: table, lights, cameras and the Franka Panda, plus whatever a task adds.

The robot base sits at the world origin with identity rotation, so **world frame = robot base
frame** and the table top is the plane z = 0. The Panda model is read at run time from the installed
``gymnasium_robotics`` wheel (never copied); we only post-edit it through ``mujoco.MjSpec``:

* a ``tcp`` site between the finger pads whose axes define the tool frame (z = approach direction,
  y = finger opening direction), so at the home orientation z points down and y along base y;
* gravity compensation on every arm body (joint position servos then hold poses without sag);
* collision bits so the arm never collides with itself (bit 2) but does with the world (bit 1).

A task contributes a :class:`SceneXML` (MJCF fragments). Objects a policy must see belong inside
:data:`WORKSPACE`, which the front camera frames tightly.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from functools import lru_cache

from rosa.sim.render import configure_gl

configure_gl()

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from rosa.core import euler_to_mat, mat_to_quat  # noqa: E402
from rosa.sim.robot import ARM_JOINTS, TCP_OFFSET, TCP_SITE, Panda  # noqa: E402

# Region of the table where task objects are placed: x forward from the base, y to the left.
WORKSPACE: dict[str, tuple[float, float]] = {"x": (0.35, 0.65), "y": (-0.20, 0.20)}
TABLE_TOP_Z = 0.0
TIMESTEP = 0.002
ROBOT_GEOM_BIT, WORLD_GEOM_BIT = 2, 1


@dataclass(frozen=True)
class SceneXML:
    """MJCF fragments a task adds to the world; each is pasted verbatim into its section."""

    worldbody: str = ""
    asset: str = ""
    default: str = ""
    contact: str = ""
    equality: str = ""


@lru_cache(maxsize=1)
def franka_assets_dir() -> str:
    """Directory of the Panda MJCF in the installed gymnasium-robotics wheel (located without importing it)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("gymnasium-robotics is not installed; `pip install gymnasium-robotics==1.4.2`")
    path = os.path.join(
        spec.submodule_search_locations[0], "envs", "assets", "kitchen_franka", "franka_assets"
    )
    for f in ("chain.xml", "assets.xml", "actuator.xml", "meshes"):
        if not os.path.exists(os.path.join(path, f)):
            raise RuntimeError(f"gymnasium-robotics install lacks the Franka model file {f} under {path}")
    return path


# Camera placement: in front of the table looking back at the robot. Chosen so that the whole
# WORKSPACE and the arm above it fill the frame (see tests/sim/test_world.py::test_objects_big_enough).
FRONT_CAMERA = {"pos": (1.25, 0.0, 0.85), "lookat": (0.40, 0.0, 0.15), "fovy": 34.0}


def _xyaxes(pos: tuple[float, ...], lookat: tuple[float, ...]) -> str:
    fwd = np.asarray(lookat) - np.asarray(pos)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return " ".join(f"{v:.6f}" for v in (*right, *up))


def _fmt(v) -> str:
    return " ".join(f"{float(x):g}" for x in v)


def world_xml(scene: SceneXML, name: str = "rosa") -> str:
    fa = franka_assets_dir()
    cam = FRONT_CAMERA
    return f"""<mujoco model="{name}">
  <include file="{fa}/assets.xml"/>
  <compiler angle="radian" meshdir="{fa}/meshes" autolimits="true"/>
  <!-- implicitfast + elliptic cones + impratio: stable, non-slipping parallel-gripper grasps. -->
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="672" offheight="672"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map znear="0.01"/>
  </visual>
  <asset>
    <material name="table" rgba="0.46 0.43 0.41 1" specular="0.05"/>
    {scene.asset}
  </asset>
  <default>
    <!-- Everything a task adds: high friction and soft-ish contacts so the Panda's pads hold it. -->
    <default class="object">
      <geom condim="4" friction="1.2 0.02 0.0005" solref="0.004 1" solimp="0.95 0.99 0.001" density="400"/>
    </default>
    <default class="fixture">
      <geom condim="3" friction="1.0 0.005 0.0001"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" density="0"/>
    </default>
    {scene.default}
  </default>
  <include file="{fa}/actuator.xml"/>
  <worldbody>
    <light name="key" pos="0.9 -0.6 1.6" dir="-0.4 0.35 -1" diffuse="0.55 0.55 0.55" castshadow="false"/>
    <light name="fill" pos="0.2 0.8 1.4" dir="0.1 -0.5 -1" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom name="table" type="box" pos="0.45 0 -0.025" size="0.75 0.85 0.025" material="table" class="fixture"/>
    <geom name="floor" type="plane" pos="0 0 -0.76" size="4 4 0.1" rgba="0.25 0.25 0.28 1" contype="0" conaffinity="0"/>
    <camera name="front" pos="{_fmt(cam["pos"])}" xyaxes="{_xyaxes(cam["pos"], cam["lookat"])}" fovy="{cam["fovy"]}"/>
    <camera name="overhead" pos="0.5 0 1.35" xyaxes="0 -1 0 1 0 0" fovy="40"/>
    <include file="{fa}/chain.xml"/>
    {scene.worldbody}
  </worldbody>
  <contact>{scene.contact}</contact>
  <equality>{scene.equality}</equality>
</mujoco>"""


ROBOT_BODY_PREFIX = "panda0_"
ARM_DAMPING = (40.0, 40.0, 40.0, 40.0, 4.0, 4.0, 4.0)


def build_model(scene: SceneXML, name: str = "rosa", shadows: bool = False) -> mujoco.MjModel:
    """Compose world + robot + task fragments into a compiled model."""
    spec = mujoco.MjSpec.from_string(world_xml(scene, name))
    for body in spec.bodies:
        if body.name.startswith(ROBOT_BODY_PREFIX) and body.name != "panda0_link0":
            body.gravcomp = 1.0
    for geom in spec.geoms:
        owner = geom.parent.name if geom.parent is not None else ""
        if owner.startswith(ROBOT_BODY_PREFIX) and (geom.contype or geom.conaffinity):
            geom.contype, geom.conaffinity = ROBOT_GEOM_BIT, WORLD_GEOM_BIT
    # The kitchen model damps the arm joints heavily (100 / 10 N m s/rad), which with the 87 / 12 N m
    # force limits caps joint speed near 0.9 rad/s and makes the servos lag by ~0.1 s. Lighter
    # damping (still about critically damped) lets keyframe moves track their Cartesian path.
    for i, name in enumerate(ARM_JOINTS):
        spec.joint(name).damping = [ARM_DAMPING[i], 0.0, 0.0]  # (damping, polycoef...) in MjSpec 3.x
    # The kitchen model's `end_effector` site sits in render group 0, so it would draw a grey dot on
    # the fingertips of every image: a marker no real robot carries, which a policy could read the
    # state from. Sites are for computation only here; move them all to a hidden group.
    for site in spec.sites:
        site.group = 4
    link7 = spec.body("panda0_link7")
    tool = euler_to_mat([0.0, 0.0, 3 * np.pi / 4])
    link7.add_site(name=TCP_SITE, pos=[0, 0, TCP_OFFSET], quat=mat_to_quat(tool), size=[0.005, 0, 0], group=4)
    link7.add_camera(
        name="wrist", pos=[0.06, -0.06, 0.11], xyaxes=[0.707, -0.707, 0, 0.5, 0.5, 0.707], fovy=70
    )
    for lname in ("key", "fill"):
        spec.light(lname).castshadow = shadows
    try:
        return spec.compile()
    except ValueError as e:
        raise ValueError(f"scene {name!r} does not compile: {e}") from e


def free_joint_adr(model: mujoco.MjModel, body: str) -> tuple[int, int]:
    """(qpos address, dof address) of ``body``'s free joint."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise KeyError(f"body {body!r} not in model")
    jid = model.body_jntadr[bid]
    if jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE:
        raise KeyError(f"body {body!r} has no free joint")
    return int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class Sim:
    """A compiled world and its state: what tasks, experts and the env read and write.

    Tasks use the helpers below (poses of free bodies, joints, colours, contacts) rather than
    poking addresses, so they stay independent of how the model was composed.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.robot = Panda(model, self.data)
        self._init_qpos = self.data.qpos.copy()

    # ---------------------------------------------------------------- ids
    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"body {name!r} not in the scene")
        return i

    def geom_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if i < 0:
            raise KeyError(f"geom {name!r} not in the scene")
        return i

    def joint_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if i < 0:
            raise KeyError(f"joint {name!r} not in the scene")
        return i

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Back to the compiled initial state, arm at home, then forward kinematics."""
        mujoco.mj_resetData(self.model, self.data)
        self.robot.reset_home()
        mujoco.mj_forward(self.model, self.data)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    def settle(self, seconds: float = 0.3) -> None:
        """Let physics run with the current commands (objects drop and come to rest)."""
        self.step(int(round(seconds / TIMESTEP)))

    def set_free_pose(self, body: str, pos, yaw: float = 0.0, quat=None) -> None:
        """Place a free-jointed body at ``pos`` (base frame) rotated by ``yaw`` about z (or ``quat``)."""
        qa, da = free_joint_adr(self.model, body)
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = yaw_quat(yaw) if quat is None else quat
        self.data.qvel[da : da + 6] = 0.0

    def set_body_pose(self, body: str, pos, yaw: float = 0.0) -> None:
        """Move a body *without* joints (a fixture: cabinet, tap, button panel) relative to its parent.

        Writes the model's body pose, so every reset must call it again (models are shared by episodes).
        """
        bid = self.body_id(body)
        if (
            self.model.body_jntnum[bid]
            and self.model.jnt_type[self.model.body_jntadr[bid]] == mujoco.mjtJoint.mjJNT_FREE
        ):
            raise ValueError(f"body {body!r} has a free joint: use set_free_pose")
        self.model.body_pos[bid] = pos
        self.model.body_quat[bid] = yaw_quat(yaw)

    def body_pos(self, body: str) -> np.ndarray:
        return self.data.xpos[self.body_id(body)].copy()

    def body_mat(self, body: str) -> np.ndarray:
        return self.data.xmat[self.body_id(body)].reshape(3, 3).copy()

    def body_yaw(self, body: str) -> float:
        m = self.body_mat(body)
        return float(np.arctan2(m[1, 0], m[0, 0]))

    def joint_qpos(self, joint: str) -> float:
        return float(self.data.qpos[self.model.jnt_qposadr[self.joint_id(joint)]])

    def set_joint_qpos(self, joint: str, value: float) -> None:
        j = self.joint_id(joint)
        self.data.qpos[self.model.jnt_qposadr[j]] = value
        self.data.qvel[self.model.jnt_dofadr[j]] = 0.0

    def set_rgba(self, geom: str, rgba) -> None:
        self.model.geom_rgba[self.geom_id(geom)] = rgba

    def free_bodies(self) -> list[str]:
        """Names of all free-jointed (movable) task bodies."""
        out = []
        for j in range(self.model.njnt):
            if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                out.append(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, self.model.jnt_bodyid[j]))
        return out

    # ---------------------------------------------------------------- contacts
    def _subtree(self, body: str) -> set[int]:
        root = self.body_id(body)
        ids = {root}
        for b in range(root + 1, self.model.nbody):  # bodies are numbered depth-first
            if self.model.body_parentid[b] in ids:
                ids.add(b)
        return ids

    def touching(self, body_a: str, body_b: str) -> bool:
        """Whether any geom of ``body_a``'s subtree touches one of ``body_b``'s subtree."""
        a, b = self._subtree(body_a), self._subtree(body_b)
        gb = self.model.geom_bodyid
        for i in range(self.data.ncon):
            g1, g2 = self.data.contact[i].geom
            b1, b2 = gb[g1], gb[g2]
            if (b1 in a and b2 in b) or (b1 in b and b2 in a):
                return True
        return False

    def finger_contact(self, body: str) -> tuple[bool, bool]:
        return self.touching("panda0_leftfinger", body), self.touching("panda0_rightfinger", body)

    def grasped(self, body: str) -> bool:
        """Held between both fingers with the gripper commanded closed."""
        left, right = self.finger_contact(body)
        return self.robot.gripper_cmd < 0.5 and left and right

    def released(self, body: str) -> bool:
        """Gripper commanded open, fingers apart, and neither finger touching ``body``."""
        open_ = self.robot.gripper_cmd >= 0.5 and self.robot.state().finger_distance > 0.06
        return open_ and not any(self.finger_contact(body))
