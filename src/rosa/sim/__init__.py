"""rosa.sim: the MuJoCo tabletop benchmark with a Franka Panda.

``make_env(task, ...)`` builds an env, ``list_tasks()`` lists benchmark tasks and their variations
(``list_tasks("scene")`` the irrelevant scenes for robot-state collection). Importing this package
only sets ``MUJOCO_GL`` (when unset) so that MuJoCo, imported later, renders headless.
"""

from __future__ import annotations

from rosa.sim.render import configure_gl

configure_gl()

from rosa.sim.envs import RosaEnv, gym_id, list_tasks, list_variants, make_env  # noqa: E402

__all__ = ["RosaEnv", "gym_id", "list_tasks", "list_variants", "make_env"]
