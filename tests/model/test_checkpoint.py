import pytest
import torch
from transformers import LlavaForConditionalGeneration

import rosa  # noqa: F401  (registers the keypoint tower with transformers' Auto classes)
from rosa.model import build_imagebc, build_vla, get_preset, load_vla, save_model, save_vla
from rosa.model.checkpoint import Checkpoint, resolve_checkpoint
from tests.model.helpers import INSTRUCTIONS, bounds, rows


@pytest.mark.parametrize("name", ["xs", "xs-clip", "xs-vit"])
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


def test_a_patch_token_checkpoint_is_a_llava_that_loads_without_rosa(tmp_path):
    """The xs-vit model is the paper's architecture with no custom code: a fresh interpreter that never imports
    rosa loads it with LlavaForConditionalGeneration and gets the same logits."""
    import subprocess
    import sys

    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs-vit"), bounds(), INSTRUCTIONS)
    model.eval()
    save_vla(model, processor, tmp_path / "ckpt")
    batch = processor(rows(2))
    torch.save({k: v for k, v in batch.items()}, tmp_path / "batch.pt")
    with torch.no_grad():
        torch.save(model(**batch).logits, tmp_path / "ref.pt")
    code = (
        "import sys, torch\n"
        "from transformers import LlavaForConditionalGeneration\n"
        f"m = LlavaForConditionalGeneration.from_pretrained({str(tmp_path / 'ckpt')!r}).eval()\n"
        f"b = torch.load({str(tmp_path / 'batch.pt')!r})\n"
        f"ref = torch.load({str(tmp_path / 'ref.pt')!r})\n"
        "with torch.no_grad():\n"
        "    torch.testing.assert_close(m(**b).logits, ref, rtol=0, atol=0)\n"
        "assert not any(k.startswith('rosa') for k in sys.modules)\n"
        "print(m.config.vision_config.model_type, m.config.vision_feature_layer)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["clip_vision_model", "-2"]
