"""The Panda: state readout in the 7-DoF convention of :mod:`rosa.core`, IK and keyframe moves.

A keyframe move works like RLBench's "end-effector pose via planning": a straight Cartesian path
(position lerp, orientation slerp) sampled every :attr:`MoveConfig.max_step` metres, each waypoint
solved by IK warm-started from the previous one, tracked by the joint position servos for a few
physics substeps, then the gripper command (open/close) is executed and waited on.

IK is damped least squares on the 6x7 site Jacobian with a null-space pull towards the home
posture and joint limits enforced by clamping. We use it instead of ``mink`` because one solve per
waypoint takes a few tens of microseconds (no QP), the path is short and smooth so warm starts
converge in 1-3 iterations, and clamping plus the posture term keeps solutions inside the limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from rosa.core import euler_to_mat, mat_to_euler, rotation_angle_between

# Tool frame at the home orientation, in the base frame: pointing down (z = -z_base), fingers
# opening along +y_base, hence x = -x_base. A 7-DoF orientation is R_tool @ HOME_ROT.T as Euler.
HOME_ROT = np.diag([-1.0, 1.0, -1.0])
HOME_POSE = np.array([0.45, 0.0, 0.38, 0.0, 0.0, 0.0, 1.0])
# Elbow-up seed for the home IK. (This chain's link-6 frame differs from Franka's, so joint 6 reads
# about 1.57 less than on the real arm's "ready" posture.)
READY_Q = np.array([0.0, -0.34, 0.0, -2.26, 0.0, 0.35, 0.0])
FINGER_OPEN, FINGER_CLOSED = 0.04, 0.0  # per finger joint (m)

INVALID_REASONS = ("unreachable", "ik_failure", "collision", "out_of_workspace")

# The Panda's names in the gymnasium-robotics MJCF, and the tool site rosa.sim.world adds to it.
TCP_SITE = "tcp"
# Tool frame on link7: the pads' centre is 0.1654 (finger base) + 0.06 along the flange axis. The
# fingers slide along the finger bodies' y axis (link7's y rotated by -45 deg about z); the tool y
# axis is that line, signed (+135 deg) so that joint 7 sits mid-range at the home orientation.
TCP_OFFSET = 0.2254
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))


def pose_to_rot(rpy: np.ndarray) -> np.ndarray:
    """Orientation part of a 7-DoF vector -> tool rotation matrix in the base frame."""
    return euler_to_mat(rpy) @ HOME_ROT


def rot_to_rpy(rot: np.ndarray) -> np.ndarray:
    return mat_to_euler(np.asarray(rot).reshape(3, 3) @ HOME_ROT.T)


@dataclass(frozen=True)
class MoveConfig:
    """How keyframe moves are executed (20 ms control steps; peak ~0.3 m/s and 1 rad/s)."""

    control_dt: float = 0.02  # seconds of physics per control step (= per waypoint)
    max_step: float = 0.006  # metres of path per waypoint (peak ~0.3 m/s: faster cuts corners)
    max_rot_step: float = 0.02  # radians of path per waypoint
    settle_time: float = 0.6  # max seconds to let the joints converge at the end of the path
    settle_tol: float = 2e-4  # rad: joint error counted as converged
    gripper_time: float = 1.0  # max seconds for the fingers to open/close
    release_settle: float = 0.25  # seconds after opening so a released object comes to rest
    ik_pos_tol: float = 1e-3  # m
    ik_rot_tol: float = np.deg2rad(0.5)  # rad
    ik_iters: int = 200  # for the goal; waypoints warm-start and need few
    reach: float = 0.86  # m from the shoulder (base + 0.333 z): beyond is "unreachable"
    # Positions the TCP may be sent to (base frame). Below z_min the fingertips would be in the table.
    workspace_low: tuple[float, float, float] = (0.05, -0.6, 0.015)
    workspace_high: tuple[float, float, float] = (0.9, 0.6, 0.85)


@dataclass
class RobotState:
    """What the robot reads out about itself (``pose`` is the 7-DoF state vector)."""

    pose: np.ndarray  # float32 (7,) [x, y, z, roll, pitch, yaw, gripper]
    gripper: float  # commanded: 1 open, 0 closed
    finger_distance: float  # metres between the fingers (0 .. 0.08)
    qpos: np.ndarray  # (7,) arm joint positions
    qvel: np.ndarray  # (7,) arm joint velocities

    def frame(self) -> dict:
        """The dense-recording frame dict (without image)."""
        return {
            "pose": self.pose.copy(),
            "gripper": float(self.gripper),
            "finger_distance": float(self.finger_distance),
            "qpos": self.qpos.copy(),
            "qvel": self.qvel.copy(),
        }


@dataclass
class MoveResult:
    invalid: str | None = None
    frames: list[dict] = field(default_factory=list)
    pos_error: float = 0.0
    rot_error: float = 0.0


class Panda:
    """Reads and drives the Panda in a compiled world model (see :mod:`rosa.sim.world`)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, config: MoveConfig | None = None) -> None:
        self.model, self.data = model, data
        self.config = config or MoveConfig()
        jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ARM_JOINTS]
        self.qadr = np.array([model.jnt_qposadr[j] for j in jid])
        self.dadr = np.array([model.jnt_dofadr[j] for j in jid])
        self.q_low = model.jnt_range[jid, 0] + 0.02
        self.q_high = model.jnt_range[jid, 1] - 0.02
        fid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in FINGER_JOINTS]
        self.finger_qadr = np.array([model.jnt_qposadr[j] for j in fid])
        self.finger_dadr = np.array([model.jnt_dofadr[j] for j in fid])
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
        # Actuators 0..6 drive the arm joints, 7..8 the fingers (order of actuator.xml).
        self.arm_act = np.arange(7)
        self.finger_act = np.array([7, 8])
        # The physics step the world was compiled with (rosa.sim.world's TIMESTEP).
        self.timestep = float(model.opt.timestep)
        self.substeps = max(1, round(self.config.control_dt / self.timestep))
        self.ctrl_low = model.actuator_ctrlrange[self.arm_act, 0]
        self.ctrl_high = model.actuator_ctrlrange[self.arm_act, 1]
        # Joint speed the servos can sustain against the damping with half their force to spare.
        self.v_max = 0.5 * model.actuator_forcerange[self.arm_act, 1] / model.dof_damping[self.dadr]
        robot_bodies = [
            b
            for b in range(model.nbody)
            if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b).startswith("panda0_")
        ]
        self.robot_bodies = np.array(robot_bodies)
        self._is_robot_body = np.zeros(model.nbody, bool)
        self._is_robot_body[robot_bodies] = True
        finger_bodies = [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)
            for n in ("panda0_leftfinger", "panda0_rightfinger")
        ]
        self.finger_bodies = np.array(finger_bodies)
        self.table_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
        self._ik = mujoco.MjData(model)  # scratch data: IK never disturbs the simulation
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.gripper_cmd = 1.0
        self.home_q = READY_Q.copy()  # posture bias while solving for the real home posture
        self.home_q = self._solve_home()

    # ------------------------------------------------------------------ readout
    def tcp(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        d = data or self.data
        return d.site_xpos[self.site].copy(), d.site_xmat[self.site].reshape(3, 3).copy()

    def state(self) -> RobotState:
        pos, rot = self.tcp()
        pose = np.concatenate([pos, rot_to_rpy(rot), [self.gripper_cmd]]).astype(np.float32)
        return RobotState(
            pose=pose,
            gripper=self.gripper_cmd,
            finger_distance=float(self.data.qpos[self.finger_qadr].sum()),
            qpos=self.data.qpos[self.qadr].copy(),
            qvel=self.data.qvel[self.dadr].copy(),
        )

    def contacts(self) -> list[tuple[str, str]]:
        """(robot body, other body) pairs currently in contact; the other is never part of the robot."""
        m, d = self.model, self.data
        out: list[tuple[str, str]] = []
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom[0]], m.geom_bodyid[c.geom[1]]
            r1, r2 = self._is_robot_body[b1], self._is_robot_body[b2]
            if r1 == r2:
                continue
            rb, ob = (b1, b2) if r1 else (b2, b1)
            other = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, ob) or "world"
            if ob == 0:  # world body: name the geom instead (table, a fixture)
                g = c.geom[1] if r1 else c.geom[0]
                other = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "world"
            out.append((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, rb), other))
        return out

    def table_collision(self) -> bool:
        """Whether an arm link (not a finger) touches the table: the move-aborting collision."""
        m, d = self.model, self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom[0], c.geom[1]
            if self.table_geom not in (g1, g2):
                continue
            other = m.geom_bodyid[g2 if g1 == self.table_geom else g1]
            if self._is_robot_body[other] and other not in self.finger_bodies:
                return True
        return False

    # ------------------------------------------------------------------ IK
    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self._ik
        d.qpos[:] = self.data.qpos
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return self.tcp(d)

    def ik(
        self, pos: np.ndarray, rot: np.ndarray, q0: np.ndarray, iters: int, posture_gain: float = 0.0
    ) -> tuple[np.ndarray, float, float]:
        """Damped least squares from ``q0``. Returns (q, position error m, rotation error rad).

        ``posture_gain`` > 0 adds a null-space pull towards the home posture (used to find the home
        posture and as a fallback); path tracking uses 0, the minimal joint motion, because a
        null-space drift turns into large joint swings that the servos track with Cartesian error.
        """
        m, d = self.model, self._ik
        d.qpos[:] = self.data.qpos
        q = np.clip(np.asarray(q0, dtype=np.float64).copy(), self.q_low, self.q_high)
        lam2 = 1e-4
        ep, er = np.inf, np.inf
        for _ in range(iters + 1):
            d.qpos[self.qadr] = q
            mujoco.mj_kinematics(m, d)
            cur_p = d.site_xpos[self.site]
            cur_r = d.site_xmat[self.site].reshape(3, 3)
            e_p = pos - cur_p
            e_r = _rotvec(rot @ cur_r.T)
            ep, er = float(np.linalg.norm(e_p)), float(np.linalg.norm(e_r))
            if ep < self.config.ik_pos_tol * 0.2 and er < self.config.ik_rot_tol * 0.2:
                break
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site)
            jac = np.vstack([self._jacp[:, self.dadr], self._jacr[:, self.dadr]])
            err = np.concatenate([e_p, e_r])
            jjt = jac @ jac.T + lam2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            if posture_gain > 0:
                jpinv = jac.T @ np.linalg.inv(jjt)
                dq += (np.eye(7) - jpinv @ jac) @ (posture_gain * (self.home_q - q))
            n = np.abs(dq).max()
            if n > 0.3:
                dq *= 0.3 / n
            q = np.clip(q + dq, self.q_low, self.q_high)
        return q, ep, er

    def _solve_home(self) -> np.ndarray:
        q, ep, er = self.ik(HOME_POSE[:3], pose_to_rot(HOME_POSE[3:6]), READY_Q, iters=500, posture_gain=0.1)
        if ep > 1e-3 or er > 1e-2:
            raise RuntimeError(f"home pose IK failed (error {ep:.4f} m, {er:.4f} rad)")
        return q

    # ------------------------------------------------------------------ control
    def reset_home(self) -> None:
        """Put the arm at the home posture with the gripper open, at rest (no physics stepped)."""
        d = self.data
        d.qpos[self.qadr] = self.home_q
        d.qvel[self.dadr] = 0.0
        d.qpos[self.finger_qadr] = FINGER_OPEN
        d.qvel[self.finger_dadr] = 0.0
        d.ctrl[self.arm_act] = self.home_q
        d.ctrl[self.finger_act] = FINGER_OPEN
        self.gripper_cmd = 1.0

    def _step(self, n: int) -> None:
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    def validate(self, target: np.ndarray) -> str | None:
        cfg = self.config
        if target.shape != (7,) or not np.all(np.isfinite(target)):
            return "out_of_workspace"
        p = target[:3]
        if np.linalg.norm(p - np.array([0.0, 0.0, 0.333])) > cfg.reach:
            return "unreachable"
        if np.any(p < cfg.workspace_low) or np.any(p > cfg.workspace_high):
            return "out_of_workspace"
        return None

    def move(self, target: np.ndarray, record=None) -> MoveResult:
        """Execute one keyframe move to the absolute 7-DoF ``target``; never raises on bad targets.

        ``record`` (optional) is called after every control step and returns a frame dict to keep.
        """
        cfg = self.config
        res = MoveResult()
        target = np.asarray(target, dtype=np.float64).reshape(-1)
        res.invalid = self.validate(target)
        if res.invalid is None:
            goal_p, goal_r = target[:3], pose_to_rot(target[3:6])
            q_now = self.data.qpos[self.qadr].copy()
            # The goal is solved first so that an infeasible target moves nothing.
            _, ep, er = self.ik(goal_p, goal_r, q_now, cfg.ik_iters)
            if ep > cfg.ik_pos_tol or er > cfg.ik_rot_tol:  # stuck at a limit from here? try from home
                _, ep, er = self.ik(goal_p, goal_r, self.home_q, cfg.ik_iters, posture_gain=0.05)
            if ep > cfg.ik_pos_tol or er > cfg.ik_rot_tol:
                res.invalid = "ik_failure"
            else:
                res.invalid = self._track(goal_p, goal_r, res, record)
        if res.invalid is None:
            self._gripper(float(target[6]), res, record)
        else:
            self._hold(res, record)
        pos, rot = self.tcp()
        if target.shape == (7,) and np.all(np.isfinite(target)):
            res.pos_error = float(np.linalg.norm(pos - target[:3]))
            res.rot_error = rotation_angle_between(rot, pose_to_rot(target[3:6]))
        return res

    def _track(self, goal_p, goal_r, res: MoveResult, record) -> str | None:
        cfg = self.config
        p0, r0 = self.tcp()
        dist = float(np.linalg.norm(goal_p - p0))
        ang = rotation_angle_between(r0, goal_r)
        # Smoothstep timing (zero speed at both ends) with 1.5x the waypoints keeps the peak speed at
        # max_step per control step while removing the velocity jumps that set the arm swinging.
        n = max(2, int(np.ceil(1.5 * max(dist / cfg.max_step, ang / cfg.max_rot_step))))
        rel = _rotvec(goal_r @ r0.T)
        q = self.data.ctrl[self.arm_act].copy()
        for i in range(1, n + 1):
            t = i / n
            s = t * t * (3.0 - 2.0 * t)
            wp_p = p0 + s * (goal_p - p0)
            wp_r = _rotvec_to_mat(s * rel) @ r0
            q_prev = q
            q, ep, er = self.ik(wp_p, wp_r, q, 30)
            if ep > cfg.ik_pos_tol * 5 or er > cfg.ik_rot_tol * 5:
                return "ik_failure"
            # Stretch this waypoint's duration when a joint would have to outrun its servo.
            dq = q - q_prev
            n_sub = max(self.substeps, int(np.ceil(np.max(np.abs(dq) / self.v_max) / self.timestep)))
            # Ramp the command across the substeps: step changes every 20 ms make the arm jerk off the path.
            for k in range(1, n_sub + 1):
                self.data.ctrl[self.arm_act] = np.clip(
                    q_prev + dq * (k / n_sub), self.ctrl_low, self.ctrl_high
                )
                mujoco.mj_step(self.model, self.data)
            if record is not None:
                res.frames.append(record())
            if self.table_collision():
                return "collision"
        # Final refinement from where the path ended, then let the servos converge.
        q, ep, er = self.ik(goal_p, goal_r, q, cfg.ik_iters)
        self.data.ctrl[self.arm_act] = q
        for _ in range(int(np.ceil(cfg.settle_time / cfg.control_dt))):
            if (
                np.abs(self.data.qpos[self.qadr] - q).max() < cfg.settle_tol
                and np.abs(self.data.qvel[self.dadr]).max() < 1e-2
            ):
                break
            self._step(self.substeps)
            if record is not None:
                res.frames.append(record())
            if self.table_collision():
                return "collision"
        return None

    def _hold(self, res: MoveResult, record) -> None:
        """After an aborted move: servo to where the arm is now and let it come to rest."""
        self.data.ctrl[self.arm_act] = self.data.qpos[self.qadr]
        self._step(self.substeps)
        if record is not None:
            res.frames.append(record())

    def _gripper(self, g: float, res: MoveResult, record) -> None:
        cfg = self.config
        cmd = 1.0 if g >= 0.5 else 0.0
        if cmd == self.gripper_cmd:
            return
        self.gripper_cmd = cmd
        self.data.ctrl[self.finger_act] = FINGER_OPEN if cmd else FINGER_CLOSED
        steps = int(np.ceil(cfg.gripper_time / cfg.control_dt))
        for k in range(steps):
            self._step(self.substeps)
            if record is not None:
                res.frames.append(record())
            fq = self.data.qpos[self.finger_qadr]
            fv = np.abs(self.data.qvel[self.finger_dadr]).max()
            done_open = cmd == 1.0 and fq.min() > FINGER_OPEN - 1e-3
            stalled = k >= 3 and fv < 2e-3  # closed fully, or clamped on an object
            if done_open or stalled:
                break
        if cmd == 1.0:
            for _ in range(int(np.ceil(cfg.release_settle / cfg.control_dt))):
                self._step(self.substeps)
                if record is not None:
                    res.frames.append(record())


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> axis * angle."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).reshape(9))
    v = np.empty(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def _rotvec_to_mat(v: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    ang = float(np.linalg.norm(v))
    if ang < 1e-12:
        return np.eye(3)
    mujoco.mju_axisAngle2Quat(q, v / ang, ang)
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)
