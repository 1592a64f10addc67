"""Keyframe extraction: which frames of a dense expert trajectory become action targets (paper App. A.3),
and the post-processing that cleans them up before samples are cut.

:func:`extract_keyframes` is the paper's Algorithm 1::

    K <- {0, n}
    for i = 1 .. n-1:
        dp = ||p_i - p_{i-1}|| + ||p_{i+1} - p_i||
        if dp < eps and no static frame in recent_buffer:  K <- K + {i}; append i to recent_buffer (size <= 4)
        if g_i != g_{i-1} or g_i != g_{i+1}:               K <- K + {i}

Our reading of "no static frame in recent_buffer"
    The pseudo-code leaves the buffer's contents open. If it only ever held the static keyframes, the test
    "no static frame in it" would be false forever after the first stop (nothing leaves a buffer that is only
    appended to), and PerAct's countdown reading (no stop within 4 frames of the last one) puts a keyframe
    every 5th frame of a long pause. Neither gives what the algorithm is for -- one keyframe per stop -- so
    ``recent_buffer`` here is the window of the last ``buffer_size`` (= 4) *visited* frames, each flagged
    static (``dp < eps``) or not, and frame ``i`` becomes a static keyframe only when none of frames
    ``i-4 .. i-1`` was static. Hence:

    * a static stretch of any length gives exactly one keyframe, at its first frame (when the arm has just
      arrived);
    * two stops separated by fewer than 4 moving frames count as one stop (a debounce against velocity
      jitter around ``eps``);
    * a stop at the very start (frames 1.. static) still yields frame 1 -- frame 0 is a keyframe anyway.

    The gripper rule is taken literally: both frames either side of a gripper change are keyframes. Gripper
    values are binarised at 0.5 first, so a continuous finger opening works too.

``eps`` (metres, summed over two control steps): our sim's controller runs at 50 Hz (``MoveConfig.control_dt``
= 20 ms) and moves the TCP up to ~1 cm per control step along a keyframe path, then the servos settle with
steps decaying 1.0, 0.8, 0.6, 0.5 ... mm. :data:`DEFAULT_EPS` = 1 mm over two steps (below 2.5 cm/s) fires in
that tail about 1-2 mm before the arm comes to rest; 2 mm would fire ~3 mm early.
Note that Algorithm 1 looks at position only: a pure rotation in place reads as static.

:func:`extract_keyframes_peract` is the PerAct heuristic on joint velocities that Algorithm 1 paraphrases
(``keypoint_discovery`` in PerAct's ``demo_loading_utils.py``), for comparison.

Post-processing (each step on by default in ``rosa collect demos`` and the LeRobot import, each with its own
switch) turns Algorithm 1's keyframes into the ones samples are cut at:

``merge_duplicates`` (default on): at a gripper change Algorithm 1 marks the arrival frame and both frames
around the change, all at (nearly) the same pose; a transition between two keyframes with the same pose
(5 mm, 3 degrees) and gripper would teach "stay where you are". Each such run is merged into its last, most
settled member, so every sample's target differs from the pose in its image (in position, orientation or
gripper). Algorithm 1 itself (:func:`extract_keyframes`) is untouched.

``settle_gripper`` (default on): the keyframe Algorithm 1 puts right after a gripper change is one control step
after the command, when the fingers have not moved yet, so its image is the same as the one before the change
and that one image is paired with two targets ("close" and "lift"). It is moved to the end of the gripper's
dwell, the last frame before the arm moves on, where the image shows the fingers as they are after the change:
what a policy sees in closed loop once its gripper action has executed. (Offline it did not help the frozen
bundled tower, which does not see the fingers: pick_place, 100 demos, ``benchmarks/diagnostics/learn.py`` seed 0, the
lift keyframe's held-out median error was 16.2 cm before and 16.1 cm after; all keyframes 7.98 and 7.67 cm.)

``fold_gripper`` (default on): a keyframe that only changes the gripper (same position and orientation as
the keyframe before it) replaces that keyframe, so the move and the gripper command become one action ("go down
to the item, then close"), which the env executes in that order (move, then gripper). It removes the one pair of
observations that differ only in the fingers (arm at the grasp pose, open vs closed), which a 96 px front camera
barely shows: with it each arm pose in a demo belongs to one phase (measured by ``rosa demo``:
docs/research/2026-12-17-fold-gripper-and-augmentation.md).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from rosa.core import GRIPPER_DIM, euler_to_mat, rotation_angle_between

DEFAULT_EPS = 1e-3
"""Metres: ``||p_i - p_{i-1}|| + ||p_{i+1} - p_i||`` below this marks frame i static (50 Hz control)."""
DEFAULT_BUFFER_SIZE = 4
PERACT_DELTA = 0.1
"""rad/s: PerAct's ``stopping_delta`` (all joint velocities within it means stopped)."""
# Algorithm 1 fires in the servo's settling tail, ~1.5-2 mm before rest, so the "same" pose seen at the arrival
# and at the following gripper change differs by up to ~2 mm; expert keyframe moves are centimetres.
DUPLICATE_POS_TOL = 5e-3  # m
DUPLICATE_ROT_TOL = np.deg2rad(3.0)
# While the fingers move the arm holds still to ~0.3 mm; the next path's first waypoints move >= ~0.7 mm.
GRIPPER_DWELL_TOL = 5e-4  # m


