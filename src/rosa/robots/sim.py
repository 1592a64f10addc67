"""The MuJoCo env (:mod:`rosa.sim`) behind the :class:`rosa.robots.Robot` protocol, so every deployment path
(``rosa run``, robot-state collection, the policy server's clients) can be exercised without hardware."""

from __future__ import annotations

import numpy as np

from rosa.data.states import read_back_state
from rosa.robots.base import MoveResult, SafetyBox
from rosa.sim import make_env
from rosa.sim.robot import HOME_POSE, MoveConfig


def default_sim_safety_box() -> SafetyBox:
    """The Panda's TCP workspace of the sim (``rosa.sim.robot.MoveConfig``), no orientation limits."""
    cfg = MoveConfig()
    return SafetyBox(low=tuple(cfg.workspace_low), high=tuple(cfg.workspace_high))


class SimRobot:
    """A :class:`rosa.robots.Robot` on ``rosa.sim.make_env(task, ...)``; ``reset(seed)`` starts a new scene."""

    def __init__(
        self,
        task: str,
        seed: int = 0,
        image_size: int = 128,
        variation: str | None = None,
        split: str = "train",
        safety_box: SafetyBox | None = None,
        **env_kwargs,
    ) -> None:
        self.env = make_env(task, variation=variation, image_size=image_size, split=split, **env_kwargs)
        self.task = task
        self.safety_box = safety_box if safety_box is not None else default_sim_safety_box()
        self.info: dict = {}
        self.reset(seed)

    def reset(self, seed: int | None = None) -> dict:
        _, self.info = self.env.reset(seed=seed)
        return self.info

    @property
    def instruction(self) -> str:
        """The current episode's language instruction."""
        return self.env.instruction

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """The rendered front image and the read-back state (gripper from the measured finger opening, exactly
        as the simulated state collection labels it, :func:`rosa.data.states.read_back_state`)."""
        return self.env.render(), read_back_state(self.env)

    def move_to(self, action: np.ndarray) -> MoveResult:
        check = self.safety_box.check(action)
        if not check.ok:
            return MoveResult(False, f"refused: {check.reason}", moved=False)
        obs, _, _, _, info = self.env.step(np.asarray(action, dtype=np.float32).reshape(7))
        invalid = info.get("invalid")
        return MoveResult(
            ok=invalid is None,
            reason="" if invalid is None else f"sim: {invalid}",
            state=np.asarray(obs["state"], dtype=np.float32),
            success=bool(info.get("success", False)),
            info={k: info[k] for k in ("pos_error", "rot_error", "steps") if k in info},
        )

    def home(self) -> MoveResult:
        return self.move_to(np.asarray(HOME_POSE, dtype=np.float32))

    def close(self) -> None:
        self.env.close()
