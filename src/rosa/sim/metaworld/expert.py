"""The dense scripted expert: Meta-World's scripted policy recorded so that Algorithm 1 cuts it into keyframes.

The experts are Meta-World's scripted policies (``metaworld.policies.ENV_POLICY_MAP``): dense, one delta action per
control step. :meth:`rosa.sim.metaworld.MetaWorldEnv.expert` wraps one as a :class:`DenseExpert`, whose recorded
trajectory Algorithm 1 cuts into keyframes (:func:`rosa.data.episodes.run_expert_episode`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from rosa.core import GRIPPER_DIM

if TYPE_CHECKING:
    from rosa.sim.metaworld.env import MetaWorldEnv

# The dense expert pauses where its policy turns by more than TURN_ANGLE, between two steps or since the heading of
# the first move after the last pause (moves of at least MIN_MOVE delta-action units), for at most PAUSE_STEPS, until
# the TCP moves less than REST_STEP metres in one step.
TURN_ANGLE, MIN_MOVE, PAUSE_STEPS, REST_STEP = np.deg2rad(30.0), 0.1, 40, 3e-4
# The fingers are at rest when a finger joint moves less than FINGER_REST metres in a step (at most FINGER_STEPS).
FINGER_REST, FINGER_STEPS = 5e-4, 30
AFTER_SUCCESS = 10  # control steps the dense expert runs on after its first success (see DenseExpert.rollout)


def _turns(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two delta actions, both of a real move, point more than ``TURN_ANGLE`` apart."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < MIN_MOVE or nb < MIN_MOVE:
        return False
    return float(a @ b) / (na * nb) < np.cos(TURN_ANGLE)


def _finger_adr(env: MetaWorldEnv) -> int:
    """Where a finger joint (``r_close``) sits in ``qpos``: how far the fingers are closed."""
    return int(env.sim.model.jnt_qposadr[env.sim.model.joint("r_close").id])


def _gripper_as_grasped(env: MetaWorldEnv, frames: list[dict], initial: float) -> list[dict]:
    """The recorded gripper changes where the fingers come to rest after a command change, not at the command.

    This is where Meta-World's gripper signal differs from our tabletop's: its policies switch the effort while the
    hand is still moving (push closes 6 cm above the puck), and the fingers take ~15 control steps to close, so the
    grasp happens where they stop. Algorithm 1 marks the gripper change; moved there, its keyframe is the grasp
    pose, and a replay (move, then gripper) closes around the object instead of landing on it with closed fingers.
    """
    adr = _finger_adr(env)
    # Frame 0 is the state before the first step (``initial``), so a policy that closes on its very first step (the
    # hand starts at sweep-into's cube) has its grasp moved too, not recorded as closed from the start.
    finger = np.array([np.nan] + [f["qpos"][adr] for f in frames])
    commanded = np.array([initial] + [f["pose"][GRIPPER_DIM] for f in frames])
    recorded = commanded.copy()
    for c in np.flatnonzero(np.diff(commanded)) + 1:
        stop = c
        while (
            stop + 1 < len(commanded)
            and stop - c < FINGER_STEPS
            and abs(finger[stop + 1] - finger[stop]) > FINGER_REST
        ):
            stop += 1
        recorded[c:stop] = commanded[c - 1]
    for f, g in zip(frames, recorded[1:], strict=True):
        f["pose"] = f["pose"].copy()
        f["pose"][GRIPPER_DIM] = g
        f["gripper"] = float(g)
    return frames


class DenseExpert:
    """A Meta-World scripted policy: :meth:`rollout` runs it for a whole episode, one delta action per step."""

    dense = True

    def __init__(self, policy: Any, max_control_steps: int = 500, after_success: int = AFTER_SUCCESS) -> None:
        self.policy = policy
        self.max_control_steps = max_control_steps
        self.after_success = after_success

    def _wait_for_fingers(self, env: MetaWorldEnv, open_: bool, frames: list[dict]) -> None:
        """Hold the hand still until the fingers are at rest (or ``FINGER_STEPS`` have passed)."""
        adr = _finger_adr(env)
        for _ in range(FINGER_STEPS):
            before = float(env.sim.data.qpos[adr])
            env.control_step(np.zeros(3), open_)
            frames.append(env.current_frame())
            if abs(float(env.sim.data.qpos[adr]) - before) < FINGER_REST:
                return

    def _pause(self, env: MetaWorldEnv, open_: bool, frames: list[dict]) -> None:
        """Hold the hand still until it is at rest (or ``PAUSE_STEPS`` have passed)."""
        for _ in range(PAUSE_STEPS):
            before = env.tcp_position()
            env.control_step(np.zeros(3), open_)
            frames.append(env.current_frame())
            if np.linalg.norm(env.tcp_position() - before) < REST_STEP:
                return

    def rollout(self, env: MetaWorldEnv) -> tuple[list[dict], bool]:
        """Run to Meta-World's first success (or the step limit) and ``after_success`` steps on: the frames after
        each step, and success. The steps on put the last keyframe inside the success region, not on its edge,
        where a replay that stops a few millimetres short would miss it."""
        frames: list[dict] = []
        left = None
        previous: np.ndarray | None = None
        heading: np.ndarray | None = None  # the first real move since the last pause
        adr = _finger_adr(env)
        initial = float(env.state()[GRIPPER_DIM])

        def finger_of(frame: dict) -> float:
            return float(frame["qpos"][adr])

        for _ in range(self.max_control_steps):
            action = np.asarray(self.policy.get_action(env.mw_obs), dtype=np.float64)
            # A turn is the policy switching waypoints, or a moving target's arc (a door, a lever) bending: come to
            # rest there first, so that Algorithm 1, which marks the frames where the arm stops, finds the waypoint
            # (the policies themselves never stop), and a straight keyframe move does not cut the corner.
            if (previous is not None and _turns(previous, action[:3])) or (
                heading is not None and _turns(heading, action[:3])
            ):
                self._pause(env, env.state()[GRIPPER_DIM] >= 0.5, frames)
                action = np.asarray(self.policy.get_action(env.mw_obs), dtype=np.float64)
                heading = None
            # Moving off from a hold while the fingers still close would carry the grasp away from the object
            # (pick-place leaves 1-2 cm past the puck): wait for the fingers, so the grasp keyframe is at the object.
            moving_fingers = (
                len(frames) >= 2 and abs(finger_of(frames[-1]) - finger_of(frames[-2])) > FINGER_REST
            )
            if (
                moving_fingers
                and previous is not None
                and np.linalg.norm(previous) < MIN_MOVE <= np.linalg.norm(action[:3])
            ):
                self._wait_for_fingers(env, env.state()[GRIPPER_DIM] >= 0.5, frames)
                action = np.asarray(self.policy.get_action(env.mw_obs), dtype=np.float64)
            if heading is None and np.linalg.norm(action[:3]) >= MIN_MOVE:
                heading = action[:3]
            previous = action[:3]
            info = env.control_step(action[:3], open_=bool(action[3] <= 0))
            frames.append(env.current_frame())
            if info["success"] and left is None:
                left = self.after_success
            if left is not None:
                if left == 0:
                    break
                left -= 1
        return _gripper_as_grasped(env, frames, initial), left is not None
