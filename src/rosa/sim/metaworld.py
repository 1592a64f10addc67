"""Meta-World (``metaworld`` 3.x, Gymnasium) as a second benchmark: ML10's tasks behind our keyframe-move env.

Tasks
    The training tasks are Meta-World's ML10 training tasks and the held-out (``split="unseen"``) tasks are ML10's
    test tasks, both read from the package's own benchmark definition (``metaworld.env_dict.ML10_V3``, what
    ``metaworld.ML10`` builds from). Task names are ``mw_`` plus the Meta-World name without its version
    (``pick-place-v3`` -> ``mw_pick_place``), Gymnasium ids ``rosa/MwPickPlace-v0`` (registered when this module is
    imported; :func:`rosa.sim.list_tasks` imports it). Every task has one variation, ``default``: Meta-World
    randomises object and goal positions per episode from the reset seed. A held-out task has the one held-out
    variant ``held_out_task`` and can only be made with ``split="unseen"``, so no training collection sees it.

The 7-DoF action ``[x, y, z, roll, pitch, yaw, gripper]``
    Meta-World's hand is position-controlled through a mocap weld with a fixed orientation (pointing down, the
    same as our home orientation). So: ``x, y, z`` is the TCP (``tcp_center``, midway between the fingertips, as
    on our tabletop) in Meta-World's world frame, which its success checks measure; roll, pitch and yaw are always 0 (read back as 0; a target
    whose angles are off 0 by more than :data:`ANGLE_TOLERANCE` is refused as ``unreachable``, since the hand
    cannot turn); gripper 1 = open, 0 = closed (Meta-World's grab effort ``<= 0`` is open, ``> 0`` closed).

A keyframe move (:meth:`MetaWorldEnv.step`)
    servos the hand toward the target through Meta-World's own delta actions (``[dx, dy, dz, effort]`` in
    ``[-1, 1]``, 1 cm per unit per control step), proportional with :attr:`MoveConfig.gain`, until it is within
    :attr:`MoveConfig.tolerance` or :attr:`MoveConfig.max_control_steps` steps have passed, holding the previous
    gripper command; then, if the gripper command changed, it holds still for :attr:`MoveConfig.gripper_steps`
    with the new one (move, then gripper, as in our tabletop env). ``info["invalid"]`` is ``out_of_workspace``
    (the target would put the hand outside the task's hand box; nothing moves) or ``unreachable`` (a rotation asked for), else None.
    ``info["success"]`` is Meta-World's own ``info["success"]``, true if any control step of the move had it
    (Meta-World's evaluation ends an episode at its first successful step).

The experts are Meta-World's scripted policies (``metaworld.policies.ENV_POLICY_MAP``): dense, one delta action per
control step. :meth:`MetaWorldEnv.expert` wraps one as a dense expert whose recorded trajectory Algorithm 1 cuts
into keyframes (:func:`rosa.data.episodes.run_expert_episode`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from rosa.core import CONSTANT_HALF_WIDTH, FEASIBLE_MARGIN, GRIPPER_DIM, POSE_DIM
from rosa.sim.spaces import SPLITS, action_space, check_action, gym_id, observation_space

PREFIX = "mw_"
VARIATION = "default"
HELD_OUT_VARIANT = "held_out_task"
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
# The dense expert pauses where its policy turns by more than TURN_ANGLE between two steps of at least MIN_MOVE
# (delta-action units), for at most PAUSE_STEPS, until the TCP moves less than REST_STEP metres in one step.
TURN_ANGLE, MIN_MOVE, PAUSE_STEPS, REST_STEP = np.deg2rad(30.0), 0.1, 40, 3e-4
# The fingers are at rest when a finger joint moves less than FINGER_REST metres in a step (at most FINGER_STEPS).
FINGER_REST, FINGER_STEPS = 5e-4, 30
CONTROL_DT = 0.0125  # s: Meta-World's control step (5 substeps of 2.5 ms)
# m between the finger pads: wider reads "open" (they span ~0.02 closed on nothing, ~0.1 fully open).
OPEN_PAD_DISTANCE = 0.05
AFTER_SUCCESS = 10  # control steps the dense expert runs on after its first success (see DenseExpert.rollout)

# Several phrasings per task; keyed by the Meta-World name so that a renamed or missing task fails loudly.
INSTRUCTIONS: dict[str, tuple[str, ...]] = {
    "reach-v3": ("reach the goal position", "move your hand to the target", "go to the goal point"),
    "push-v3": (
        "push the puck to the goal",
        "slide the puck to the target",
        "push the block to the goal spot",
    ),
    "pick-place-v3": (
        "pick up the puck and place it at the goal",
        "grasp the puck and put it on the target",
        "move the puck to the goal through the air",
    ),
    "door-open-v3": ("open the door", "pull the door open", "swing the door open by its handle"),
    "drawer-close-v3": ("close the drawer", "push the drawer shut", "slide the drawer closed"),
    "button-press-topdown-v3": (
        "press the button from the top",
        "push the button down",
        "press down on the button",
    ),
    "peg-insert-side-v3": (
        "insert the peg into the hole from the side",
        "put the peg in the hole",
        "pick up the peg and push it into the hole",
    ),
    "window-open-v3": ("open the window", "slide the window open", "push the window sideways to open it"),
    "sweep-v3": (
        "sweep the puck off the table",
        "push the puck off the edge",
        "sweep the block off the table",
    ),
    "basketball-v3": (
        "put the ball into the basket",
        "dunk the basketball",
        "pick up the ball and drop it in the hoop",
    ),
    "drawer-open-v3": ("open the drawer", "pull the drawer open", "slide the drawer out"),
    "door-close-v3": ("close the door", "push the door shut", "swing the door closed"),
    "shelf-place-v3": (
        "place the puck on the shelf",
        "put the block onto the shelf",
        "pick up the puck and set it on the shelf",
    ),
    "sweep-into-v3": (
        "sweep the puck into the hole",
        "push the puck into the hole",
        "slide the block into the hole",
    ),
    "lever-pull-v3": ("pull the lever up", "raise the lever", "lift the lever"),
}

# Tasks whose keyframe replay falls short of 95 % (results/metaworld/replay.md says why): not offered.
EXCLUDED: frozenset[str] = frozenset({"mw_pick_place", "mw_door_open", "mw_sweep_into", "mw_lever_pull"})


def available() -> bool:
    """Whether the optional ``metaworld`` package can be imported (``pip install --no-deps metaworld``)."""
    try:
        import metaworld  # noqa: F401
    except ImportError:
        return False
    return True


def task_name(env_name: str) -> str:
    """``pick-place-v3`` -> ``mw_pick_place``."""
    return PREFIX + env_name.rsplit("-v", 1)[0].replace("-", "_")


@dataclass(frozen=True)
class MetaWorldTask:
    """One Meta-World task as the task registry sees it (the attributes :func:`rosa.sim.list_tasks` reads)."""

    name: str
    env_name: str
    held_out: bool
    instructions: tuple[str, ...]
    evaluable: bool = True
    max_steps: int = 25  # keyframe moves per episode, as for our tabletop tasks

    @property
    def variations(self) -> tuple[str, ...]:
        return (VARIATION,)

    @property
    def unseen_variants(self) -> tuple[str, ...]:
        return (HELD_OUT_VARIANT,) if self.held_out else ()


@lru_cache(maxsize=1)
def ml10_tasks() -> dict[str, MetaWorldTask]:
    """``{name: task}``: all of ML10's training tasks, then its held-out test tasks; empty without ``metaworld``."""
    if not available():
        return {}
    from metaworld.env_dict import ML10_V3

    out = {}
    for split, held_out in (("train", False), ("test", True)):
        for env_name in ML10_V3[split]:
            if env_name not in INSTRUCTIONS:
                raise KeyError(
                    f"Meta-World task {env_name!r} of ML10 has no instructions in rosa.sim.metaworld"
                )
            name = task_name(env_name)
            out[name] = MetaWorldTask(name, env_name, held_out, INSTRUCTIONS[env_name])
    return out


