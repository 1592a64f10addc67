"""The VQA pretraining stage: deterministic scene questions without robot state, a checkpoint that fine-tunes."""

from __future__ import annotations

import json

import datasets
import numpy as np
import pytest

from rosa.model.pretrain import PretrainConfig, generate_vqa, pretrain, scene_questions


def test_scene_questions_are_deterministic_and_hold_no_robot_state():
    a = scene_questions("pick_place", 7, 96)
    b = scene_questions("pick_place", 7, 96)
    assert [(q["question"], q["answer"]) for q in a] == [(q["question"], q["answer"]) for q in b]
    assert np.array_equal(a[0]["image"], b[0]["image"])
    kinds = {q["kind"] for q in a}
    assert {"objects", "colour", "where", "side"} <= kinds
    assert set(a[0]) == {"image", "question", "answer", "kind", "task", "scene"}  # no target, no state
    for q in a:
        assert "state" not in q["question"] and "gripper" not in q["question"]
        if q["kind"] == "where":
            bins = [int(t) for t in q["answer"].replace("<act_", " ").replace(">", " ").split()]
            assert len(bins) == 2 and all(0 <= v < 256 for v in bins)
    c = scene_questions("pick_place", 8, 96)
    assert [q["answer"] for q in c] != [q["answer"] for q in a]


def test_pretrain_then_fine_tune_from_it(tmp_path):
    from rosa.data.store import bounds_of, write_dataset
    from rosa.train import TrainConfig, train
    from tests.test_train import _samples  # the shared synthetic-data helper

    out = tmp_path / "pre"
    cfg = PretrainConfig(out=str(out), scenes=4, max_steps=3, batch_size=8, val_fraction=0.25, progress=False)
    ckpt = pretrain(cfg)
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "rosa_processor.json").is_file()
    meta = json.loads((out / "data" / "meta.json").read_text())
    assert meta["format"] == "rosa-vqa" and meta["counts"]["scenes"] == 4
    ds = datasets.load_from_disk(str(out / "data" / "data"))
    assert "target" not in ds.column_names and len(ds) == meta["counts"]["num_samples"]
    # Regenerating with the same plan reuses the data; a different plan is refused.
    assert generate_vqa(out / "data", cfg.data_plan(96), progress=False) == out / "data"
    with pytest.raises(ValueError, match="another config"):
        generate_vqa(out / "data", {**cfg.data_plan(96), "seed": 1}, progress=False)
    val = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if '"event": "val"' in x]
    assert "vqa/token_acc" in val[-1]

    write_dataset(_samples(16, "action", 0), tmp_path / "actions")
    run = train(
        TrainConfig(
            data=(str(tmp_path / "actions"),),
            out=str(tmp_path / "ft"),
            init=str(out),
            max_steps=2,
            batch_size=4,
            val_fraction=0.25,
            progress=False,
        )
    )
    tc = json.loads((run / "train_config.json").read_text())
    assert tc["resolved"]["model"]["init"] == str(ckpt)
    from rosa.policy import load_policy

    pol = load_policy(run)
    assert pol.processor.bounds.low == bounds_of(tmp_path / "actions").low  # the run's bounds, not pretrain's
    assert pol.predict(_samples(1, "action", 3)[0].image, "pick up the red cube").shape == (7,)
