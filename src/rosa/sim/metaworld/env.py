"""The Gymnasium env: a Meta-World task behind our env contract (image / instruction / 7-DoF state, keyframe moves).

The 7-DoF action ``[x, y, z, roll, pitch, yaw, gripper]``
    Meta-World's hand is position-controlled through a mocap weld with a fixed orientation (pointing down, the
    same as our home orientation). So: ``x, y, z`` is the TCP (``tcp_center``, midway between the fingertips, as
    on our tabletop) in Meta-World's world frame, which its success checks measure; roll, pitch and yaw are
    always 0 (read back as 0; a target whose angles are off 0 by more than :data:`ANGLE_TOLERANCE` is refused as
    ``unreachable``, since the hand cannot turn); gripper 1 = open, 0 = closed (Meta-World's grab effort ``<= 0``
    is open, ``> 0`` closed).

A keyframe move (:meth:`MetaWorldEnv.step`)
    servos the hand toward the target through Meta-World's own delta actions (``[dx, dy, dz, effort]`` in
    ``[-1, 1]``, 1 cm per unit per control step), proportional with :attr:`MoveConfig.gain`, until it is within
    :attr:`MoveConfig.tolerance` or :attr:`MoveConfig.max_control_steps` steps have passed, holding the previous
    gripper command; then, if the gripper command changed, it holds still for :attr:`MoveConfig.gripper_steps`
    with the new one (move, then gripper, as in our tabletop env). ``info["invalid"]`` is ``out_of_workspace``
    (the target would put the hand outside the task's hand box; nothing moves) or ``unreachable`` (a rotation
    asked for), else None. ``info["success"]`` is Meta-World's own ``info["success"]``, true if any control step
    of the move had it (Meta-World's evaluation ends an episode at its first successful step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from rosa.core import CONSTANT_HALF_WIDTH, FEASIBLE_MARGIN, GRIPPER_DIM, POSE_DIM
from rosa.sim import render as rendering
from rosa.sim.metaworld.compat import fix_mocap_welds
from rosa.sim.metaworld.expert import DenseExpert
from rosa.sim.metaworld.tasks import HELD_OUT_VARIANT, VARIATION, ml10_tasks, tasks
from rosa.sim.spaces import SPLITS, action_space, check_action, observation_space

CAMERA = "corner2"
# The margins of the feasible action space (rosa.core.FEASIBLE_MARGIN): radians off the fixed orientation, metres
# beyond the hand's box. The angle tolerance also covers the widest angle a policy trained here can decode (the
# demos' constant 0 fitted to +-CONSTANT_HALF_WIDTH, then widened by the margin), plus float32 slack: else an edge
# bin of roll, pitch or yaw would be refused as a rotation.
# Positions get 1 cm more: experts press up to ~3 mm past the box's faces (the table), so their keyframes widened by
# the feasible margin (the training bounds) reach past the box plus that margin, and a policy's lowest z bin would be
# refused.
WORKSPACE_MARGIN = FEASIBLE_MARGIN[0] + 0.01
ANGLE_TOLERANCE = FEASIBLE_MARGIN[1] + CONSTANT_HALF_WIDTH + 1e-6
OPEN_EFFORT = -1.0
# "Closed" is the grab effort the task's own scripted policy closes with (1.0 unless listed): a firmer grip drops
# the basketball and jams the peg, a lighter one lets the lever slip.
CLOSING_EFFORT: dict[str, float] = {
    "push-v3": 0.6,
    "peg-insert-side-v3": 0.6,
    "basketball-v3": 0.6,
    "sweep-v3": 0.7,
    "shelf-place-v3": 0.7,
    "sweep-into-v3": 0.7,
}
CONTROL_DT = 0.0125  # s: Meta-World's control step (5 substeps of 2.5 ms)
# m between the finger pads: wider reads "open" (they span ~0.02 closed on nothing, ~0.1 fully open).
OPEN_PAD_DISTANCE = 0.05


def flip(image: np.ndarray) -> np.ndarray:
    """Meta-World's ``corner2`` camera is mounted upside down: turn its image half a turn (rows and columns)."""
    return np.ascontiguousarray(image[::-1, ::-1])