def _check_trajectory(positions: np.ndarray, grippers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions, dtype=np.float64)
    g = np.asarray(grippers, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"extract_keyframes: positions must have shape (T, 3), got {p.shape}")
    if g.shape != (len(p),):
        raise ValueError(
            f"extract_keyframes: grippers must have shape ({len(p)},) like positions, got {g.shape}"
        )
    if len(p) == 0:
        raise ValueError("extract_keyframes: empty trajectory")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(g))):
        raise ValueError("extract_keyframes: trajectory contains NaN or inf")
    return p, (g >= 0.5).astype(np.int8)


def extract_keyframes(
    positions: np.ndarray,
    grippers: np.ndarray,
    eps: float = DEFAULT_EPS,
    buffer_size: int = DEFAULT_BUFFER_SIZE,
) -> list[int]:
    """Sorted keyframe indices of a trajectory of ``T`` frames (positions ``(T, 3)``, grippers ``(T,)``).

    Always contains ``0`` and ``T - 1``. See the module docstring for the algorithm and our reading of it.
    """
    if eps <= 0:
        raise ValueError(f"extract_keyframes: eps must be > 0, got {eps}")
    if buffer_size < 1:
        raise ValueError(f"extract_keyframes: buffer_size must be >= 1, got {buffer_size}")
    p, g = _check_trajectory(positions, grippers)
    n = len(p) - 1
    keys = {0, n}
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)  # step[i] = ||p_{i+1} - p_i||
    recent: deque[bool] = deque(maxlen=buffer_size)  # static flags of the last visited frames
    for i in range(1, n):
        static = step[i - 1] + step[i] < eps
        if static and not any(recent):
            keys.add(i)
        recent.append(bool(static))
        if g[i] != g[i - 1] or g[i] != g[i + 1]:
            keys.add(i)
    return sorted(keys)


