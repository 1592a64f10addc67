import pytest
import torch
from transformers import LlavaForConditionalGeneration

import rosa  # noqa: F401  (registers the keypoint tower with transformers' Auto classes)
from rosa.model import build_imagebc, build_vla, get_preset, load_vla, save_model, save_vla
from rosa.model.checkpoint import Checkpoint, resolve_checkpoint
from tests.model.helpers import INSTRUCTIONS, bounds, rows


@pytest.mark.parametrize("name", ["xs", "xs-clip"])
def test_checkpoint_reloads_with_plain_transformers_and_gives_the_same_logits(name, tmp_path):
    torch.manual_seed(0)
    model, processor = build_vla(get_preset(name), bounds(), INSTRUCTIONS)
    model.eval()
    save_vla(model, processor, tmp_path / "ckpt", extra={"train_config.json": {"lr": 1e-3}})
    for f in (
        "model.safetensors",
        "config.json",
        "tokenizer.json",
        "bounds.json",
        "rosa_processor.json",
        "train_config.json",
    ):
        assert (tmp_path / "ckpt" / f).is_file(), f
    batch = processor(rows(3))
    plain = LlavaForConditionalGeneration.from_pretrained(tmp_path / "ckpt").eval()
    again, processor2 = load_vla(tmp_path / "ckpt")
    with torch.no_grad():
        ref = model(**batch).logits
        torch.testing.assert_close(plain(**batch).logits, ref, rtol=0, atol=0)
        torch.testing.assert_close(again(**processor2(rows(3))).logits, ref, rtol=0, atol=0)


def test_run_directory_resolution(tmp_path):
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    run = tmp_path / "run"
    for step in (5, 20, 100):
        save_model(model, processor, run / f"checkpoint-{step}")
    (run / "checkpoint-7-broken").mkdir()
    assert resolve_checkpoint(run) == run / "checkpoint-100"
    # The trainer's epoch checkpoints of a run killed before final/ are found too (largest epoch).
    epochs = tmp_path / "epochs"
    for k in (2, 10):
        save_model(model, processor, epochs / f"checkpoint-epoch-{k}")
    assert resolve_checkpoint(epochs) == epochs / "checkpoint-epoch-10"
    save_model(model, processor, run / "final")
    assert resolve_checkpoint(run) == run / "final"
    assert resolve_checkpoint(run / "checkpoint-5") == run / "checkpoint-5"
    assert Checkpoint.find(run) == Checkpoint(run / "final", "llava")
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        resolve_checkpoint(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Checkpoint.find(tmp_path / "nothing")


def test_a_checkpoint_is_found_once_with_its_architecture(tmp_path):
    torch.manual_seed(0)
    model, processor = build_imagebc(get_preset("imagebc"), bounds(), INSTRUCTIONS)
    save_model(model, processor, tmp_path / "bc" / "final")
    ckpt = Checkpoint.find(tmp_path / "bc")
    assert ckpt == Checkpoint(tmp_path / "bc" / "final", "imagebc")
    again, proc = ckpt.load()
    assert type(again) is type(model) and not again.training and type(proc) is type(processor)
