"""The Gymnasium env over every task, the plain factory, and ``rosa/<Task>-v0`` registration.

Importing this module is cheap (``import rosa`` does it): ids are registered with entry-point
strings from the task *file names*, and MuJoCo is only imported when an env is built.

Episode flow: ``reset(seed)`` picks the variation (unless fixed), the variant (split="unseen"
only), builds or reuses the compiled model, lays the scene out and phrases the instruction, all
from the one seed. ``step(action)`` executes one keyframe move to the absolute 7-DoF target (see
:mod:`rosa.sim.robot`); ``info["invalid"]`` names why a move was refused or aborted, or is None.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from rosa.sim.spaces import SPLITS, action_space, check_action, gym_id, observation_space


def _registry(kind: str = "all") -> dict[str, Any]:
    from rosa.sim import metaworld, scenes
    from rosa.sim.tasks import load_all

    tasks: dict[str, Any] = dict(load_all())
    tasks.update(metaworld.tasks())  # empty unless the optional metaworld package is installed
    tasks.update(scenes.SCENES)
    if kind == "all":
        return tasks
    want = kind == "benchmark"
    if kind not in ("benchmark", "scene"):
        raise ValueError(f"list_tasks: kind must be 'benchmark', 'tabletop', 'scene' or 'all', got {kind!r}")
    return {k: v for k, v in tasks.items() if v.evaluable == want}


def list_tasks(kind: str = "benchmark") -> dict[str, list[str]]:
    """``{task: [variations]}``; ``kind`` is "benchmark" (evaluable tasks: the tabletop's, then Meta-World's
    when it is installed), "tabletop" (the tabletop's only), "scene" (irrelevant scenes for robot-state
    collection, no expert or success) or "all"."""
    if kind == "tabletop":
        from rosa.sim import metaworld

        return {k: v for k, v in list_tasks("benchmark").items() if k not in metaworld.tasks()}
    return {k: list(v.variations) for k, v in _registry(kind).items()}


def list_variants() -> dict[str, list[str]]:
    """``{task: [held-out variants]}`` for tasks that have any (used only by split="unseen")."""
    return {k: list(v.unseen_variants) for k, v in _registry("benchmark").items() if v.unseen_variants}


def task_class(task: str) -> type:
    reg = _registry("all")
    if task not in reg:
        bench = sorted(k for k, v in reg.items() if v.evaluable)
        scenes = sorted(k for k, v in reg.items() if not v.evaluable)
        from rosa.sim import metaworld

        raise KeyError(
            f"unknown task {task!r}; valid tasks: {bench}; state-collection scenes: {scenes}"
            + metaworld.left_out([task])
        )
    return reg[task]


class RosaEnv(gym.Env):
    """Tabletop Franka Panda env: observations are the front image, the instruction and the state."""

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
        shadows: bool = False,
        terminate_on_invalid: bool = False,
        max_steps: int | None = None,
        render_mode: str = "rgb_array",
        move_config=None,
    ) -> None:
        from rosa.sim import metaworld
        from rosa.sim import render as _render

        if task in metaworld.tasks():
            raise ValueError(
                f"{task!r} is a Meta-World task: build it with rosa.sim.make_env or gymnasium.make"
            )
        self.task_cls = task_class(task)
        self.task_name = task
        cls = self.task_cls
        if variation is not None and variation not in cls.variations:
            raise KeyError(f"task {task!r} has no variation {variation!r}; valid: {list(cls.variations)}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if split == "train" and variant is not None:
            raise ValueError(f"variant {variant!r} is held out: pass split='unseen' to use it")
        if split == "unseen":
            if not cls.unseen_variants:
                raise ValueError(f"task {task!r} has no held-out variants; use split='train'")
            if variant is not None and variant not in cls.unseen_variants:
                raise KeyError(
                    f"task {task!r} has no held-out variant {variant!r}; valid: {list(cls.unseen_variants)}"
                )
        if render_mode != "rgb_array":
            raise ValueError(f"render_mode: only 'rgb_array' is supported, got {render_mode!r}")
        self.image_size = _render.check_size(image_size)
        self.fixed_variation, self.split, self.fixed_variant = variation, split, variant
        self.record_dense, self.dense_images = record_dense, dense_images
        self.shadows, self.terminate_on_invalid = shadows, terminate_on_invalid
        self.max_steps = max_steps or cls.max_steps
        self.render_mode = render_mode
        self.move_config = move_config
        self._scenes: dict[Any, tuple[Any, Any]] = {}  # scene key -> (Sim, Renderers)
        self.sim = None
        self.task = None
        self.instruction = ""
        self._expert = None
        self._steps = 0
        self.observation_space = observation_space(self.image_size)
        self.action_space = action_space()

    # ------------------------------------------------------------------ episode
    def _scene(self, task) -> tuple[Any, Any]:
        key = task.scene_key()
        if key not in self._scenes:
            from rosa.sim.render import Renderers
            from rosa.sim.robot import Panda
            from rosa.sim.world import Sim, build_model

            model = build_model(task.scene(), name=self.task_name, shadows=self.shadows)
            sim = Sim(model)
            if self.move_config is not None:
                sim.robot = Panda(model, sim.data, self.move_config)
            self._scenes[key] = (sim, Renderers(model))
        return self._scenes[key]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        options = dict(options or {})
        cls = self.task_cls
        variation = options.pop("variation", None) or self.fixed_variation
        if variation is None:
            variation = cls.variations[int(rng.integers(len(cls.variations)))]
        variant = options.pop("variant", None) or self.fixed_variant
        if self.split == "unseen" and variant is None:
            variant = cls.unseen_variants[int(rng.integers(len(cls.unseen_variants)))]
        if options:
            raise ValueError(
                f"reset options: unknown keys {sorted(options)}; valid: ['variation', 'variant']"
            )
        if variant is not None and self.split != "unseen":
            raise ValueError(f"variant {variant!r} is held out: make the env with split='unseen'")
        self.task = cls(variation, variant)
        self.sim, self._renderers = self._scene(self.task)
        self.sim.reset()
        self.task.reset(self.sim, rng)
        self.sim.forward()
        self.sim.settle(0.1)  # objects placed at rest height settle their contacts
        self.instruction = self.task.instruction(rng)
        self._expert = None
        self._steps = 0
        info = {
            "task": self.task_name,
            "variation": variation,
            "variant": variant,
            "split": self.split,
            "instruction": self.instruction,
            "evaluable": cls.evaluable,
            "success": False,
            "invalid": None,
        }
        return self._obs(), info

    def _obs(self) -> dict:
        return {"image": self.render(), "instruction": self.instruction, "state": self.sim.robot.state().pose}

    def _require_reset(self) -> None:
        if self.sim is None:
            raise RuntimeError("call reset() before step()/render()")

    def step(self, action):
        self._require_reset()
        a = check_action(action)
        frames: list[dict] | None = [self.current_frame()] if self.record_dense else None
        res = self.sim.robot.move(a, record=self.current_frame if self.record_dense else None)
        self._steps += 1
        success = bool(self.task.success(self.sim)) if self.task_cls.evaluable else False
        terminated = success or (self.terminate_on_invalid and res.invalid is not None)
        truncated = not terminated and self._steps >= self.max_steps
        info = {
            "success": success,
            "invalid": res.invalid,
            "steps": self._steps,
            "pos_error": res.pos_error,
            "rot_error": res.rot_error,
        }
        if frames is not None:
            info["trajectory"] = frames + res.frames
        return self._obs(), float(success), terminated, truncated, info

    # ------------------------------------------------------------------ readouts
    def current_frame(self, image: bool | None = None) -> dict:
        """The dense-recording frame now: pose (7,), gripper, finger_distance, qpos, qvel[, image]."""
        self._require_reset()
        f = self.sim.robot.state().frame()
        if self.dense_images if image is None else image:
            f["image"] = self.render()
        return f

    def robot_state(self):
        self._require_reset()
        return self.sim.robot.state()

    def contacts(self) -> list[tuple[str, str]]:
        """(robot body, scene body or geom) pairs in contact now."""
        self._require_reset()
        return self.sim.robot.contacts()

    def render(self, camera: str = "front", size: int | None = None) -> np.ndarray:
        self._require_reset()
        return self._renderers.render(self.sim.data, size or self.image_size, camera)

    def camera_matrix(self, camera: str = "front", size: int | None = None) -> np.ndarray:
        """3x4 projection from base-frame points to pixels (u right, v down) at the env's image size."""
        from rosa.sim.render import camera_matrix

        self._require_reset()
        return camera_matrix(self.sim.model, self.sim.data, camera, size or self.image_size)

    def project(self, points_base: np.ndarray, camera: str = "front", size: int | None = None) -> np.ndarray:
        from rosa.sim.render import project

        return project(self.camera_matrix(camera, size), points_base)

    def pixel_extent(self, body: str, size: int | None = None) -> tuple[float, float]:
        """(width, height) in pixels of the projected bounding box of ``body``'s visible geoms."""
        self._require_reset()
        m, d = self.sim.model, self.sim.data
        ids = self.sim._subtree(body)
        pts = []
        for g in range(m.ngeom):
            if m.geom_bodyid[g] not in ids or m.geom_rgba[g, 3] == 0 or m.geom_group[g] > 2:
                continue
            c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
            pts.append(corners @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
        if not pts:
            raise KeyError(f"body {body!r} has no visible geoms")
        uv = self.project(np.concatenate(pts), size=size)
        span = uv.max(0) - uv.min(0)
        return float(span[0]), float(span[1])

    def object_poses(self) -> dict[str, np.ndarray]:
        """``{body: [x, y, z, qw, qx, qy, qz]}`` of every free body, to detect objects moved by accident."""
        self._require_reset()
        return {
            b: np.concatenate([self.sim.body_pos(b), self.sim.data.xquat[self.sim.body_id(b)]])
            for b in self.sim.free_bodies()
        }

    def settle(self, seconds: float = 0.3) -> None:
        self._require_reset()
        self.sim.settle(seconds)

    def expert(self):
        """The scripted expert of the current episode (uses privileged state)."""
        self._require_reset()
        if not self.task_cls.evaluable:
            raise ValueError(f"{self.task_name!r} is a state-collection scene: it has no expert")
        if self._expert is None:
            from rosa.sim.tasks.base import Expert

            self._expert = Expert(self.task.expert(self.sim))
        return self._expert

    def close(self) -> None:
        for _, r in self._scenes.values():
            r.close()
        self._scenes.clear()
        self.sim = None


def make_env(
    task: str,
    variation: str | None = None,
    image_size: int = 128,
    split: str = "train",
    variant: str | None = None,
    record_dense: bool = False,
    **kw,
) -> RosaEnv | Any:
    """Build a :class:`RosaEnv` directly (no Gymnasium wrappers); a Meta-World task gives a
    :class:`rosa.sim.metaworld.MetaWorldEnv`, which keeps the same contract."""
    from rosa.sim import metaworld

    env_class = metaworld.MetaWorldEnv if task in metaworld.tasks() else RosaEnv
    return env_class(
        task,
        variation=variation,
        image_size=image_size,
        split=split,
        variant=variant,
        record_dense=record_dense,
        **kw,
    )


def _register_gym_ids() -> None:
    from rosa.sim.tasks import task_module_names

    for name in task_module_names():
        tid = gym_id(name)
        if tid not in gym.registry:
            gym.register(id=tid, entry_point="rosa.sim.envs:RosaEnv", kwargs={"task": name})


_register_gym_ids()