def extract_keyframes_peract(
    joint_velocities: np.ndarray,
    grippers: np.ndarray,
    delta: float = PERACT_DELTA,
) -> list[int]:
    """PerAct's keypoint heuristic: a stop (all joint velocities within ``delta``) or a gripper change.

    Faithful to PerAct except that (a) frame 0 is included, like :func:`extract_keyframes`, so both return
    "the start plus the targets"; (b) neighbours before frame 0 are clamped to frame 0 (PerAct's negative
    indices wrap around to the end of the episode).
    """
    qd = np.asarray(joint_velocities, dtype=np.float64)
    if qd.ndim != 2:
        raise ValueError(f"extract_keyframes_peract: joint_velocities must have shape (T, J), got {qd.shape}")
    _, g = _check_trajectory(np.zeros((len(qd), 3)), grippers)
    if not np.all(np.isfinite(qd)):
        raise ValueError("extract_keyframes_peract: joint velocities contain NaN or inf")
    t = len(qd)
    keys: list[int] = []
    stopped_buffer = 0
    prev_g = g[0]
    for i in range(t):
        im1, im2 = max(i - 1, 0), max(i - 2, 0)
        gripper_no_change = i < t - 2 and g[i] == g[i + 1] and g[i] == g[im1] and g[im2] == g[im1]
        small = bool(np.allclose(qd[i], 0.0, atol=delta))
        stopped = stopped_buffer <= 0 and small and i != t - 2 and gripper_no_change
        stopped_buffer = 4 if stopped else stopped_buffer - 1
        if i != 0 and (g[i] != prev_g or i == t - 1 or stopped):
            keys.append(i)
        prev_g = g[i]
    if len(keys) > 1 and keys[-1] - 1 == keys[-2]:
        keys.pop(-2)
    return sorted({0, *keys})


# --------------------------------------------------------------------------- post-processing
def _same_place(a: np.ndarray, b: np.ndarray) -> bool:
    """Same position and orientation, within the duplicate tolerances (the gripper aside)."""
    return (
        float(np.linalg.norm(a[:3] - b[:3])) < DUPLICATE_POS_TOL
        and rotation_angle_between(euler_to_mat(a[3:6]), euler_to_mat(b[3:6])) < DUPLICATE_ROT_TOL
    )


def _same_pose(a: np.ndarray, b: np.ndarray) -> bool:
    return _same_place(a, b) and (a[GRIPPER_DIM] >= 0.5) == (b[GRIPPER_DIM] >= 0.5)


def merge_duplicate_keyframes(poses: np.ndarray, keyframes: list[int]) -> list[int]:
    """Collapse each run of keyframes with equal pose and gripper into its last (most settled) member.

    A run that starts at frame 0 keeps frame 0 instead: the reset image is what a policy sees first.
    """
    out = [keyframes[0]]
    for k in keyframes[1:]:
        if _same_pose(poses[out[-1]], poses[k]):
            if out[-1] != keyframes[0]:
                out[-1] = k
        else:
            out.append(k)
    return out


def settle_gripper_keyframes(
    poses: np.ndarray, keyframes: list[int], tol: float = GRIPPER_DWELL_TOL
) -> list[int]:
    """Move each keyframe that directly follows a gripper change to the end of the dwell that follows it.

    The dwell is the run of frames after the change that stay within ``tol`` metres of the change frame's
    position with the same gripper command; it never reaches the next keyframe. First and last keyframes stay.
    """
    p = np.asarray(poses, dtype=np.float64)
    g = p[:, GRIPPER_DIM] >= 0.5
    out = list(keyframes)
    for j in range(1, len(out) - 1):
        k = out[j]
        if g[k] == g[k - 1]:
            continue
        f = k
        while f + 1 < out[j + 1] and g[f + 1] == g[k] and np.linalg.norm(p[f + 1, :3] - p[k, :3]) < tol:
            f += 1
        out[j] = f
    return out


def fold_gripper_keyframes(poses: np.ndarray, keyframes: list[int]) -> list[int]:
    """Fold each gripper-only keyframe into the keyframe before it (see the module docstring).

    Keyframe ``k`` replaces ``k_prev`` when both have the same position and orientation (the duplicate
    tolerances) and different gripper commands. The first keyframe (the reset image) is never replaced.
    """
    p = np.asarray(poses, dtype=np.float64)
    out = [keyframes[0]]
    for k in keyframes[1:]:
        prev = p[out[-1]]
        if (
            len(out) > 1
            and _same_place(prev, p[k])
            and (prev[GRIPPER_DIM] >= 0.5) != (p[k, GRIPPER_DIM] >= 0.5)
        ):
            out[-1] = k
        else:
            out.append(k)
    return out
