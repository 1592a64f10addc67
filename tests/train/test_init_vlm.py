"""`rosa train --init` from a LLaVA-family checkpoint (a llava-hf style save_pretrained folder or a hub id),
through the CLI: the run trains, and its checkpoint opens with transformers' Auto classes and as a policy."""

from __future__ import annotations

import json
from pathlib import Path

import huggingface_hub.constants
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from rosa.cli import app
from rosa.data.store import write_dataset
from rosa.train import FINAL_DIR
from tests.model.helpers import save_tiny_llava
from tests.train.test_loop import _samples


@pytest.fixture(scope="module")
def actions(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("init_vlm_data")
    write_dataset(_samples(32, "action", 0), root / "actions")
    return root / "actions"


def _train(actions: Path, out: Path, init: str, *more: str):
    args = ["train", "--data", str(actions), "--out", str(out), "--init", init, "--max-steps", "2"]
    args += ["--batch-size", "4", "--val-fraction", "0.125", "--no-progress", *more]
    return CliRunner().invoke(app, args)


@pytest.mark.parametrize("text", ["llama", "qwen2"])
def test_train_from_a_llava_hf_folder_opens_with_auto_classes_and_as_a_policy(actions, tmp_path, text):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from rosa.policy import VLAPolicy

    ckpt = save_tiny_llava(tmp_path / "llava", text=text, mean=0.5)
    r = _train(actions, tmp_path / "run", str(ckpt))
    assert r.exit_code == 0, r.output
    final = tmp_path / "run" / FINAL_DIR
    info = json.loads((tmp_path / "run" / "train_config.json").read_text())["resolved"]
    assert info["model"]["init"] == str(ckpt) and info["model"]["pretrained_hub_weights"]
    assert info["lr"] == 2e-5  # a pretrained VLM: the paper's fine-tuning rate
    proc = json.loads((final / "rosa_processor.json").read_text())
    assert proc["image"]["mean"] == [0.5, 0.5, 0.5]  # the checkpoint's normalisation, not CLIP's

    hf = AutoProcessor.from_pretrained(final)
    model = AutoModelForImageTextToText.from_pretrained(final).eval()
    policy = VLAPolicy.from_pretrained(tmp_path / "run")
    image = _samples(1, "action", 5)[0].image
    messages = [
        {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": "pick up the red cube"}]}
    ]
    enc = hf(
        images=[image], text=hf.apply_chat_template(messages, add_generation_prompt=True), return_tensors="pt"
    )
    assert enc["input_ids"][0].tolist() == policy.processor.prompt_ids("pick up the red cube")
    # The Auto-loaded model's constrained greedy step agrees with the policy's first action token.
    batch = policy.processor.encode_prompts([image], ["pick up the red cube"])
    with torch.no_grad():
        logits = model(**batch).logits[0, -1]
    first = int(logits[torch.as_tensor(policy.processor.ids.actions)].argmax())
    assert first == int(policy.predict_bins([image], ["pick up the red cube"])[0, 0])
    action = policy.predict(image, "pick up the red cube")
    assert action.shape == (7,) and np.isfinite(action).all()


def test_an_unreachable_hub_id_fails_with_a_clear_message(actions, tmp_path, monkeypatch):
    # No network here in any case; offline mode only skips huggingface_hub's retries.
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    r = _train(actions, tmp_path / "run", "llava-hf/llava-1.5-7b-hf")
    assert r.exit_code == 2, r.output
    assert "llava-hf/llava-1.5-7b-hf" in r.output and "hub" in r.output and "Traceback" not in r.output


def test_a_folder_that_is_not_a_vlm_fails_with_a_clear_message(actions, tmp_path):
    from tests.model.helpers import save_tiny_qwen2

    lm = save_tiny_qwen2(tmp_path / "lm")
    r = _train(actions, tmp_path / "run", str(lm))
    assert (
        r.exit_code == 2
        and "model_type 'qwen2' is not a supported vision-language family" in r.output
        and "Traceback" not in r.output
    )
    r = _train(actions, tmp_path / "run2", str(tmp_path / "no" / "such" / "dir"))
    assert r.exit_code == 2 and "no such directory" in r.output and "Traceback" not in r.output
