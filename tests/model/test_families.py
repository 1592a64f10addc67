"""VLM families beyond LLaVA (rosa.model.families): tiny random Idefics3 and Qwen2-VL checkpoints on disk are
fine-tuned into VLAs with `rosa train --init`, decode constrained actions as policies and serve them."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from transformers import AutoImageProcessor, AutoModelForImageTextToText, AutoProcessor, AutoTokenizer

from rosa.model import build_vla, checkpoint_arch, get_preset
from rosa.model.families import FAMILIES, family_for_model_type
from rosa.model.images import ImageConfig
from rosa.model.prompt import PromptTemplate
from rosa.policy import VLAPolicy
from tests.model.helpers import (
    INSTRUCTIONS,
    bounds,
    perturb,
    rows,
    save_tiny_idefics3,
    save_tiny_qwen2,
    save_tiny_qwen2_vl,
)

# One tiny checkpoint per model_type (Qwen2.5-VL is a model type of the qwen2_vl family).
SAVERS = {
    "idefics3": save_tiny_idefics3,
    "qwen2_vl": save_tiny_qwen2_vl,
    "qwen2_5_vl": partial(save_tiny_qwen2_vl, version="2.5"),
}
MODEL_CLASSES = {
    "idefics3": "Idefics3ForConditionalGeneration",
    "qwen2_vl": "Qwen2VLForConditionalGeneration",
    "qwen2_5_vl": "Qwen2_5_VLForConditionalGeneration",
}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("families")
    return {name: save(root / name, mean=0.5, std=0.25) for name, save in SAVERS.items()}


def _messages(text: str) -> list[dict]:
    return [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": text}]}]


def _build(path: Path):
    return build_vla(get_preset("xs").replace(llava_id=str(path)), bounds())


def test_every_model_type_belongs_to_one_family():
    types = [t for f in FAMILIES.values() for t in f.model_types]
    assert len(types) == len(set(types))
    assert {family_for_model_type(t).name for t in ("llava", "idefics3", "qwen2_vl", "qwen2_5_vl")} == {
        "llava",
        "idefics3",
        "qwen2_vl",
    }


@pytest.mark.parametrize("model_type", list(SAVERS))
def test_the_checkpoint_keeps_its_vocabulary_and_its_embedding_rows(checkpoints, model_type):
    path = checkpoints[model_type]
    old_tok = AutoTokenizer.from_pretrained(path)
    old_emb = next(v for k, v in load_file(str(path / "model.safetensors")).items() if "embed_tokens" in k)
    model, processor = _build(path)
    assert type(model).__name__ == MODEL_CLASSES[model_type]
    assert processor.family is family_for_model_type(model_type)
    # Every old token keeps its id; the 256 action tokens come after the old vocabulary.
    new_vocab = processor.tokenizer.get_vocab()
    assert all(new_vocab[t] == i for t, i in old_tok.get_vocab().items())
    actions = processor.ids.actions
    assert len(set(actions.tolist())) == 256 and actions.min() >= len(old_tok)
    assert processor.ids.image == old_tok.convert_tokens_to_ids(processor.family.image_token)
    emb = model.get_input_embeddings().weight
    assert emb.shape[0] >= len(processor.tokenizer) > old_emb.shape[0]
    assert torch.equal(emb[: len(old_tok)], old_emb[: len(old_tok)])
    assert model.get_output_embeddings().weight.shape[0] == emb.shape[0]
    # Normalisation is the checkpoint processor's.
    assert processor.image.mean == (0.5,) * 3 and processor.image.std == (0.25,) * 3
    assert torch.isfinite(model(**processor(rows(3, size=40))).loss)


@pytest.mark.parametrize("model_type", list(SAVERS))
def test_freeze_vision_keeps_the_projector_and_decoder_training(checkpoints, model_type):
    from rosa.model import apply_training_options

    model, processor = _build(checkpoints[model_type])
    model = apply_training_options(model, get_preset("xs").replace(freeze_vision=True))
    f = processor.family
    trains = {n for n, p in model.named_parameters() if p.requires_grad}
    vision = {n for n, _ in model.named_parameters() if f".{f.vision_attr}." in n}
    projector = {n for n, _ in model.named_parameters() if f".{f.projector_attr}." in n}
    decoder = {n for n, _ in model.named_parameters() if f".{f.language_model_attr}." in n}
    assert vision - projector and not (vision - projector) & trains
    assert projector and projector <= trains and decoder and decoder <= trains


@pytest.mark.parametrize("model_type", list(SAVERS))
def test_vision_lr_scale_applies_to_the_encoder_not_the_projector(checkpoints, model_type, tmp_path):
    from rosa.train import TrainConfig
    from rosa.train.optim import build_optimizer

    model, processor = _build(checkpoints[model_type])
    cfg = TrainConfig(data=(str(tmp_path),), out=str(tmp_path / "r"), vision_lr_scale=0.1)
    lr_of = {id(p): g["lr"] for g in build_optimizer(model, 1e-3, cfg).param_groups for p in g["params"]}
    f = processor.family
    for name, p in model.named_parameters():
        encoder = f".{f.vision_attr}." in name and f".{f.projector_attr}." not in name
        assert lr_of[id(p)] == pytest.approx(1e-4 if encoder else 1e-3), name


def test_idefics3_reads_its_processor_and_chat_template(checkpoints):
    model, processor = _build(checkpoints["idefics3"])
    # Splitting off and the encoder's own size: one image is (32 / 4)^2 / 2^2 = 16 tokens.
    assert processor.image.size == 32 and processor.image.processor["do_image_splitting"] is False
    assert processor.num_image_tokens == 16
    assert processor.template == PromptTemplate(
        prefix="User:", after_image="", after_instruction="<end_of_utterance>\nAssistant:", image_first=True
    )
    # The checkpoint's own processor, told to resize once to the encoder's size without splitting, makes the same
    # prompt ids and pixels as rosa's processor.
    hf = AutoProcessor.from_pretrained(checkpoints["idefics3"])
    image = rows(1, size=48)[0]["image"]
    text = hf.apply_chat_template(_messages(INSTRUCTIONS[0]), add_generation_prompt=True)
    unsplit = {"do_image_splitting": False, "size": {"longest_edge": 32}}
    enc = hf(images=[[image]], text=text, return_tensors="pt", **unsplit)
    assert enc["input_ids"][0].tolist() == processor.prompt_ids(INSTRUCTIONS[0])
    batch = processor.encode_prompts([image], [INSTRUCTIONS[0]])
    torch.testing.assert_close(batch["pixel_values"], enc["pixel_values"])
    assert processor(rows(3, size=40))["pixel_values"].shape == (3, 1, 3, 32, 32)


def test_qwen2_vl_reads_its_image_processor_and_chat_template(checkpoints):
    path = checkpoints["qwen2_vl"]
    model, processor = _build(path)
    # The preset's 96 px, rounded to whole 28 px merged patches: 84 px, 6 x 6 patches, 3 x 3 = 9 tokens.
    assert processor.image.size == 84 and processor.num_image_tokens == 9
    assert processor.template == PromptTemplate(
        prefix="<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n<|vision_start|>",
        after_image="<|vision_end|>",
        after_instruction="<|im_end|>\n<|im_start|>assistant\n",
        image_first=True,
    )
    images = [r["image"] for r in rows(2, size=40)]
    batch = processor.encode_prompts(images, INSTRUCTIONS[:2])
    assert batch["image_grid_thw"].tolist() == [[1, 6, 6]] * 2 and "position_ids" not in batch
    assert (batch["mm_token_type_ids"].sum(1) == 9).all()
    # Pixels as the checkpoint's image processor makes them at that fixed size.
    ip = AutoImageProcessor.from_pretrained(path)
    ref = ip(images=images, size={"shortest_edge": 84 * 84, "longest_edge": 84 * 84}, return_tensors="pt")
    torch.testing.assert_close(batch["pixel_values"], ref["pixel_values"])
    # The prompt is the chat template's text with the placeholder expanded, as Qwen2VLProcessor expands it.
    tok = AutoTokenizer.from_pretrained(path)
    text = tok.apply_chat_template(_messages(INSTRUCTIONS[0]), add_generation_prompt=True, tokenize=False)
    expanded = text.replace("<|image_pad|>", "<|image_pad|>" * 9)
    assert tok(expanded, add_special_tokens=False)["input_ids"] == processor.prompt_ids(INSTRUCTIONS[0])
    # Decoding's explicit 3-D positions are the ones the model computes for itself in training.
    model.eval()
    positions = processor.family.prompt_positions(model, batch)
    assert positions.shape == (3, *batch["input_ids"].shape)
    with torch.no_grad():
        own = model(**batch).logits
        explicit = model(**batch, position_ids=positions).logits
        flat = model(**batch, position_ids=batch["attention_mask"].cumsum(1) - 1).logits
    torch.testing.assert_close(explicit, own)
    assert not torch.allclose(flat, own)  # 1-D positions are not what Qwen2-VL was trained with


def _reference_bins(model, processor, images, instructions) -> np.ndarray:
    """Constrained greedy decoding the slow way: one sample at a time, a full forward per token with the model's
    own positions and no cache, logits masked to the bins."""
    actions = torch.as_tensor(processor.ids.actions)
    out = []
    for image, text in zip(images, instructions, strict=True):
        batch = processor.encode_prompts([image], [text])
        batch.pop("position_ids", None)
        bins = []
        for _ in range(7):
            with torch.no_grad():
                logits = model(**batch).logits[0, -1]
            b = int(logits[actions].argmax())
            bins.append(b)
            for key, value in (("input_ids", actions[b]), ("attention_mask", 1), ("mm_token_type_ids", 0)):
                if key in batch:
                    tail = torch.full((1, 1), int(value), dtype=batch[key].dtype)
                    batch[key] = torch.cat([batch[key], tail], dim=1)
        out.append(bins)
    return np.asarray(out)


@pytest.mark.parametrize(
    ("model_type", "lean"),
    [("idefics3", True), ("idefics3", False), ("qwen2_vl", False), ("qwen2_5_vl", False)],
)
def test_the_policy_decodes_like_the_uncached_reference(checkpoints, model_type, lean):
    model, processor = _build(checkpoints[model_type])
    perturb(model, std=0.3)  # varied tokens: a fresh init decodes one bin seven times
    model.eval()
    policy = VLAPolicy(model, processor, lean=lean)
    assert policy.lean is lean
    r = rows(3, size=40)
    images, texts = [x["image"] for x in r], [x["instruction"] for x in r]
    bins = policy.predict_bins(images, texts)  # one left-padded batch: the instructions differ in length
    assert bins.shape == (3, 7) and bins.min() >= 0 and bins.max() < 256
    np.testing.assert_array_equal(bins, _reference_bins(model, processor, images, texts))
    assert len(set(bins.ravel().tolist())) > 3


# --------------------------------------------------------------------------- train, policy, serve
@pytest.fixture(scope="module")
def actions(tmp_path_factory) -> Path:
    from rosa.data.store import write_dataset
    from tests.train.test_loop import _samples

    root = tmp_path_factory.mktemp("families_data")
    write_dataset(_samples(16, "action", 0), root / "actions")
    return root / "actions"


def _opens_with_transformers(final: Path, model_type: str, policy: VLAPolicy, image: np.ndarray, text: str):
    """The saved run opens with transformers' Auto classes: the family's model, and the pieces of its
    processor making rosa's prompt and pixels."""
    model = AutoModelForImageTextToText.from_pretrained(final).eval()
    assert type(model).__name__ == MODEL_CLASSES[model_type]
    if model_type == "idefics3":
        hf = AutoProcessor.from_pretrained(final)
        assert type(hf).__name__ == "Idefics3Processor" and hf.image_processor.do_image_splitting is False
        enc = hf(images=[[image]], text=hf.apply_chat_template(_messages(text), add_generation_prompt=True))
        ids = enc["input_ids"][0]
    else:  # Qwen2VLProcessor itself needs torchvision; its image processor, tokenizer and chat template
        ip = AutoImageProcessor.from_pretrained(final)
        assert (
            json.loads((final / "preprocessor_config.json").read_text())["processor_class"]
            == "Qwen2VLProcessor"
        )
        torch.testing.assert_close(
            ip(images=[image], return_tensors="pt")["pixel_values"],
            policy.processor.encode_prompts([image], [text])["pixel_values"],
        )
        tok = AutoTokenizer.from_pretrained(final)
        chat = (final / "chat_template.jinja").read_text()
        rendered = tok.apply_chat_template(
            _messages(text), chat_template=chat, add_generation_prompt=True, tokenize=False
        )
        n = policy.processor.num_image_tokens
        ids = tok(rendered.replace("<|image_pad|>", "<|image_pad|>" * n), add_special_tokens=False)[
            "input_ids"
        ]
    assert list(ids) == policy.processor.prompt_ids(text)
    return model


