"""Algorithm 1 (and the PerAct variant) and the keyframe post-processing, on hand-made trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.data.episodes import sample_frames
from rosa.data.keyframes import (
    extract_keyframes,
    extract_keyframes_peract,
    fold_gripper_keyframes,
    settle_gripper_keyframes,
)


def _segments(*parts: tuple[str, int]) -> np.ndarray:
    """Build a 1-D x trajectory: ("move", k) advances 1 cm per frame for k frames, ("stay", k) holds k frames."""
    xs = [0.0]
    for kind, k in parts:
        for _ in range(k):
            xs.append(xs[-1] + (0.01 if kind == "move" else 0.0))
    p = np.zeros((len(xs), 3))
    p[:, 0] = xs
    return p


def test_each_stop_gives_one_keyframe_and_ends_are_included() -> None:
    # frames: 0..10 move, 11..30 stay (20 frames), 31..40 move, 41..45 stay, 46..50 move
    p = _segments(("move", 10), ("stay", 20), ("move", 10), ("stay", 5), ("move", 5))
    g = np.ones(len(p))
    keys = extract_keyframes(p, g, eps=2e-3)
    # Frame 11 is the first with both neighbouring steps zero (p10 == p11 == p12); frame 41 likewise.
    assert keys == [0, 11, 41, len(p) - 1]


def test_gripper_change_marks_both_sides() -> None:
    p = _segments(("move", 30))
    g = np.ones(len(p))
    g[15:] = 0  # closes between frame 14 and 15
    keys = extract_keyframes(p, g)
    assert keys == [0, 14, 15, 30]


def test_pick_and_place_like_trajectory() -> None:
    # approach, stop, close gripper while still, lift, stop, open
    p = _segments(("move", 8), ("stay", 6), ("move", 8), ("stay", 6))
    g = np.ones(len(p))
    g[11:] = 0  # close during the first stop (frames 8..14 static)
    g[26:] = 1  # open during the second stop
    keys = extract_keyframes(p, g)
    assert keys == [0, 9, 10, 11, 23, 25, 26, 28]


def test_sub_threshold_drift_and_short_blips_stay_one_stop() -> None:
    # A 0.5 mm nudge during a stop is below eps: still a single stop.
    p = _segments(("move", 5), ("stay", 10))
    p = np.concatenate([p, np.repeat(p[-1:] + [[0.0005, 0, 0]], 11, axis=0)])
    assert extract_keyframes(p, np.ones(len(p))) == [0, 6, len(p) - 1]
    # Moving for 3 frames (10, 11, 12) between two stops is within the 4-frame buffer: one stop.
    q = _segments(("move", 5), ("stay", 5), ("move", 2), ("stay", 5))
    assert extract_keyframes(q, np.ones(len(q))) == [0, 6, len(q) - 1]
    # A longer move separates two stops, each with its own keyframe.
    r = _segments(("move", 5), ("stay", 5), ("move", 6), ("stay", 5))
    assert extract_keyframes(r, np.ones(len(r))) == [0, 6, 17, len(r) - 1]


def test_eps_decides_what_counts_as_static() -> None:
    p = np.zeros((20, 3))
    p[:, 0] = np.arange(20) * 0.004  # 4 mm per frame, 8 mm over two steps
    g = np.ones(20)
    assert extract_keyframes(p, g, eps=2e-3) == [0, 19]
    assert extract_keyframes(p, g, eps=1e-2) == [0, 1, 19]  # all static: one keyframe for the whole stretch


def test_degenerate_and_bad_inputs() -> None:
    assert extract_keyframes(np.zeros((1, 3)), np.ones(1)) == [0]
    assert extract_keyframes(np.zeros((2, 3)), np.ones(2)) == [0, 1]
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        extract_keyframes(np.zeros((5, 2)), np.ones(5))
    with pytest.raises(ValueError, match="grippers"):
        extract_keyframes(np.zeros((5, 3)), np.ones(4))
    with pytest.raises(ValueError, match="NaN"):
        extract_keyframes(np.full((5, 3), np.nan), np.ones(5))
    with pytest.raises(ValueError, match="eps"):
        extract_keyframes(np.zeros((5, 3)), np.ones(5), eps=0)


def test_peract_variant_on_joint_velocities() -> None:
    t = 40
    qd = np.full((t, 7), 0.5)
    qd[10:16] = 0.0  # a stop at 10..15
    qd[30:33] = 0.01  # a stop at 30..32
    g = np.ones(t)
    g[20:] = 0  # close at 20
    keys = extract_keyframes_peract(qd, g)
    # stop at 10 (then 4 frames of cooldown: 11..14 suppressed, 15 stopped again), gripper change at 20,
    # stop at 30, end at 39.
    assert keys == [0, 10, 15, 20, 30, 39]


def test_settle_gripper_keyframes_moves_to_the_end_of_the_dwell() -> None:
    # A stop at frame 3, the gripper closes at frame 4 (command flips), the arm holds still to frame 7, then lifts.
    z = [0.3, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1001, 0.1002, 0.12, 0.15, 0.2, 0.2]
    g = [1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0]
    poses = np.zeros((len(z), 7))
    poses[:, 2], poses[:, 6] = z, g
    assert settle_gripper_keyframes(poses, [0, 3, 4, 10, 11]) == [0, 3, 7, 10, 11]
    # The dwell never reaches the next keyframe, and keyframes not after a change stay.
    assert settle_gripper_keyframes(poses, [0, 3, 4, 6, 11]) == [0, 3, 5, 6, 11]
    assert settle_gripper_keyframes(poses, [0, 2, 10, 11]) == [0, 2, 10, 11]


def test_fold_gripper_keyframes_makes_the_move_and_the_grip_one_action() -> None:
    # Home (0), above the item (3), down at it (6), closed there (8), lifted (11), carried (14), released (16).
    xyz = (
        [(0, 0, 0.5)] * 2
        + [(0.3, 0, 0.3)] * 3
        + [(0.3, 0, 0.1)] * 4
        + [(0.3, 0, 0.25)] * 3
        + [(0.5, 0.2, 0.25)] * 5
    )
    g = [1] * 7 + [0] * 9 + [1]
    poses = np.zeros((len(xyz), 7))
    poses[:, :3], poses[:, 6] = xyz, g
    poses[8, 2] += 0.002  # the fingers' grip shifts the arm a little, within the duplicate tolerance
    keys = [0, 3, 6, 8, 11, 14, 16]
    assert fold_gripper_keyframes(poses, keys) == [0, 3, 8, 11, 16]
    # The targets: from above the item, "down and closed"; from there, the lift; from the carry pose, the release.
    targets = [poses[b, [2, 6]] for _, b in sample_frames(fold_gripper_keyframes(poses, keys))]
    np.testing.assert_allclose(targets, [(0.3, 1), (0.102, 0), (0.25, 0), (0.25, 1)])
    # The first keyframe (the reset image) is never replaced, and a gripper change with a move is not folded.
    poses0 = poses.copy()
    poses0[1, 6] = 0
    assert fold_gripper_keyframes(poses0, [0, 1, 6]) == [0, 1, 6]
    moved = poses.copy()
    moved[8, 2] = 0.12
    assert fold_gripper_keyframes(moved, keys) == [0, 3, 6, 8, 11, 16]
