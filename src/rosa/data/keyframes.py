"""Keyframe extraction: which frames of a dense expert trajectory become action targets (paper App. A.3).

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
"""

from __future__ import annotations

from collections import deque

import numpy as np

DEFAULT_EPS = 1e-3
"""Metres: ``||p_i - p_{i-1}|| + ||p_{i+1} - p_i||`` below this marks frame i static (50 Hz control)."""
DEFAULT_BUFFER_SIZE = 4
PERACT_DELTA = 0.1
"""rad/s: PerAct's ``stopping_delta`` (all joint velocities within it means stopped)."""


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
