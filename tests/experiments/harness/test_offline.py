"""Offline keyframe indexing: augmentation frames are not keyframes."""

from __future__ import annotations

import numpy as np
import pytest

from rosa.core import STATE_INSTRUCTION, Sample
from rosa.data.episodes import sample_frames
from rosa.data.store import load_dataset, write_dataset
from rosa.experiments.harness.offline import keyframe_prior, keyframe_rows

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
    from rosa.experiments.harness.offline import dataset_predictions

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


# --------------------------------------------------------------------------- the one held-out keyframe error
def _ragged(tmp_path, name: str):
    """Two pick_place episodes of different lengths (3 and 1 keyframe samples), demo augmentation on, and a state
    sample: keyframe index 0 has two samples, indices 1-2 one each, so a mean over samples and a mean over keyframe
    indices differ."""
    img = np.zeros((8, 8, 3), np.uint8)
    samples = []
    for e, keyframes in enumerate(([0, 10, 25, 40], [0, 12])):
        for obs, tgt in sample_frames(keyframes, 4):
            target = np.array([tgt / 100, 0.01 * e, 0, 0, 0, 0, float(tgt > 20)], np.float32)
            samples.append(Sample(img, "pick", target, "action", task="pick_place", episode=e, step=obs))
    samples.append(Sample(img, STATE_INSTRUCTION, np.zeros(7, np.float32), "state"))
    return write_dataset(samples, tmp_path / name)


def test_the_keyframe_error_is_a_mean_over_keyframe_samples_only(tmp_path, monkeypatch):
    from rosa.experiments.harness import offline

    ds_dir = _ragged(tmp_path, "held")
    ds = load_dataset(ds_dir)
    rows, idx = keyframe_rows(ds)
    assert sorted(idx.tolist()) == [0, 0, 1, 2]  # augmentation frames and the state sample are not keyframes
    # Answers off by a known distance per keyframe index (x only), with the gripper wrong on the first sample.
    off = {0: 0.01, 1: 0.05, 2: 0.09}
    monkeypatch.setattr(offline, "checkpoint_id", lambda run: {"weights_sha256": "x", "torch_threads": 1})
    y = np.asarray(ds.select(rows)["target"], np.float64)
    pred = y.copy()
    pred[:, 0] += [off[k] for k in idx.tolist()]
    pred[0, 6] = 1 - pred[0, 6]
    monkeypatch.setattr(offline, "policy_predictions", lambda run, held, bs=32: (pred, y))
    got = offline.keyframe_error("run", ds_dir)
    errs = [off[k] for k in idx.tolist()]
    assert got["n"] == 4
    assert got["pos_err_m"] == pytest.approx(np.mean(errs))  # over samples: 0.01 counts twice ...
    assert got["pos_err_m"] != pytest.approx(np.mean(list(off.values())))  # ... not once per keyframe index
    assert got["median_m"] == pytest.approx(np.median(errs)) and got["within_2cm"] == 0.5
    assert got["gripper_acc"] == 0.75
    assert got["per_keyframe_m"] == {"pick_place": pytest.approx({"0": 0.01, "1": 0.05, "2": 0.09})}
    assert got["checkpoint"] == {"weights_sha256": "x", "torch_threads": 1}


def test_a_real_policy_gives_the_same_keyframe_error_every_time(tmp_path):
    import torch

    from rosa.data.store import bounds_of
    from rosa.experiments.harness.offline import checkpoint_id, keyframe_error, policy_predictions
    from rosa.model import build_model, get_preset, save_model

    held = _dataset(tmp_path, "held", 4)
    torch.manual_seed(0)
    model, proc = build_model(get_preset("xs"), bounds_of(held), [])
    run = save_model(model, proc, tmp_path / "run")
    first, again = keyframe_error(run, held), keyframe_error(run, held)
    assert first == again and first["n"] == 9
    assert first["checkpoint"] == checkpoint_id(run) and len(first["checkpoint"]["weights_sha256"]) == 16
    # Nor do batching, padding or thread count change a decoded action.
    ref, _ = policy_predictions(run, held)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        for bs in (1, 4):
            np.testing.assert_array_equal(policy_predictions(run, held, batch_size=bs)[0], ref)
    finally:
        torch.set_num_threads(threads)


def test_both_studies_read_one_record_of_a_run(tmp_path, monkeypatch):
    from rosa.experiments.harness import offline
    from rosa.experiments.harness.records import RunRecords
    from rosa.experiments.harness.study import Experiment, get_scale

    exp = Experiment("data-scale", get_scale("tiny"), tmp_path, progress=False)
    monkeypatch.setattr(exp.ws, "run_dir", lambda arm, pre=None: tmp_path / "runs" / "baseline-abc")
    monkeypatch.setattr(exp.ws, "train", lambda arm, pre=None: tmp_path / "runs" / "baseline-abc")
    calls: list[str] = []

    def measure(run, held):
        calls.append(str(run))
        return {"pos_err_m": 0.08, "n": 3}

    monkeypatch.setattr(offline, "keyframe_error", measure)
    held = tmp_path / "demos-held"
    assert exp.offline_error(None, held) == {"pos_err_m": 0.08, "n": 3}
    assert exp.offline_error(None, held) == {"pos_err_m": 0.08, "n": 3} and len(calls) == 1  # measured once
    records = RunRecords(tmp_path / "run-records-tiny.json")
    assert records.get("baseline-abc", "keyframes-demos-held") == {"pos_err_m": 0.08, "n": 3}
    # The data-scale study's earlier key holds the same measurement: read when it is all a run has, with its
    # mean_m as pos_err_m; a run with both keeps its keyframes- figure.
    records.put("old", "offline-demos-held", {"mean_m": 0.0812, "median_m": 0.04, "n": 3})
    assert offline.recorded_keyframe_error(records, "old", held) == {
        "pos_err_m": 0.0812,
        "median_m": 0.04,
        "n": 3,
    }
    records.put("both", "offline-demos-held", {"mean_m": 0.0812, "n": 3})
    records.put("both", "keyframes-demos-held", {"pos_err_m": 0.0825, "n": 3})
    assert offline.recorded_keyframe_error(records, "both", held)["pos_err_m"] == 0.0825
    assert offline.keyframe_error_m({"mean_m": 0.0812}) == offline.keyframe_error_m({"pos_err_m": 0.0812})


def test_the_two_mean_priors_are_different_baselines(tmp_path):
    from rosa.experiments.harness.offline import global_mean_prior_error, per_task_keyframe_prior_error

    train = _dataset(tmp_path, "train", 0)  # x target = keyframe step / 100 + 0.01 * episode
    held = _dataset(tmp_path, "held", 4)
    y = np.asarray(KEYFRAMES[1:]) / 100  # per keyframe index, offsets 0, 0.01, 0.02 over the episodes
    per_key = per_task_keyframe_prior_error(train, held)
    # The per-task-keyframe-mean prior predicts each index's own mean (offset 0.01): errors 0.01, 0, 0.01.
    assert per_key["mean_m"] == pytest.approx(0.02 / 3) and per_key["n"] == 9
    # The global-mean prior predicts one mean action for every keyframe of every task.
    glob = global_mean_prior_error(train, held)
    mean_x = y.mean() + 0.01
    expected = np.mean([abs(k + 0.01 * e - mean_x) for k in y for e in range(3)])
    assert glob["pos_err_m"] == pytest.approx(expected) and glob["n"] == 9
    assert glob["pos_err_m"] > per_key["mean_m"]
