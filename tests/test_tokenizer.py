"""ActionTokenizer: the paper's quantisation, circular angles, gripper, clipping, errors."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.core import Bounds, wrap_angle
from rosa.tokenizer import ActionTokenizer

PI = np.pi


def _bounds(low, high) -> Bounds:
    return Bounds(tuple(float(v) for v in low), tuple(float(v) for v in high))


def _circular_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    err = np.abs(a - b)
    err[..., 3:6] = np.abs(wrap_angle(a[..., 3:6] - b[..., 3:6]))
    return err


def test_round_trip_within_one_bin_including_angles_near_the_seam() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    v = np.zeros((n, 7))
    v[:, 0:3] = rng.uniform([0.2, -0.4, 0.0], [0.8, 0.4, 0.6], size=(n, 3))
    v[:, 3] = wrap_angle(PI + rng.uniform(-0.3, 0.3, n))  # roll straddles +-pi
    v[:, 4] = rng.uniform(-1.0, 1.0, n)
    v[:, 5] = rng.uniform(-PI, PI, n)  # full circle
    v[:, 6] = rng.integers(0, 2, n)
    tok = ActionTokenizer.fit(v)
    bins = tok.encode(v)
    assert bins.dtype == np.int64 and bins.min() >= 0 and bins.max() <= 255
    back = tok.decode(bins)
    err = _circular_error(back.astype(np.float64), v)
    width = tok.bin_width
    assert np.all(err[:, :6] <= width[:6] + 1e-6), (err.max(axis=0), width)
    np.testing.assert_array_equal(back[:, 6], v[:, 6])
    assert tok.clip_counts == dict.fromkeys(tok.clip_counts, 0)
    # The roll arc was fitted across the seam: it is ~0.6 rad wide, not ~2pi.
    assert tok.bounds.high[3] - tok.bounds.low[3] < 0.7
    # Decoded bins encode back to themselves (no off-by-one at bin edges).
    np.testing.assert_array_equal(tok.encode(back), bins)


def test_paper_example_string() -> None:
    low = (0.0, -0.5, 0.0, -PI, -PI / 2, -PI, 0.0)
    high = (1.0, 0.5, 0.8, PI, PI / 2, PI, 1.0)
    tok = ActionTokenizer(_bounds(low, high))
    # x = 0.72 m -> 0.72 * 255 = 183.6 -> 183; y = 0.207 -> 0.707 * 255 = 180.3 -> 180; z = 0.115 -> 36.7 -> 36;
    # roll = -pi (the low end) -> 0; pitch = 0 -> 127.5 -> 127; yaw = -1.93 -> 49.2 -> 49; gripper open -> 255.
    action = np.array([0.72, 0.207, 0.115, -PI, 0.0, -1.93, 1.0])
    bins = tok.encode(action)
    assert tok.to_text(bins) == "183 180 36 0 127 49 255"
    np.testing.assert_array_equal(tok.from_text("183 180 36 0 127 49 255"), bins)
    # The inverse mapping of the paper, x = min + X / 255 * (max - min).
    assert tok.decode(bins)[0] == pytest.approx(183 / 255)


def test_equal_angles_across_the_seam_are_adjacent() -> None:
    # An arc from 2.0 to 7.0 rad covers the seam at pi; one bin is 5 / 255 = 0.0196 rad wide.
    tok = ActionTokenizer(_bounds((0, 0, 0, 2.0, -0.5, 2.0, 0), (1, 1, 1, 7.0, 0.5, 7.0, 1)))
    a = np.array([0.5, 0.5, 0.5, PI - 0.01, 0.0, -PI + 0.01, 1.0])  # 0.02 rad apart across the seam
    b = tok.encode(a)
    assert abs(int(b[3]) - int(b[5])) <= 1, b
    assert 0 < b[3] < 255 and 0 < b[5] < 255
    # The same angle written either side of the seam is the same bin.
    same = tok.encode(np.array([0.5, 0.5, 0.5, PI + 0.01, 0.0, -PI + 0.01, 1.0]))
    assert same[3] == same[5]
    assert tok.clip_counts["roll"] == 0 and tok.clip_counts["yaw"] == 0
    # Without circular handling the two would be ~2pi apart: check fitted bounds do the same.
    fitted = ActionTokenizer.fit(
        np.array([[0, 0, 0, PI - 0.01, 0, 0, 0], [1, 1, 1, -PI + 0.01, 0.1, 0.1, 1]])
    )
    rb = fitted.encode(np.array([[0.5, 0.5, 0.5, PI - 0.01, 0, 0, 1], [0.5, 0.5, 0.5, -PI + 0.01, 0, 0, 1]]))
    assert {int(rb[0, 3]), int(rb[1, 3])} == {0, 255}  # the two ends of a 0.02-rad arc, not of a 2pi one
    assert fitted.bounds.high[3] - fitted.bounds.low[3] < 0.03


def test_gripper_maps_to_the_two_end_bins() -> None:
    tok = ActionTokenizer(_bounds((0,) * 6 + (0,), (1,) * 6 + (1,)))
    v = np.tile([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.0], (4, 1))
    v[:, 6] = [0.0, 0.49, 0.5, 1.0]
    b = tok.encode(v)
    np.testing.assert_array_equal(b[:, 6], [0, 0, 255, 255])
    np.testing.assert_array_equal(tok.decode(b)[:, 6], [0.0, 0.0, 1.0, 1.0])


def test_out_of_range_values_are_clipped_and_counted() -> None:
    tok = ActionTokenizer(_bounds((0, 0, 0, -1, -1, -1, 0), (1, 1, 1, 1, 1, 1, 1)))
    v = np.array(
        [
            [1.5, 0.5, -0.2, 0.0, 0.0, 0.0, 1.0],  # x over, z under
            [0.5, 0.5, 0.5, 2.0, 0.0, 0.0, 0.0],  # roll in the uncovered gap, nearer the high end
            [0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0],  # inside
        ]
    )
    b, stats = tok.encode(v, return_stats=True)
    assert stats.as_dict() == {"x": 1, "y": 0, "z": 1, "roll": 1, "pitch": 0, "yaw": 0, "gripper": 0}
    assert stats.total_clipped == 3
    assert b[0, 0] == 255 and b[0, 2] == 0 and b[1, 3] == 255
    tok.encode(v[0])
    assert tok.clip_counts["x"] == 2 and tok.n_encoded == 4
    tok.reset_stats()
    assert tok.clip_counts["x"] == 0


def test_non_finite_values_name_sample_and_dimension() -> None:
    tok = ActionTokenizer(_bounds((0,) * 7, (1,) * 7))
    v = np.full((3, 7), 0.5)
    v[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"sample 2, dimension 'pitch'"):
        tok.encode(v)
    v[2, 4] = 0.5
    v[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"sample 1, dimension 'x'"):
        tok.encode(v)


def test_bad_inputs() -> None:
    tok = ActionTokenizer(_bounds((0,) * 7, (1,) * 7))
    with pytest.raises(ValueError, match="shape"):
        tok.encode(np.zeros(6))
    with pytest.raises(ValueError, match="7 integers"):
        tok.from_text("1 2 3")
    with pytest.raises(ValueError, match="integers"):
        tok.from_text("1 2 3 4 5 6 x")
    with pytest.raises(ValueError, match=r"\[0, 255\]"):
        tok.from_text("1 2 3 4 5 6 256")
    with pytest.raises(ValueError, match=r"\[0, 255\]"):
        tok.decode(np.array([0, 0, 0, 0, 0, 0, -1]))
    with pytest.raises(ValueError, match="bins"):
        ActionTokenizer(_bounds((0,) * 7, (1,) * 7), bins=1)


def test_quantile_fit_and_serialisation(tmp_path) -> None:
    rng = np.random.default_rng(1)
    v = rng.uniform(0, 1, size=(1000, 7))
    v[0, 0] = 50.0  # an outlier that q99 ignores
    tok = ActionTokenizer.fit(v, bins=128, quantiles=(0.01, 0.99))
    assert tok.bounds.high[0] < 1.0
    _, stats = tok.encode(v, return_stats=True)
    assert stats.clipped[0] >= 10  # ~1% each side
    tok.save(tmp_path / "tok.json")
    again = ActionTokenizer.load(tmp_path / "tok.json")
    assert again.bins == 128 and again.bounds.low == tok.bounds.low
    np.testing.assert_array_equal(again.encode(v[:5]), tok.encode(v[:5]))
    assert len(tok.vocabulary) == 128 and tok.to_text(tok.encode(v[:2]))[1].count(" ") == 6


def test_zero_width_dimensions_are_one_value_whatever_the_float_noise() -> None:
    # Meta-World's hand cannot turn: roll, pitch and yaw are the constant 0, and z here too (low == high).
    tok = ActionTokenizer(_bounds([0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0]))
    noisy = np.array(
        [[0.5, 0.5, 0.2 + 1e-9, 1e-9, -1e-9, 2e-9, 1.0], [0.5, 0.5, 0.2 - 1e-9, -1e-9, 1e-9, -2e-9, 0.0]]
    )
    bins, stats = tok.encode(noisy, return_stats=True)
    np.testing.assert_array_equal(bins[:, 2:6], 0)
    assert stats.total_clipped == 0
    back = tok.decode(bins)
    np.testing.assert_allclose(back[:, 2:6], [[0.2, 0, 0, 0]] * 2, atol=1e-7)
    assert np.all(np.isfinite(back)) and np.all(tok.bin_width[2:6] == 0)
    # A real excursion from the constant is clipped to it and counted.
    far, stats = tok.encode(np.array([0.5, 0.5, 0.3, 0.2, 0.0, 0.0, 1.0]), return_stats=True)
    assert far[2] == 0 and far[3] == 0 and stats.as_dict()["z"] == 1 and stats.as_dict()["roll"] == 1
