"""Meta-World (``metaworld`` 3.x, Gymnasium) as a second benchmark: ML10's tasks behind our keyframe-move env.

Importing this package registers the ``rosa/Mw*-v0`` Gymnasium ids of the offered tasks (none without the optional
``metaworld`` package, which ``make setup`` installs with ``--no-deps``; see docs/install.md).

- :mod:`~rosa.sim.metaworld.tasks`: the task registry (ML10's tasks, instructions, the excluded ones, Gymnasium ids).
- :mod:`~rosa.sim.metaworld.env`: :class:`MetaWorldEnv`, the env contract over Meta-World (the 7-DoF action,
  keyframe moves, read-backs, the camera).
- :mod:`~rosa.sim.metaworld.expert`: :class:`DenseExpert`, Meta-World's scripted policy recorded for Algorithm 1.
- :mod:`~rosa.sim.metaworld.compat`: the fix Meta-World needs to run on our MuJoCo.
"""

from __future__ import annotations

from rosa.sim.metaworld.compat import fix_mocap_welds
from rosa.sim.metaworld.env import (
    ANGLE_TOLERANCE,
    CAMERA,
    WORKSPACE_MARGIN,
    MetaWorldEnv,
    MoveConfig,
    RobotReadback,
    flip,
)
from rosa.sim.metaworld.expert import DenseExpert
from rosa.sim.metaworld.tasks import (
    EXCLUDED,
    HELD_OUT_VARIANT,
    INSTRUCTIONS,
    PREFIX,
    VARIATION,
    MetaWorldTask,
    available,
    gym_ids,
    left_out,
    ml10_tasks,
    task_name,
    tasks,
)

__all__ = [
    "ANGLE_TOLERANCE",
    "CAMERA",
    "EXCLUDED",
    "HELD_OUT_VARIANT",
    "INSTRUCTIONS",
    "PREFIX",
    "VARIATION",
    "WORKSPACE_MARGIN",
    "DenseExpert",
    "MetaWorldEnv",
    "MetaWorldTask",
    "MoveConfig",
    "RobotReadback",
    "available",
    "fix_mocap_welds",
    "flip",
    "gym_ids",
    "left_out",
    "ml10_tasks",
    "task_name",
    "tasks",
]
