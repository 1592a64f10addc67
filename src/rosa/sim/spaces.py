"""What every benchmark env shares, whoever wrote its tasks: the splits, a task's Gymnasium id, the observation
and action spaces and the keyframe action's check (the tabletop env and the Meta-World wrapper both import them)."""

from __future__ import annotations

import string

import gymnasium as gym
import numpy as np

from rosa.core import POSE_DIM

SPLITS = ("train", "unseen")


def _camel(name: str) -> str:
    return "".join(p.capitalize() for p in name.split("_"))


def gym_id(task: str) -> str:
    return f"rosa/{_camel(task)}-v0"


def observation_space(size: int) -> gym.spaces.Dict:
    """What every benchmark env observes: the camera image, the instruction and the 7-DoF state."""
    return gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (size, size, 3), np.uint8),
            "instruction": gym.spaces.Text(max_length=512, charset=string.printable),
            "state": gym.spaces.Box(-np.inf, np.inf, (POSE_DIM,), np.float32),
        }
    )


def action_space() -> gym.spaces.Box:
    """Absolute targets: metres in the base frame, radians, gripper 0 (closed) .. 1 (open)."""
    hi = np.array([1.0, 1.0, 1.0, np.pi, np.pi, np.pi, 1.0], np.float32)
    lo = np.array([-1.0, -1.0, -1.0, -np.pi, -np.pi, -np.pi, 0.0], np.float32)
    return gym.spaces.Box(lo, hi, dtype=np.float32)


def check_action(action) -> np.ndarray:
    """A keyframe action as float64 ``(7,)``, or a ValueError naming the expected layout."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (POSE_DIM,):
        raise ValueError(
            f"action: expected 7 values [x, y, z, roll, pitch, yaw, gripper], got shape {np.shape(action)}"
        )
    return a
