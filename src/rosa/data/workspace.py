"""The feasible action space (paper Sec. 3.1): where robot-state targets are drawn, and which of them are safe.

The paper draws robot states "within a feasible action space ... avoiding collisions with objects in the
environment". Here that is two parts: a :class:`WorkspaceConfig` (a TCP position box, roll/pitch/yaw ranges and
the chance of an open gripper) that targets are drawn from uniformly, by default the wide one or, from
:func:`feasible_workspaces`, each task's box around its experts' keyframes (paper Sec. 3.2); and a pre-move
check of every drawn target: :class:`SafetyChecker` for a joint-space arm (in view, reach, IK, joint limits,
clearance to the table and scene objects at the goal and along the straight path), :class:`WorkspaceChecker`
for Meta-World's mocap hand (in view, the env's own limits). :mod:`rosa.data.states` collects states with
both; a robot's workspace (:mod:`rosa.robots.base`) samples through :class:`WorkspaceConfig`, and VQA
pretraining (:mod:`rosa.pretrain.vqa`) moves the arm through :class:`SafetyChecker`.

mujoco, the simulator and the dataset store are imported inside the functions that use them: the CLI imports
this module (through the collection configs) at startup, and ``rosa --help`` must not load them.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rosa.core import FEASIBLE_MARGIN, Bounds


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where random states are drawn: a TCP position box (base frame, m) and orientation ranges (rad).

    The defaults are the *wide* workspace; :func:`feasible_workspaces` derives each task's feasible one from its
    experts' keyframes (paper Sec. 3.2), which is what the demo and the experiments use.

    Defaults cover the camera-framed table region the tasks use and the heights their experts visit, tilts
    up to 0.35 rad plus the forward pitch (~0.7 rad) the drawer experts pull with, and any gripper yaw (a
    parallel gripper is symmetric under a half turn, so yaw in [-pi/2, pi/2) covers every grasp direction).
    """

    low: tuple[float, float, float] = (0.30, -0.25, 0.06)
    high: tuple[float, float, float] = (0.68, 0.25, 0.35)
    roll: tuple[float, float] = (-0.35, 0.35)
    pitch: tuple[float, float] = (-0.35, 0.8)
    yaw: tuple[float, float] = (-np.pi / 2, np.pi / 2)
    p_open: float = 0.5

    def check(self) -> None:
        for i, axis in enumerate("xyz"):
            if not self.low[i] < self.high[i]:
                raise ValueError(
                    f"workspace box is empty along {axis}: low {self.low[i]} >= high {self.high[i]}"
                )
        for name in ("roll", "pitch", "yaw"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"workspace {name} range is empty: {lo} > {hi}")
            if hi - lo > 2 * np.pi:
                raise ValueError(f"workspace {name} range spans more than a full turn: [{lo}, {hi}]")
        if not 0.0 <= self.p_open <= 1.0:
            raise ValueError(f"workspace p_open must be in [0, 1], got {self.p_open}")

    @classmethod
    def around(cls, targets: np.ndarray, margin: tuple[float, float] = FEASIBLE_MARGIN) -> WorkspaceConfig:
        """The box and angle arcs that hold ``(N, 7)`` keyframe targets, widened by ``margin`` (m, rad)."""
        b = Bounds.fit(np.asarray(targets, dtype=np.float32)).widen(*margin)
        return cls(
            low=tuple(b.low[:3]),
            high=tuple(b.high[:3]),
            roll=(b.low[3], b.high[3]),
            pitch=(b.low[4], b.high[4]),
            yaw=(b.low[5], b.high[5]),
        )

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        pos = rng.uniform(self.low, self.high)
        rpy = [rng.uniform(*self.roll), rng.uniform(*self.pitch), rng.uniform(*self.yaw)]
        g = 1.0 if rng.random() < self.p_open else 0.0
        return np.array([*pos, *rpy, g], dtype=np.float64)


