"""End-effector poses of joint-space LeRobot datasets, by forward kinematics of a robot model the user gives.

Most LeRobot recordings (SO-100/101, ALOHA, Koch) store joint positions, not an end-effector pose. With a
:class:`KinematicsMapping` the import loads the user's robot model (MJCF, or URDF, both read by MuJoCo), writes
each frame's joint values into ``qpos`` and runs ``mj_kinematics`` (no dynamics, no stepping); the position is
the end-effector site's (or body's) ``xpos`` and the orientation its ``xmat`` as rosa's Euler angles
(:func:`rosa.core.mat_to_euler`). Both are in the model's world frame, which is taken as the robot base frame,
so the model should have its base at the origin.

The model comes from the user's command line, never from the dataset: MuJoCo parses XML and meshes and runs no
code, and the dataset's own files are only ever read as data.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rosa.data.lerobot.spec import LeRobotFormatError

JOINT_UNITS = ("rad", "deg")


@dataclass(frozen=True)
class KinematicsMapping:
    """How a joint-space column becomes an end-effector pose.

    ``robot_model``: an MJCF (``.xml``) or URDF (``.urdf``) file. ``ee_site`` or ``ee_body`` (exactly one): the
    frame whose pose is the end effector's. ``joints``: the model's joints that the dataset's joint values
    drive, in column order (default: all of the model's hinge and slide joints, in model order).
    ``joint_indices``: where those values sit in the column (default: every index but the gripper's, in
    order). ``joint_units``: "rad" or "deg" for hinge joints (lerobot's SO-100/Koch drivers record degrees);
    slide joints are metres either way. Each value is written to ``qpos`` as it is, so the model's joint zero
    must be the dataset's calibration zero.
    """

    robot_model: str
    """Joint-space data: an MJCF or URDF robot model; the end-effector pose is its forward kinematics of the joint
    values in --pose-key."""
    ee_site: str | None = None
    """With --robot-model: the end-effector site."""
    ee_body: str | None = None
    """With --robot-model: the end-effector body."""
    joints: tuple[str, ...] = ()
    """With --robot-model: model joints 'a,b,c' of the joint values, in column order (default: the model's
    hinge/slide joints)."""
    joint_indices: tuple[int, ...] = ()
    """With --robot-model: indices of the joint values in --pose-key (default: all but the gripper's)."""
    joint_units: str = "rad"
    """With --robot-model: rad or deg (hinges)."""

    def __post_init__(self) -> None:
        if (self.ee_site is None) == (self.ee_body is None):
            raise ValueError(
                "KinematicsMapping: expected exactly one of ee_site and ee_body (the end-effector frame), got "
                f"ee_site={self.ee_site!r}, ee_body={self.ee_body!r}"
            )
        if self.joint_units not in JOINT_UNITS:
            raise ValueError(
                f"KinematicsMapping.joint_units: expected 'rad' or 'deg', got {self.joint_units!r}"
            )
        if self.joints and self.joint_indices and len(self.joints) != len(self.joint_indices):
            raise ValueError(
                f"KinematicsMapping: {len(self.joints)} joints {list(self.joints)} but {len(self.joint_indices)} "
                f"joint_indices {list(self.joint_indices)}; expected one index per joint"
            )


class ForwardKinematics:
    """A loaded robot model that maps joint values ``(T, J)`` to end-effector positions and rotation matrices."""

    def __init__(self, mapping: KinematicsMapping) -> None:
        # Here, not at the top: only a joint-space recording needs MuJoCo, and importing it takes a while.
        import mujoco

        self.mapping = mapping
        path = Path(mapping.robot_model)
        if not path.is_file():
            raise LeRobotFormatError(
                f"robot model {path} is missing; expected an MJCF (.xml) or URDF (.urdf) file"
            )
        self.sha256 = hashlib.sha256(path.read_bytes()).hexdigest()
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            # URDF import fuses links on fixed joints into their parents by default, and the end-effector link
            # of most URDFs is one of them; keeping every link keeps it addressable as a body.
            spec.compiler.fusestatic = False
            self.model = spec.compile()
        except (ValueError, RuntimeError) as e:
            raise LeRobotFormatError(
                f"robot model {path}: MuJoCo cannot load it as MJCF or URDF ({str(e).strip()})"
            ) from e
        m = self.model
        if mapping.ee_site is not None:
            self._kind, self._ee = (
                "site",
                self._id(mujoco.mjtObj.mjOBJ_SITE, mapping.ee_site, m.nsite, m.site),
            )
        else:
            self._kind, self._ee = (
                "body",
                self._id(mujoco.mjtObj.mjOBJ_BODY, mapping.ee_body, m.nbody, m.body),
            )
        hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
        scalar = (hinge, slide)
        names = list(mapping.joints) or [
            m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in scalar
        ]
        if not names:
            raise LeRobotFormatError(f"robot model {path}: no hinge or slide joints to drive")
        ids = [self._id(mujoco.mjtObj.mjOBJ_JOINT, n, m.njnt, m.joint) for n in names]
        for n, j in zip(names, ids, strict=True):
            if int(m.jnt_type[j]) not in scalar:
                raise LeRobotFormatError(
                    f"robot model {path}: joint {n!r} is a ball or free joint; expected hinge or slide joints "
                    "(one value each)"
                )
        self.joint_names = names
        self._qposadr = np.asarray([m.jnt_qposadr[j] for j in ids])
        deg = mapping.joint_units == "deg"
        self._scale = np.asarray([np.pi / 180 if deg and int(m.jnt_type[j]) == hinge else 1.0 for j in ids])

    def _id(self, obj, name: str, count: int, accessor) -> int:
        import mujoco

        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            what, plural = {
                mujoco.mjtObj.mjOBJ_SITE: ("site", "sites"),
                mujoco.mjtObj.mjOBJ_BODY: ("body", "bodies"),
                mujoco.mjtObj.mjOBJ_JOINT: ("joint", "joints"),
            }[obj]
            have = [accessor(k).name for k in range(count)]
            raise LeRobotFormatError(
                f"robot model {self.mapping.robot_model}: no {what} named {name!r}; its {plural}: "
                f"{[h for h in have if h] or 'none'}"
            )
        return int(i)

    def joint_columns(self, width: int, gripper_index: int | None) -> list[int]:
        """The column indices of the joint values in a column ``width`` wide, checked against the joints."""
        idx = list(self.mapping.joint_indices) or [i for i in range(width) if i != gripper_index]
        bad = [i for i in idx if not 0 <= i < width]
        if bad:
            raise LeRobotFormatError(f"joint_indices {bad} are outside the joint column's {width} values")
        if len(idx) != len(self.joint_names):
            where = (
                f"joint_indices {idx}"
                if self.mapping.joint_indices
                else f"the column's {width} values less the gripper's ({len(idx)})"
            )
            raise LeRobotFormatError(
                f"joint count mismatch: {where} against {len(self.joint_names)} model joints "
                f"{self.joint_names}; expected one value per joint (name the joints, or their indices)"
            )
        return idx

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (T, 3), rotations (T, 3, 3))`` of the end effector for joint values ``q (T, J)``."""
        import mujoco

        q = np.asarray(q, dtype=np.float64)
        data = mujoco.MjData(self.model)
        pos = np.zeros((len(q), 3))
        rot = np.zeros((len(q), 3, 3))
        for t in range(len(q)):
            data.qpos[:] = self.model.qpos0  # joints the dataset does not drive stay at the model's zero
            data.qpos[self._qposadr] = q[t] * self._scale
            mujoco.mj_kinematics(self.model, data)
            if self._kind == "site":
                pos[t], rot[t] = data.site_xpos[self._ee], data.site_xmat[self._ee].reshape(3, 3)
            else:
                pos[t], rot[t] = data.xpos[self._ee], data.xmat[self._ee].reshape(3, 3)
        return pos, rot
