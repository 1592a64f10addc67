"""VLM families beyond LLaVA (rosa.model.families): a tiny random Idefics3 checkpoint on disk is fine-tuned into a
VLA with `rosa train --init`, decodes constrained actions as a policy and serves them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from transformers import AutoModelForImageTextToText, AutoProcessor, AutoTokenizer

from rosa.model import build_vla, checkpoint_arch, get_preset
from rosa.model.families import FAMILIES, family_for_model_type
from rosa.model.processor import ImageConfig
from rosa.model.prompt import PromptTemplate
from rosa.policy import VLAPolicy
from tests.model.helpers import INSTRUCTIONS, bounds, perturb, rows, save_tiny_idefics3, save_tiny_qwen2


@pytest.fixture(scope="module")
def idefics3(tmp_path_factory) -> Path:
    return save_tiny_idefics3(tmp_path_factory.mktemp("families") / "idefics3", mean=0.5, std=0.25)


def _messages(text: str) -> list[dict]:
    return [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": text}]}]


def test_every_model_type_belongs_to_one_family():
    types = [t for f in FAMILIES.values() for t in f.model_types]
    assert len(types) == len(set(types))
    assert {family_for_model_type(t).name for t in ("llava", "idefics3")} == {"llava", "idefics3"}


def test_an_idefics3_checkpoint_keeps_its_vocabulary_processor_and_chat_template(idefics3):
    old_tok = AutoTokenizer.from_pretrained(idefics3)
    old_emb = load_file(str(idefics3 / "model.safetensors"))["model.text_model.embed_tokens.weight"]
    model, processor = build_vla(get_preset("xs").replace(llava_id=str(idefics3)), bounds())
    assert type(model).__name__ == "Idefics3ForConditionalGeneration"
    # Every old token keeps its id; the 256 action tokens come after the old vocabulary.
    new_vocab = processor.tokenizer.get_vocab()
    assert all(new_vocab[t] == i for t, i in old_tok.get_vocab().items())
    actions = processor.ids.actions
    assert len(set(actions.tolist())) == 256 and actions.min() >= len(old_tok)
    assert processor.ids.image == old_tok.convert_tokens_to_ids("<image>")
    emb = model.get_input_embeddings().weight
    assert emb.shape[0] >= len(processor.tokenizer) > old_emb.shape[0]
    assert torch.equal(emb[: len(old_tok)], old_emb[: len(old_tok)])
    assert model.get_output_embeddings().weight.shape[0] == emb.shape[0]
    # Size and normalisation are the checkpoint processor's; splitting is off, so one image is 16 tokens.
    assert (
        processor.image.size == 32
        and processor.image.mean == (0.5,) * 3
        and processor.image.std == (0.25,) * 3
    )
    assert processor.image.family == "idefics3" and processor.image.processor["do_image_splitting"] is False
    assert processor.num_image_tokens == (32 // 4) ** 2 // 2**2
    assert processor.template == PromptTemplate(
        prefix="User:", after_image="", after_instruction="<end_of_utterance>\nAssistant:", image_first=True
    )
    # The checkpoint's own processor, told to resize once to the encoder's size without splitting, makes the same
    # prompt ids and pixels as rosa's processor.
    hf = AutoProcessor.from_pretrained(idefics3)
    image = rows(1, size=48)[0]["image"]
    text = hf.apply_chat_template(_messages(INSTRUCTIONS[0]), add_generation_prompt=True)
    unsplit = {"do_image_splitting": False, "size": {"longest_edge": 32}}
    enc = hf(images=[[image]], text=text, return_tensors="pt", **unsplit)
    assert enc["input_ids"][0].tolist() == processor.prompt_ids(INSTRUCTIONS[0])
    batch = processor.encode_prompts([image], [INSTRUCTIONS[0]])
    torch.testing.assert_close(batch["pixel_values"], enc["pixel_values"])
    train_batch = processor(rows(3, size=40))
    assert train_batch["pixel_values"].shape == (3, 1, 3, 32, 32)
    assert torch.isfinite(model(**train_batch).loss)


def _reference_bins(model, processor, images, instructions) -> np.ndarray:
    """Constrained greedy decoding the slow way: a full forward per token, no cache, logits masked to the bins."""
    actions = torch.as_tensor(processor.ids.actions)
    out = []
    for image, text in zip(images, instructions, strict=True):
        batch = processor.encode_prompts([image], [text])
        ids = batch["input_ids"]
        bins = []
        for _ in range(7):
            with torch.no_grad():
                logits = model(
                    input_ids=ids,
                    pixel_values=batch["pixel_values"],
                    pixel_attention_mask=batch["pixel_attention_mask"],
                ).logits[0, -1]
            b = int(logits[actions].argmax())
            bins.append(b)
            ids = torch.cat([ids, actions[b].view(1, 1)], dim=1)
        out.append(bins)
    return np.asarray(out)


@pytest.mark.parametrize("lean", [True, False], ids=["lean", "generic"])
def test_idefics3_policy_decodes_like_the_uncached_reference(idefics3, lean):
    model, processor = build_vla(get_preset("xs").replace(llava_id=str(idefics3)), bounds())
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
    from tests.test_train import _samples

    root = tmp_path_factory.mktemp("families_data")
    write_dataset(_samples(16, "action", 0), root / "actions")
    return root / "actions"


def test_rosa_train_init_from_idefics3_then_policy_and_server(idefics3, actions, tmp_path):
    from fastapi.testclient import TestClient
    from typer.testing import CliRunner

    from rosa.cli import app
    from rosa.serve.schema import encode_image
    from rosa.serve.server import ServerConfig, create_app
    from rosa.train import FINAL_DIR
    from tests.test_train import _samples

    run = tmp_path / "run"
    args = ["train", "--data", str(actions), "--out", str(run), "--init", str(idefics3), "--steps", "2"]
    r = CliRunner().invoke(app, [*args, "--batch-size", "4", "--val-fraction", "0.25", "--no-progress"])
    assert r.exit_code == 0, r.output
    final = run / FINAL_DIR
    proc = json.loads((final / "rosa_processor.json").read_text())
    assert proc["image"]["family"] == "idefics3" and proc["image"]["mean"] == [0.5] * 3
    assert checkpoint_arch(final) == "llava"  # a token-emitting VLA, whatever its family

    # The run opens with transformers' Auto classes as an Idefics3 model and processor making rosa's prompt.
    hf = AutoProcessor.from_pretrained(final)
    assert type(hf).__name__ == "Idefics3Processor" and hf.image_processor.do_image_splitting is False
    model = AutoModelForImageTextToText.from_pretrained(final).eval()
    assert type(model).__name__ == "Idefics3ForConditionalGeneration"
    policy = VLAPolicy.from_pretrained(run)
    assert ImageConfig.from_dict(proc["image"]) == policy.processor.image
    image = _samples(1, "action", 5)[0].image
    text = "pick up the red cube"
    enc = hf(images=[[image]], text=hf.apply_chat_template(_messages(text), add_generation_prompt=True))
    assert enc["input_ids"][0] == policy.processor.prompt_ids(text)
    batch = policy.processor.encode_prompts([image], [text])
    with torch.no_grad():
        logits = model(**batch).logits[0, -1]
    bins = policy.predict_bins([image], [text])
    assert bins.shape == (1, 7) and bins.min() >= 0 and bins.max() < 256
    assert int(logits[torch.as_tensor(policy.processor.ids.actions)].argmax()) == int(bins[0, 0])

    client_app = create_app(policy, ServerConfig(verbose_health=True), str(run))
    with TestClient(client_app) as client:
        assert client.get("/health").json()["model"]["bins"] == 256
        res = client.post(
            "/act", files={"image": ("x", encode_image(image), "image/png")}, data={"instruction": text}
        )
    assert res.status_code == 200, res.text
    body = res.json()
    assert body["tokens"] == bins[0].tolist()
    np.testing.assert_allclose(body["action"], policy.predict(image, text), atol=1e-6)


def test_idefics3_loss_falls_on_a_tiny_overfit_set(idefics3, actions, tmp_path):
    from rosa.train import TrainConfig, train

    cfg = TrainConfig(
        data=(str(actions),),
        out=str(tmp_path / "run"),
        init=str(idefics3),
        max_steps=30,
        batch_size=4,
        val_fraction=0.25,
        lr=3e-3,
        warmup_ratio=0.0,
        log_every_steps=1,
        progress=False,
    )
    run = train(cfg)
    losses = [
        json.loads(line)["loss"]
        for line in (run / "metrics.jsonl").read_text().splitlines()
        if "loss" in json.loads(line) and json.loads(line).get("event") is None
    ]
    assert len(losses) == 30 and all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < 0.65 * np.mean(losses[:3]), losses


def test_idefics3_lora_run_trains_the_decoder_and_connector_and_loads_in_either_form(
    idefics3, actions, tmp_path
):
    from rosa.model.build import ADAPTER_DIR
    from rosa.policy import load_policy
    from rosa.train import FINAL_DIR, TrainConfig, train
    from tests.test_train import _samples

    cfg = TrainConfig(
        data=(str(actions),),
        out=str(tmp_path / "run"),
        init=str(idefics3),
        lora=True,
        max_steps=2,
        batch_size=4,
        val_fraction=0.25,
        lr=1e-3,
        progress=False,
    )
    run = train(cfg)
    keys = list(load_file(str(run / FINAL_DIR / ADAPTER_DIR / "adapter_model.safetensors")))
    lora = [k for k in keys if "lora_A" in k]
    assert lora and all(".text_model." in k for k in lora)  # the decoder's projections, not SigLIP's
    assert any(".connector." in k for k in keys)  # the connector trains fully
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
        with pytest.raises(
            ValueError, match=rf"model_type '{model_type}' is not a supported.*llava.*idefics3"
        ):
            build_vla(get_preset("xs").replace(llava_id=str(path)), bounds())
        with pytest.raises(ValueError, match=rf"model_type '{model_type}' is not a supported"):
            checkpoint_arch(path)