@dataclass(frozen=True)
class RobotReadback:
    """What :func:`rosa.data.states.read_back_state` reads: the pose and the measured finger opening (m)."""

    pose: np.ndarray
    finger_distance: float
    open_distance: float


@dataclass(frozen=True)
class MoveConfig:
    """How a keyframe move servos the hand (see the module docstring)."""

    gain: float = 25.0  # delta-action units per metre of error (Meta-World's scripted policies use 4-50)
    tolerance: float = 0.002  # m: the hand has arrived
    max_control_steps: int = 100  # the step cap of one move (1.25 s at Meta-World's 80 Hz)
    gripper_steps: int = 15  # control steps held after a gripper change, for the fingers to close or open

    def __post_init__(self) -> None:
        if self.gain <= 0 or self.tolerance <= 0 or self.max_control_steps < 1 or self.gripper_steps < 0:
            raise ValueError(
                f"MoveConfig: need gain > 0, tolerance > 0, max_control_steps >= 1, gripper_steps >= 0; got {self}"
            )


class _EpisodeSuccess:
    """``env.task.success(env.sim)`` as the evaluation asks it: whether Meta-World reported success this episode."""

    def __init__(self, env: MetaWorldEnv) -> None:
        self.env = env

    def success(self, sim: Any = None) -> bool:
        return bool(self.env._mw_success)