# --------------------------------------------------------------------------- safety checks
class SafetyChecker:
    """Pre-move checks of a target against IK, joint limits and collisions, on a margin-inflated model copy."""

    def __init__(self, env, clearance: float, path_step: float, visible_margin: float = 0.0) -> None:
        import mujoco

        self.env = env
        self.camera = np.asarray(env.camera_matrix(), dtype=np.float64)
        self.visible_lo = visible_margin * env.image_size
        self.visible_hi = (1.0 - visible_margin) * env.image_size
        self.model = env.sim.model
        self.panda = env.sim.robot
        self.path_step = path_step
        # A private copy of the model: robot geoms get a collision margin so "contact" means "closer than
        # clearance"; the simulation itself never sees it.
        self.cmodel = _copy_model(self.model)
        names = [
            mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(self.model.nbody)
        ]
        self.is_robot_body = np.array([n.startswith("panda0_") for n in names])
        robot_geoms = self.is_robot_body[self.model.geom_bodyid]
        self.cmodel.geom_margin[robot_geoms] = clearance
        self.cdata = mujoco.MjData(self.cmodel)
        self.last_solution: np.ndarray | None = None  # joint solution of the last target that passed IK

    def sync(self) -> None:
        """Copy the episode's fixture placement (written into model.body_pos by task resets)."""
        self.cmodel.body_pos[:] = self.model.body_pos
        self.cmodel.body_quat[:] = self.model.body_quat

    def collides(self, q: np.ndarray, finger: float) -> bool:
        import mujoco

        d, p = self.cdata, self.panda
        d.qpos[:] = self.env.sim.data.qpos
        d.qpos[p.qadr] = q
        d.qpos[p.finger_qadr] = finger
        mujoco.mj_kinematics(self.cmodel, d)
        mujoco.mj_collision(self.cmodel, d)
        gb = self.cmodel.geom_bodyid
        for i in range(d.ncon):
            g1, g2 = d.contact[i].geom
            if self.is_robot_body[gb[g1]] != self.is_robot_body[gb[g2]]:
                return True
        return False

    def check(self, target: np.ndarray) -> str | None:
        """None when the move to ``target`` is safe and in view, else the reason: not_visible, workspace, ik,
        joint_limits, collision."""
        from rosa.sim.robot import FINGER_CLOSED, FINGER_OPEN, _rotvec, _rotvec_to_mat, pose_to_rot

        p = self.panda
        h = self.camera @ np.append(target[:3], 1.0)
        uv = h[:2] / h[2]
        if h[2] <= 0 or np.any(uv < self.visible_lo) or np.any(uv > self.visible_hi):
            return "not_visible"
        if p.validate(target) is not None:
            return "workspace"
        goal_p, goal_r = target[:3], pose_to_rot(target[3:6])
        q_now = self.env.sim.data.qpos[p.qadr].copy()
        q_goal, ep, er = p.ik(goal_p, goal_r, q_now, p.config.ik_iters)
        if ep > p.config.ik_pos_tol or er > p.config.ik_rot_tol:
            return "ik"
        if np.any(q_goal <= p.q_low + 1e-4) or np.any(q_goal >= p.q_high - 1e-4):
            return "joint_limits"
        self.last_solution = q_goal
        finger_now = float(np.mean(self.env.sim.data.qpos[p.finger_qadr]))
        finger_goal = FINGER_OPEN if target[6] >= 0.5 else FINGER_CLOSED
        if any(self.collides(q_goal, f) for f in {finger_now, finger_goal}):  # the fingers move at the goal
            return "collision"
        # The straight path the controller follows (position lerp, orientation slerp), warm-started IK.
        p0, r0 = p.tcp()
        n = max(1, int(np.ceil(np.linalg.norm(goal_p - p0) / self.path_step)))
        rel = _rotvec(goal_r @ r0.T)
        q = q_now
        for i in range(1, n):
            s = i / n
            q, ep, er = p.ik(p0 + s * (goal_p - p0), _rotvec_to_mat(s * rel) @ r0, q, 30)
            if ep > 5 * p.config.ik_pos_tol or er > 5 * p.config.ik_rot_tol:
                return "ik"
            if self.collides(q, finger_now):
                return "collision"
        return None


class WorkspaceChecker:
    """The pre-move checks of an env without a joint-space arm (Meta-World's mocap hand): in view and accepted
    by the env (:meth:`rosa.sim.metaworld.MetaWorldEnv.validate`). Its targets are reached by moving there."""

    last_solution = None

    def __init__(self, env, visible_margin: float = 0.0) -> None:
        self.env = env
        self.camera = np.asarray(env.camera_matrix(), dtype=np.float64)
        self.visible_lo = visible_margin * env.image_size
        self.visible_hi = (1.0 - visible_margin) * env.image_size

    def sync(self) -> None:
        pass

    def check(self, target: np.ndarray) -> str | None:
        from rosa.sim.render import project

        uv = project(self.camera, target[None, :3])[0]
        if np.any(uv < self.visible_lo) or np.any(uv > self.visible_hi):
            return "not_visible"
        return "workspace" if self.env.validate(np.asarray(target, dtype=np.float64)) else None


def make_checker(
    env, clearance: float, path_step: float, visible_margin: float = 0.0
) -> SafetyChecker | WorkspaceChecker:
    """The pre-move checks that fit ``env``: Meta-World's mocap hand has no joint solution to check."""
    from rosa.sim.metaworld import MetaWorldEnv

    if isinstance(env, MetaWorldEnv):
        return WorkspaceChecker(env, visible_margin)
    return SafetyChecker(env, clearance, path_step, visible_margin)


def _copy_model(model):
    return copy.copy(model)  # MjModel supports copy (a deep copy of the C struct)


def feasible_workspaces(
    demos: str | Path, margin: tuple[float, float] = FEASIBLE_MARGIN
) -> tuple[dict[str, WorkspaceConfig], WorkspaceConfig]:
    """Each task's feasible workspace (:meth:`WorkspaceConfig.around` its expert keyframes in ``demos``), and the
    one around all of them (for scenes without a task)."""
    from rosa.data.store import load_dataset

    try:
        cols = load_dataset(demos).select_columns(["kind", "task", "target"])[:]
    except Exception as e:  # a missing or broken dataset: say which and what was expected
        raise ValueError(f"workspace_from {str(demos)!r}: not a readable demos dataset ({e})") from e
    targets = np.asarray(cols["target"], dtype=np.float32).reshape(-1, 7)
    is_action = np.asarray(cols["kind"]) == "action"
    tasks = np.asarray(cols["task"])
    if not is_action.any():
        raise ValueError(f"workspace_from {str(demos)!r}: holds no expert keyframes (action samples)")
    per_task = {
        str(t): WorkspaceConfig.around(targets[is_action & (tasks == t)], margin)
        for t in sorted(set(tasks[is_action].tolist()))
    }
    return per_task, WorkspaceConfig.around(targets[is_action], margin)
