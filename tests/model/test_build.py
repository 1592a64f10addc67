import pytest
import torch
from transformers import LlavaForConditionalGeneration

import rosa  # noqa: F401  (registers the keypoint tower with transformers' Auto classes)
from rosa.model import LoraSettings, build_vla, get_preset, load_vla, save_vla
from tests.model.helpers import INSTRUCTIONS, bounds, rows


def test_a_few_steps_lower_the_loss():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    batch = processor(rows(4))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss = model(**batch).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


def test_loss_is_the_cross_entropy_of_the_answer_tokens_only():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    model.eval()
    batch = processor(rows(2))
    with torch.no_grad():
        out = model(**batch)
    # Independently of the labels: the answer is the last 8 tokens (7 actions + eos), predicted from the
    # position before each of them.
    logits = out.logits[:, -9:-1].reshape(-1, out.logits.shape[-1])
    target = batch["input_ids"][:, -8:].reshape(-1)
    torch.testing.assert_close(out.loss, torch.nn.functional.cross_entropy(logits, target))


def test_lora_trains_only_adapters_and_projector(tmp_path):
    torch.manual_seed(0)
    cfg = get_preset("xs").replace(lora=LoraSettings(r=4, alpha=8, dropout=0.0))
    model, processor = build_vla(cfg, bounds(), INSTRUCTIONS)
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n or "multi_modal_projector" in n for n in trainable)
    assert any("multi_modal_projector" in n for n in trainable)
    assert any("language_model" in n and "lora_" in n for n in trainable)
    assert not any("vision_tower" in n for n in trainable)
    batch = processor(rows(2))
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    for _ in range(3):
        loss = model(**batch).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    save_vla(model, processor, tmp_path / "lora")
    merged, _ = load_vla(tmp_path / "lora")
    assert isinstance(merged, LlavaForConditionalGeneration)
    with torch.no_grad():
        torch.testing.assert_close(merged(**batch).logits, model(**batch).logits, rtol=1e-4, atol=1e-4)
    assert any("lora_" in n for n, _ in model.named_parameters())  # the live model is still a LoRA model


def test_freeze_vision():
    model, _ = build_vla(get_preset("xs").replace(freeze_vision=True), bounds(), INSTRUCTIONS)
    assert not any(p.requires_grad for p in model.model.vision_tower.parameters())
    assert all(p.requires_grad for p in model.model.multi_modal_projector.parameters())


def test_wrong_arch_is_a_clear_error():
    with pytest.raises(ValueError, match="build_imagebc"):
        build_vla(get_preset("imagebc"), bounds())


def test_the_answer_depends_on_the_image():
    """Same instruction, different images and targets: fitting them needs the image to reach the LM through the
    LLaVA path. (xs-clip: the keypoint tower of xs pools noise images to near-identical tokens and does not
    separate these four within this budget -- see the model report.)"""
    from rosa.policy import VLAPolicy

    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs-clip"), bounds(), INSTRUCTIONS)
    rs = [dict(r, instruction=INSTRUCTIONS[0]) for r in rows(4)]
    batch = processor(rs)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(120):
        loss = model(**batch).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    got = VLAPolicy(model, processor).predict_bins([r["image"] for r in rs], [r["instruction"] for r in rs])
    want = processor.action_tokenizer.encode(torch.stack([torch.as_tensor(r["target"]) for r in rs]).numpy())
    assert len({tuple(w) for w in want.tolist()}) == 4
    assert (got == want).mean() > 0.9, (got, want)


def test_add_fovea_keeps_every_weight_and_adds_tokens(tmp_path):
    from rosa.model import FoveaSettings
    from rosa.model.build import add_fovea
    from rosa.model.images import ImageConfig
    from rosa.model.processor import RosaProcessor

    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    assert add_fovea(model, FoveaSettings(tokens=2, input_size=128))
    assert not add_fovea(model, FoveaSettings(tokens=2, input_size=128))  # already has one
    after = model.state_dict()
    new = sorted(set(after) - set(before))
    assert new and all(".fovea_" in k for k in new)
    for k, v in before.items():
        torch.testing.assert_close(after[k], v, rtol=0, atol=0)
    assert model.config.image_seq_length == 34
    p2 = RosaProcessor(
        tokenizer=processor.tokenizer,
        bounds=processor.bounds,
        image=ImageConfig(128, processor.image.mean, processor.image.std),
        num_image_tokens=34,
        bins=processor.bins,
    )
    batch = p2(rows(2, size=128))
    assert batch["pixel_values"].shape[-1] == 128
    model.eval()
    with torch.no_grad():
        ref = model(**batch).logits
    save_vla(model, p2, tmp_path / "ckpt")
    again = LlavaForConditionalGeneration.from_pretrained(tmp_path / "ckpt").eval()
    assert again.config.vision_config.fovea_tokens == 2
    with torch.no_grad():
        torch.testing.assert_close(again(**batch).logits, ref, rtol=0, atol=0)


def test_a_fovea_config_builds_a_fovea_tower_and_a_full_resolution_processor():
    from rosa.model import FoveaSettings

    cfg = get_preset("xs").replace(fovea={"tokens": 3, "input_size": 128})  # a dict, as from JSON
    assert cfg.fovea == FoveaSettings(tokens=3, input_size=128)
    model, processor = build_vla(cfg, bounds(), INSTRUCTIONS)
    assert processor.num_image_tokens == 35 and processor.image.size == 128
    assert model.config.vision_config.image_size == 96  # the keypoint CNN still runs at the preset's size
    with pytest.raises(ValueError, match="fovea"):
        get_preset("xs-clip").replace(fovea={"tokens": 2})