class MetaWorldEnv(gym.Env):
    """A Meta-World task behind our env contract: observations image / instruction / 7-DoF state, keyframe moves."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str,
        variation: str | None = None,
        image_size: int = 128,
        split: str = "train",
        variant: str | None = None,
        record_dense: bool = False,
        dense_images: bool = False,
        terminate_on_invalid: bool = False,
        max_steps: int | None = None,
        render_mode: str = "rgb_array",
        move_config: MoveConfig | None = None,
    ) -> None:
        # Any ML10 task builds (the replay benchmark measures the excluded ones too); only tasks() are offered.
        known = ml10_tasks()
        if task not in known:
            raise KeyError(f"unknown Meta-World task {task!r}; valid: {sorted(tasks())}")
        spec = known[task]
        if variation is not None and variation not in spec.variations:
            raise KeyError(f"task {task!r} has no variation {variation!r}; valid: {list(spec.variations)}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if spec.held_out and split != "unseen":
            raise ValueError(f"task {task!r} is one of ML10's held-out tasks: pass split='unseen' to use it")
        if not spec.held_out and (split == "unseen" or variant is not None):
            raise ValueError(f"task {task!r} has no held-out variants; use split='train'")
        if variant is not None and variant not in spec.unseen_variants:
            raise KeyError(
                f"task {task!r} has no held-out variant {variant!r}; valid: {list(spec.unseen_variants)}"
            )
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode: only 'rgb_array' is supported, got {render_mode!r}")
        self.spec_task, self.task_name, self.split = spec, task, split
        self.image_size = rendering.check_size(image_size)
        self.record_dense, self.dense_images = record_dense, dense_images
        self.terminate_on_invalid = terminate_on_invalid
        self.max_steps = max_steps or spec.max_steps
        self.render_mode = render_mode
        self.move_config = move_config or MoveConfig()
        self._mw: Any = None
        self._renderers: Any = None
        self.instruction = ""
        self.mw_obs: np.ndarray | None = None
        self._gripper_open = True
        self._steps = 0
        self._mw_success = False
        self.episode_seed: int | None = None
        self.task = _EpisodeSuccess(self)
        self.observation_space = observation_space(self.image_size)
        self.action_space = action_space()

    # ------------------------------------------------------------------ Meta-World underneath
    @property
    def sim(self) -> Any:
        """The Meta-World env (``.model``, ``.data``): what :func:`rosa.data.episodes.render_qpos` reads."""
        return self._mw

    def _build(self) -> None:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        fix_mocap_welds()
        # Goal-observable: the scripted policies read the goal from the observation.
        self._mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{self.spec_task.env_name}-goal-observable"](seed=0)
        self._mw.max_path_length = 10**9  # episodes are limited here, in keyframe moves
        self._renderers = rendering.Renderers(self._mw.model)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.episode_seed = seed
        if options:
            raise ValueError(f"reset options: unknown keys {sorted(options)}; valid: none")
        if self._mw is None:
            self._build()
        mw = self._mw
        # A layout per seed: Meta-World draws it from its own generator when the vector is not frozen.
        mw._freeze_rand_vec, mw.seeded_rand_vec = False, True
        mw.seed(int(self.np_random.integers(2**31)))
        self.mw_obs, _ = mw.reset()
        self.instruction = self.spec_task.instructions[
            int(self.np_random.integers(len(self.spec_task.instructions)))
        ]
        self._gripper_open, self._steps, self._mw_success = True, 0, False
        info = {
            "task": self.task_name,
            "variation": VARIATION,
            "variant": HELD_OUT_VARIANT if self.spec_task.held_out else None,
            "split": self.split,
            "instruction": self.instruction,
            "evaluable": True,
            "success": False,
            "invalid": None,
        }
        return self._obs(), info

    def _require_reset(self) -> None:
        if self.mw_obs is None:
            raise RuntimeError("call reset() before step()/render()")

    def tcp_position(self) -> np.ndarray:
        self._require_reset()
        return np.array(self._mw.tcp_center, dtype=np.float64)

    def state(self) -> np.ndarray:
        """The 7-DoF state: TCP position, zero angles, the commanded gripper."""
        return np.array([*self.tcp_position(), 0.0, 0.0, 0.0, float(self._gripper_open)], dtype=np.float32)

    def _obs(self) -> dict:
        return {"image": self.render(), "instruction": self.instruction, "state": self.state()}

    def control_step(self, delta: np.ndarray, open_: bool) -> dict:
        """One Meta-World control step with delta action ``delta`` (3,) and the gripper open or closed."""
        self._gripper_open = bool(open_)
        action = np.array(
            [
                *np.clip(delta, -1.0, 1.0),
                OPEN_EFFORT if open_ else CLOSING_EFFORT.get(self.spec_task.env_name, 1.0),
            ],
            dtype=np.float32,
        )
        self.mw_obs, _, _, _, info = self._mw.step(action)
        self._mw_success = self._mw_success or bool(info.get("success", 0.0))
        return {"success": bool(info.get("success", 0.0))}

    # ------------------------------------------------------------------ keyframe moves
    def validate(self, target: np.ndarray) -> str | None:
        if target.shape != (POSE_DIM,) or not np.all(np.isfinite(target)):
            return "out_of_workspace"
        if np.any(np.abs(target[3:6]) > ANGLE_TOLERANCE):
            return "unreachable"
        # The box bounds the hand body (the mocap), which sits a fixed offset above the TCP. Experts press against
        # its faces (the table), so their keyframes lie on it: a target within WORKSPACE_MARGIN is clipped, not refused.
        hand = target[:3] + self._mw.data.body("hand").xpos - self.tcp_position()
        low, high = self._mw.mocap_low - WORKSPACE_MARGIN, self._mw.mocap_high + WORKSPACE_MARGIN
        if np.any(hand < low) or np.any(hand > high):
            return "out_of_workspace"
        return None

    def step(self, action):
        self._require_reset()
        a = check_action(action)
        cfg = self.move_config
        frames: list[dict] | None = [self.current_frame()] if self.record_dense else None
        success = False
        invalid = self.validate(a)

        def run(delta: np.ndarray, open_: bool) -> None:
            nonlocal success
            success = self.control_step(delta, open_)["success"] or success
            if frames is not None:
                frames.append(self.current_frame())

        if invalid is None:
            for _ in range(cfg.max_control_steps):
                err = a[:3] - self.tcp_position()
                if np.linalg.norm(err) < cfg.tolerance:
                    break
                run(cfg.gain * err, self._gripper_open)
            want_open = bool(a[GRIPPER_DIM] >= 0.5)
            if want_open != self._gripper_open:
                for _ in range(cfg.gripper_steps):
                    run(np.zeros(3), want_open)
        self._steps += 1
        terminated = success or (self.terminate_on_invalid and invalid is not None)
        truncated = not terminated and self._steps >= self.max_steps
        info = {
            "success": success,
            "invalid": invalid,
            "steps": self._steps,
            "pos_error": float(np.linalg.norm(self.tcp_position() - a[:3])),
            "rot_error": float(np.linalg.norm(a[3:6])),
        }
        if frames is not None:
            info["trajectory"] = frames
        return self._obs(), float(success), terminated, truncated, info

    # ------------------------------------------------------------------ readouts
    def robot_state(self) -> RobotReadback:
        """The read-back state (what robot-state samples are labelled with): TCP and measured finger opening."""
        self._require_reset()
        d = self._mw.data
        gap = float(np.linalg.norm(d.body("rightpad").xpos - d.body("leftpad").xpos))
        pose = self.state()
        pose[GRIPPER_DIM] = float(gap > OPEN_PAD_DISTANCE)
        return RobotReadback(pose=pose, finger_distance=gap, open_distance=OPEN_PAD_DISTANCE)

    def object_poses(self) -> dict[str, np.ndarray]:
        """``{object: [x, y, z, qw, qx, qy, qz]}`` of the task's objects, to detect objects moved by accident."""
        self._require_reset()
        pos = np.asarray(self._mw._get_pos_objects(), dtype=np.float64).reshape(-1, 3)
        quat = np.asarray(self._mw._get_quat_objects(), dtype=np.float64).reshape(-1, 4)
        # Meta-World reports zeros for an object it gives no orientation (drawer-close, window-open): read as no turn.
        quat[~quat.any(axis=1)] = (1.0, 0.0, 0.0, 0.0)
        return {f"object{i}": np.concatenate([p, q]) for i, (p, q) in enumerate(zip(pos, quat, strict=True))}

    def settle(self, seconds: float = 0.3) -> None:
        """Hold the hand still for ``seconds`` of simulated time."""
        self._require_reset()
        for _ in range(int(np.ceil(seconds / CONTROL_DT))):
            self.control_step(np.zeros(3), self._gripper_open)

    def current_frame(self, image: bool | None = None) -> dict:
        """The dense-recording frame now: pose (7,), gripper, qpos, qvel, sim_qpos[, image]."""
        self._require_reset()
        d = self._mw.data
        f = {
            "pose": self.state(),
            "gripper": float(self._gripper_open),
            "qpos": d.qpos.copy(),
            "qvel": d.qvel.copy(),
            "sim_qpos": d.qpos.copy(),
        }
        if self.dense_images if image is None else image:
            f["image"] = self.render()
        return f

    def render(self, camera: str = CAMERA, size: int | None = None) -> np.ndarray:
        self._require_reset()
        return flip(self._renderers.render(self._mw.data, size or self.image_size, camera))

    def camera_matrix(self, camera: str = CAMERA, size: int | None = None) -> np.ndarray:
        """3x4 projection from world points to pixels (u right, v down) of the flipped image."""
        self._require_reset()
        s = size or self.image_size
        turn = np.array([[-1.0, 0.0, s], [0.0, -1.0, s], [0.0, 0.0, 1.0]])  # the half turn of flip()
        return turn @ rendering.camera_matrix(self._mw.model, self._mw.data, camera, s)

    def project(self, points: np.ndarray, camera: str = CAMERA, size: int | None = None) -> np.ndarray:
        return rendering.project(self.camera_matrix(camera, size), points)

    def expert(self) -> DenseExpert:
        """Meta-World's scripted policy for this task (it reads privileged state from the observation)."""
        self._require_reset()
        from metaworld.policies import ENV_POLICY_MAP

        return DenseExpert(ENV_POLICY_MAP[self.spec_task.env_name]())

    def close(self) -> None:
        if self._renderers is not None:
            self._renderers.close()
        if self._mw is not None:
            self._mw.close()
        self._mw, self._renderers, self.mw_obs = None, None, None