def tasks() -> dict[str, MetaWorldTask]:
    """The ML10 tasks rosa offers (:func:`ml10_tasks` without :data:`EXCLUDED`): listed, registered, collectable."""
    return {k: v for k, v in ml10_tasks().items() if k not in EXCLUDED}


def fix_mocap_welds() -> None:
    """Make Meta-World's ``reset_mocap_welds`` write rows of the model's own width (idempotent)."""
    import mujoco
    from metaworld.sawyer_xyz_env import SawyerMocapBase

    if getattr(SawyerMocapBase.reset_mocap_welds, "_rosa_fixed", False):
        return

    def reset_mocap_welds(self) -> None:
        # MuJoCo >= 3.4 stores 12 numbers per weld (3.3, which metaworld pins, 11): pad Meta-World's 11.
        if self.model.nmocap > 0 and self.model.eq_data is not None:
            row = np.zeros(self.model.eq_data.shape[1])
            row[:11] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]
            for i in range(self.model.eq_data.shape[0]):
                if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                    self.model.eq_data[i] = row

    reset_mocap_welds._rosa_fixed = True  # type: ignore[attr-defined]
    SawyerMocapBase.reset_mocap_welds = reset_mocap_welds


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


def _turns(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two delta actions, both of a real move, point more than ``TURN_ANGLE`` apart."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < MIN_MOVE or nb < MIN_MOVE:
        return False
    return float(a @ b) / (na * nb) < np.cos(TURN_ANGLE)


def _gripper_as_grasped(env: MetaWorldEnv, frames: list[dict]) -> list[dict]:
    """The recorded gripper changes where the fingers come to rest after a command change, not at the command.

    This is where Meta-World's gripper signal differs from our tabletop's: its policies switch the effort while the
    hand is still moving (push closes 6 cm above the puck), and the fingers take ~15 control steps to close, so the
    grasp happens where they stop. Algorithm 1 marks the gripper change; moved there, its keyframe is the grasp
    pose, and a replay (move, then gripper) closes around the object instead of landing on it with closed fingers.
    """
    adr = env.sim.model.jnt_qposadr[env.sim.model.joint("r_close").id]
    finger = np.array([f["qpos"][adr] for f in frames])
    commanded = np.array([f["pose"][GRIPPER_DIM] for f in frames])
    recorded = commanded.copy()
    for c in np.flatnonzero(np.diff(commanded)) + 1:
        stop = c
        while (
            stop + 1 < len(frames)
            and stop - c < FINGER_STEPS
            and abs(finger[stop + 1] - finger[stop]) > FINGER_REST
        ):
            stop += 1
        recorded[c:stop] = commanded[c - 1]
    for f, g in zip(frames, recorded, strict=True):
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
        for _ in range(self.max_control_steps):
            action = np.asarray(self.policy.get_action(env.mw_obs), dtype=np.float64)
            # A sharp turn is the policy switching waypoints: come to rest there first, so that Algorithm 1, which
            # marks the frames where the arm stops, finds the waypoint (the policies themselves never stop).
            if previous is not None and _turns(previous, action[:3]):
                self._pause(env, env.state()[GRIPPER_DIM] >= 0.5, frames)
                action = np.asarray(self.policy.get_action(env.mw_obs), dtype=np.float64)
            previous = action[:3]
            info = env.control_step(action[:3], open_=bool(action[3] <= 0))
            frames.append(env.current_frame())
            if info["success"] and left is None:
                left = self.after_success
            if left is not None:
                if left == 0:
                    break
                left -= 1
        return _gripper_as_grasped(env, frames), left is not None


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
        from rosa.sim import render as _render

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
        self.image_size = _render.check_size(image_size)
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

        from rosa.sim.render import Renderers

        fix_mocap_welds()
        # Goal-observable: the scripted policies read the goal from the observation.
        self._mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{self.spec_task.env_name}-goal-observable"](seed=0)
        self._mw.max_path_length = 10**9  # episodes are limited here, in keyframe moves
        self._renderers = Renderers(self._mw.model)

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
        from rosa.sim.render import camera_matrix

        self._require_reset()
        s = size or self.image_size
        turn = np.array([[-1.0, 0.0, s], [0.0, -1.0, s], [0.0, 0.0, 1.0]])  # the half turn of flip()
        return turn @ camera_matrix(self._mw.model, self._mw.data, camera, s)

    def project(self, points: np.ndarray, camera: str = CAMERA, size: int | None = None) -> np.ndarray:
        from rosa.sim.render import project

        return project(self.camera_matrix(camera, size), points)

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


def gym_ids() -> dict[str, str]:
    """``{task: Gymnasium id}`` of every Meta-World task."""

    return {name: gym_id(name) for name in tasks()}


def _register_gym_ids() -> None:
    for name, tid in gym_ids().items():
        if tid not in gym.registry:
            gym.register(id=tid, entry_point="rosa.sim.metaworld:MetaWorldEnv", kwargs={"task": name})


_register_gym_ids()
