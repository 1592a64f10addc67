"""Offline keyframe indexing: augmentation frames are not keyframes."""

from __future__ import annotations

import numpy as np

from rosa.core import STATE_INSTRUCTION, Sample
from rosa.data.episodes import sample_frames
from rosa.data.store import load_dataset, write_dataset
from rosa.experiments.offline import keyframe_prior, keyframe_rows

KEYFRAMES = [0, 10, 25, 40]  # control steps of one episode's keyframes


def _episode(episode: int, augment_every: int, offset: float) -> list[Sample]:
    """One pick_place-like episode as the collector writes it: a sample per (observation frame, target keyframe)."""
    img = np.zeros((8, 8, 3), np.uint8)
    out = []
    for obs, tgt in sample_frames(KEYFRAMES, augment_every):
        target = np.array([tgt / 100 + offset, 0, 0, 0, 0, 0, 1], np.float32)
        out.append(Sample(img, "pick", target, "action", task="pick_place", episode=episode, step=obs))
    return out


def _dataset(tmp_path, name: str, augment_every: int):
    samples = [s for e in range(3) for s in _episode(e, augment_every, 0.01 * e)]
    # a state sample in the middle must not count either
    samples.insert(
        2, Sample(np.zeros((8, 8, 3), np.uint8), STATE_INSTRUCTION, np.zeros(7, np.float32), "state")
    )
    return write_dataset(samples[::-1], tmp_path / name)  # rows out of step order: the index must sort them


def test_keyframe_rows_skip_augmentation_frames_and_states(tmp_path):
    plain = load_dataset(_dataset(tmp_path, "plain", 0))
    aug = load_dataset(_dataset(tmp_path, "aug", 4))
    assert len(aug) > len(plain)  # augmentation did add frames
    for ds in (plain, aug):
        rows, idx = keyframe_rows(ds)
        assert len(rows) == 9 and sorted(idx.tolist()) == [0, 0, 0, 1, 1, 1, 2, 2, 2]
        steps = np.asarray(ds["step"])[rows]
        assert set(steps.tolist()) == set(
            KEYFRAMES[:-1]
        )  # the observation of each keyframe sample is a keyframe
        assert np.array_equal(steps, np.asarray(KEYFRAMES)[idx])
        assert all(ds["kind"][i] == "action" for i in rows)


def test_the_prior_on_augmented_data_is_the_prior_on_its_keyframes(tmp_path):
    plain, aug = _dataset(tmp_path, "plain", 0), _dataset(tmp_path, "aug", 4)
    _, k_plain, y_plain, p_plain = keyframe_prior(plain, plain)
    _, k_aug, y_aug, p_aug = keyframe_prior(aug, aug)
    order_p, order_a = np.lexsort((y_plain[:, 0], k_plain)), np.lexsort((y_aug[:, 0], k_aug))
    np.testing.assert_allclose(p_aug[order_a], p_plain[order_p])
    np.testing.assert_allclose(y_aug[order_a], y_plain[order_p])


def test_predictions_ask_each_row_its_instruction_or_the_one_given(tmp_path, monkeypatch):
    import rosa.policy
    from rosa.experiments.offline import dataset_predictions

    asked: list[str] = []

    class Echo:  # answers zeros: only what it was asked matters here
        def predict(self, images, instructions):
            asked.extend(instructions)
            return np.zeros((len(images), 7), np.float32)

    monkeypatch.setattr(rosa.policy, "load_policy", lambda run: Echo())
    ds = load_dataset(_dataset(tmp_path, "d", 0))
    pred, y = dataset_predictions("run", ds, batch_size=4)
    assert pred.shape == y.shape == (len(ds), 7) and asked == list(ds["instruction"])
    asked.clear()
    dataset_predictions("run", ds, STATE_INSTRUCTION, batch_size=5)
    assert asked == [STATE_INSTRUCTION] * len(ds)