@pytest.mark.parametrize("model_type", list(SAVERS))
def test_rosa_train_init_then_auto_classes_policy_and_server(checkpoints, actions, tmp_path, model_type):
    from fastapi.testclient import TestClient
    from typer.testing import CliRunner

    from rosa.cli import app
    from rosa.serve.app import create_app
    from rosa.serve.config import ServerConfig
    from rosa.serve.schema import encode_image
    from rosa.train import FINAL_DIR
    from tests.train.test_loop import _samples

    run = tmp_path / "run"
    args = ["train", "--data", str(actions), "--out", str(run), "--init", str(checkpoints[model_type])]
    more = ["--max-steps", "2", "--batch-size", "4", "--val-fraction", "0.25", "--no-progress"]
    r = CliRunner().invoke(app, [*args, *more])
    assert r.exit_code == 0, r.output
    final = run / FINAL_DIR
    proc = json.loads((final / "rosa_processor.json").read_text())
    family = family_for_model_type(model_type).name
    assert proc["image"]["family"] == family and proc["image"]["mean"] == [0.5] * 3
    assert checkpoint_arch(final) == "llava"  # a token-emitting VLA, whatever its family

    policy = VLAPolicy.from_pretrained(run)
    assert ImageConfig.from_dict(proc["image"]) == policy.processor.image
    image = _samples(1, "action", 5)[0].image
    text = "pick up the red cube"
    model = _opens_with_transformers(final, model_type, policy, image, text)
    # The Auto-loaded model's constrained greedy step agrees with the policy's first action token.
    batch = policy.processor.encode_prompts([image], [text])
    with torch.no_grad():
        logits = model(**batch).logits[0, -1]
    bins = policy.predict_bins([image], [text])
    assert bins.shape == (1, 7) and bins.min() >= 0 and bins.max() < 256
    assert int(logits[torch.as_tensor(policy.processor.ids.actions)].argmax()) == int(bins[0, 0])

    with TestClient(create_app(policy, ServerConfig(verbose_health=True), str(run))) as client:
        assert client.get("/health").json()["model"]["bins"] == 256
        res = client.post(
            "/act", files={"image": ("x", encode_image(image), "image/png")}, data={"instruction": text}
        )
    assert res.status_code == 200, res.text
    body = res.json()
    assert body["tokens"] == bins[0].tolist()
    np.testing.assert_allclose(body["action"], policy.predict(image, text), atol=1e-6)

    # Fine-tuned again from the run (a rosa checkpoint now): the family and its image settings carry over.
    again = ["train", "--data", str(actions), "--out", str(tmp_path / "again"), "--init", str(run)]
    r = CliRunner().invoke(app, [*again, *more])
    assert r.exit_code == 0, r.output
    assert VLAPolicy.from_pretrained(tmp_path / "again").processor.image == policy.processor.image


