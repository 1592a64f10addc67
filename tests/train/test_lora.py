"""LoRA runs: checkpoints hold the merged weights and peft adapter files, the policy loads either form, and a
killed LoRA run resumes to the same weights as an uninterrupted one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rosa.data.store import write_dataset
from rosa.model.checkpoint import ADAPTER_BASE_FILE, ADAPTER_DIR
from rosa.policy import VLAPolicy, load_policy
from rosa.train import FINAL_DIR, RESUME_DIR, TrainConfig, train
from rosa.train.adapters import LORA_BASE_DIR
from rosa.train.resume import CRASH_ENV
from tests.model.helpers import save_tiny_llava
from tests.train.test_loop import _cli, _samples


@pytest.fixture(scope="module")
def actions(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lora_data")
    write_dataset(_samples(32, "action", 0), root / "actions")
    return root / "actions"


def _cfg(actions: Path, out: Path, **kw) -> TrainConfig:
    base = dict(data=(str(actions),), out=str(out), max_steps=3, batch_size=4, val_fraction=0.125)
    return TrainConfig(**{**base, "lora": True, "progress": False, "log_every_steps": 1, **kw})


def _same_predictions(a: VLAPolicy, b: VLAPolicy) -> None:
    images = [s.image for s in _samples(3, "action", 7)]
    texts = ["pick up the red cube"] * 3
    _, pa = a.answer_distribution(images, texts)
    _, pb = b.answer_distribution(images, texts)
    np.testing.assert_allclose(pa, pb, atol=1e-4)


def test_a_lora_checkpoint_holds_adapter_files_and_loads_in_either_form(actions, tmp_path):
    run = train(_cfg(actions, tmp_path / "run", max_steps=0, epochs=1))  # one epoch: an epoch checkpoint too
    final = run / FINAL_DIR
    adapter = final / ADAPTER_DIR
    assert (final / "model.safetensors").is_file()  # merged
    assert (adapter / "adapter_config.json").is_file() and (adapter / "adapter_model.safetensors").is_file()
    keys = load_file(str(adapter / "adapter_model.safetensors")).keys()
    assert any("lora_A" in k for k in keys) and any("multi_modal_projector" in k for k in keys)
    # Built here (no --init): the frozen base is kept in the run, and the adapter names it.
    assert json.loads((adapter / ADAPTER_BASE_FILE).read_text())["base"] == f"../../{LORA_BASE_DIR}"
    assert (run / LORA_BASE_DIR / "model.safetensors").is_file()
    merged = VLAPolicy.from_pretrained(run)
    unmerged = load_policy(adapter)
    assert type(unmerged.model).__name__ == "PeftModel"
    _same_predictions(merged, unmerged)
    # The epoch checkpoint's adapter names the same base, from one level further down.
    assert VLAPolicy.from_pretrained(run / "checkpoint-epoch-1" / ADAPTER_DIR).predict(
        _samples(1, "action", 3)[0].image, "pick up the red cube"
    ).shape == (7,)


def test_a_lora_run_from_a_llava_checkpoint_names_it_as_the_adapter_base(actions, tmp_path):
    ckpt = save_tiny_llava(tmp_path / "llava")
    run = train(_cfg(actions, tmp_path / "run", init=str(ckpt)))
    adapter = run / FINAL_DIR / ADAPTER_DIR
    assert json.loads((adapter / ADAPTER_BASE_FILE).read_text())["base"] == str(ckpt.resolve())
    assert json.loads((adapter / "adapter_config.json").read_text())["base_model_name_or_path"] == str(
        ckpt.resolve()
    )
    assert not (run / LORA_BASE_DIR).exists()  # the checkpoint itself is the base
    # Loading the adapter form appends ROSA's tokens to the checkpoint again, exactly as training did.
    _same_predictions(VLAPolicy.from_pretrained(run), VLAPolicy.from_pretrained(adapter))


def test_an_adapter_without_its_base_is_refused_clearly(actions, tmp_path):
    import shutil

    run = train(_cfg(actions, tmp_path / "run", max_steps=1, save_epoch_checkpoints=False))
    shutil.rmtree(run / LORA_BASE_DIR)
    with pytest.raises(FileNotFoundError, match="lora_base"):
        VLAPolicy.from_pretrained(run / FINAL_DIR / ADAPTER_DIR)


@pytest.mark.slow
def test_a_killed_lora_run_resumes_to_the_uninterrupted_weights(actions, tmp_path):
    args = ["--data", str(actions), "--lora", "--max-steps", "6", "--batch-size", "4"]
    args += ["--val-fraction", "0.125", "--save-every-steps", "2", "--no-progress", "--seed", "0"]
    ref = tmp_path / "ref"
    r = _cli([*args, "--out", str(ref)])
    assert r.returncode == 0, r.stderr[-2000:]
    killed = tmp_path / "killed"
    r = _cli([*args, "--out", str(killed)], {CRASH_ENV: "3"})
    assert r.returncode == -9, r.stderr[-2000:]
    assert (killed / RESUME_DIR / "trainer_state.json").is_file()
    r = _cli([*args, "--out", str(killed)])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resuming from step 2" in r.stderr + r.stdout
    for name in ("model.safetensors", f"{ADAPTER_DIR}/adapter_model.safetensors"):
        a, b = load_file(str(ref / FINAL_DIR / name)), load_file(str(killed / FINAL_DIR / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name


def test_a_lora_run_from_a_rosa_checkpoint_uses_it_as_the_base(actions, tmp_path):
    from rosa.model import build_vla, get_preset, save_vla
    from tests.model.helpers import bounds

    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds())
    save_vla(model, processor, tmp_path / "start")
    run = train(_cfg(actions, tmp_path / "run", init=str(tmp_path / "start")))
    adapter = run / FINAL_DIR / ADAPTER_DIR
    assert json.loads((adapter / ADAPTER_BASE_FILE).read_text())["base"] == str(
        (tmp_path / "start").resolve()
    )
    assert not (run / LORA_BASE_DIR).exists()
    _same_predictions(VLAPolicy.from_pretrained(run), VLAPolicy.from_pretrained(adapter))