@pytest.mark.parametrize("family", ["idefics3", "qwen2_vl"])
def test_the_loss_falls_on_a_tiny_overfit_set(checkpoints, actions, tmp_path, family):
    from rosa.train import TrainConfig, train

    cfg = TrainConfig(
        data=(str(actions),),
        out=str(tmp_path / "run"),
        init=str(checkpoints[family]),
        max_steps=30,
        batch_size=4,
        val_fraction=0.25,
        lr=3e-3,
        warmup_ratio=0.0,
        log_every_steps=1,
        progress=False,
    )
    records = [json.loads(line) for line in (train(cfg) / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in records if "loss" in r and r.get("event") is None]
    assert len(losses) == 30 and all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < 0.65 * np.mean(losses[:3]), losses


@pytest.mark.parametrize("family", ["idefics3", "qwen2_vl"])
def test_a_lora_run_trains_the_decoder_and_projector_and_loads_in_either_form(
    checkpoints, actions, tmp_path, family
):
    from rosa.model.checkpoint import ADAPTER_DIR
    from rosa.policy import load_policy
    from rosa.train import FINAL_DIR, TrainConfig, train
    from tests.train.test_loop import _samples

    cfg = TrainConfig(
        data=(str(actions),),
        out=str(tmp_path / "run"),
        init=str(checkpoints[family]),
        lora=True,
        max_steps=2,
        batch_size=4,
        val_fraction=0.25,
        lr=1e-3,
        progress=False,
    )
    run = train(cfg)
    f = FAMILIES[family]
    keys = list(load_file(str(run / FINAL_DIR / ADAPTER_DIR / "adapter_model.safetensors")))
    lora = [k for k in keys if "lora_A" in k]
    assert lora and all(f".{f.language_model_attr}." in k for k in lora)  # the decoder's, not the encoder's
    assert any(f".{f.projector_attr}." in k for k in keys)  # the projector trains fully
    merged = VLAPolicy.from_pretrained(run)
    unmerged = load_policy(run / FINAL_DIR / ADAPTER_DIR)
    assert type(unmerged.model).__name__ == "PeftModel"
    images = [s.image for s in _samples(3, "action", 7)]
    texts = ["pick up the red cube"] * 3
    np.testing.assert_allclose(
        merged.answer_distribution(images, texts)[1],
        unmerged.answer_distribution(images, texts)[1],
        atol=1e-4,
    )


# --------------------------------------------------------------------------- refusals
def test_unsupported_families_are_refused_naming_the_model_type_and_the_families(tmp_path):
    lm = save_tiny_qwen2(tmp_path / "lm")  # a text-only causal LM
    unknown = tmp_path / "unknown"
    unknown.mkdir()
    (unknown / "config.json").write_text(json.dumps({"model_type": "not_a_vlm"}))
    for path, model_type in ((lm, "qwen2"), (unknown, "not_a_vlm")):
        supported = r".*llava.*idefics3.*qwen2_vl"
        with pytest.raises(ValueError, match=rf"model_type '{model_type}' is not a supported{supported}"):
            build_vla(get_preset("xs").replace(llava_id=str(path)), bounds())
        with pytest.raises(ValueError, match=rf"model_type '{model_type}' is not a supported"):
            checkpoint_arch(path)
