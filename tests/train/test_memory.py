"""Memory options: gradient checkpointing trains to the same loss, and 4-/8-bit loading is refused clearly where
it cannot run (no CUDA GPU or bitsandbytes, no LoRA, no pretrained LM). The quantised path itself needs a GPU:
benchmarks/gpu.py runs it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rosa.core import Bounds
from rosa.data.store import write_dataset
from rosa.model import build_vla, get_preset
from rosa.model.memory import checkpointed_modules, enable_gradient_checkpointing, quantization_config
from rosa.train import METRICS_FILE, TrainConfig, train
from tests.train.test_loop import _samples


@pytest.fixture(scope="module")
def actions(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("memory_data")
    write_dataset(_samples(24, "action", 0), root / "actions")
    return root / "actions"


def _cfg(actions: Path, out: Path, **kw) -> TrainConfig:
    base = dict(data=(str(actions),), out=str(out), max_steps=2, batch_size=4, val_fraction=0.125)
    return TrainConfig(**{**base, "progress": False, "log_every_steps": 1, **kw})


def _losses(run: Path) -> list[float]:
    recs = [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]
    return [r["loss"] for r in recs if "loss" in r and "event" not in r]


@pytest.mark.parametrize("lora", [False, True])
def test_gradient_checkpointing_trains_to_the_same_loss(actions, tmp_path, lora):
    plain = train(_cfg(actions, tmp_path / "plain", lora=lora))
    ckpt = train(_cfg(actions, tmp_path / "ckpt", lora=lora, gradient_checkpointing=True))
    a, b = _losses(plain), _losses(ckpt)
    assert len(a) == len(b) == 2
    # step 1 is the same forward pass; step 2 follows an update from the recomputed gradients
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)
    resolved = json.loads((ckpt / "train_config.json").read_text())["resolved"]
    assert "Qwen2DecoderLayer" in resolved["model"]["gradient_checkpointing"]


def test_gradient_checkpointing_recomputes_the_lm_layers_with_the_same_gradients():
    samples = _samples(4, "action", 0)
    bounds = Bounds.fit(np.stack([s.target for s in samples]))
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds, ["pick up the red cube"])
    batch = processor([{"image": s.image, "instruction": s.instruction, "target": s.target} for s in samples])
    model.train()
    calls: list[int] = []
    mlp = model.model.language_model.layers[0].mlp
    forward = mlp.forward

    def counted(
        *args, **kwargs
    ):  # counts calls of forward itself (a forward hook did not see the recomputation)
        calls.append(1)
        return forward(*args, **kwargs)

    mlp.forward = counted

    def step() -> tuple[float, torch.Tensor, int]:
        model.zero_grad()
        calls.clear()
        loss = model(**batch).loss
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
        return loss.item(), grads, len(calls)

    loss0, grads0, n0 = step()
    assert checkpointed_modules(model) == []
    assert "Qwen2DecoderLayer" in enable_gradient_checkpointing(model)
    loss1, grads1, n1 = step()
    assert (n0, n1) == (1, 2)  # the layer runs again in the backward pass
    assert loss1 == pytest.approx(loss0, abs=1e-6)
    torch.testing.assert_close(grads1, grads0, rtol=1e-5, atol=1e-6)


def _no_gpu(monkeypatch, cuda: bool = False, bnb: bool = False) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: cuda)
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: (object() if bnb else None) if name == "bitsandbytes" else real(name, *a),
    )


@pytest.mark.parametrize(
    ("cuda", "bnb", "has"),
    [(False, False, "none"), (False, True, "no CUDA GPU"), (True, False, "no bitsandbytes")],
)
def test_quantised_loading_is_refused_before_anything_is_loaded(
    actions, tmp_path, monkeypatch, cuda, bnb, has
):
    _no_gpu(monkeypatch, cuda, bnb)
    cfg = _cfg(actions, tmp_path / "run", lora=True, load_in="4bit")
    with pytest.raises(
        ValueError, match=f"4-bit loading needs a CUDA GPU and bitsandbytes; this machine has {has}"
    ):
        train(cfg)
    assert not (tmp_path / "run").exists()


def test_quantised_loading_needs_lora_and_a_pretrained_lm(actions, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="TrainConfig.load_in: expected 'full' unless lora is set"):
        _cfg(actions, tmp_path / "run", load_in="8bit")
    with pytest.raises(ValueError, match="TrainConfig.load_in: expected one of"):
        _cfg(actions, tmp_path / "run", load_in="2bit", lora=True)
    with pytest.raises(
        ValueError, match="TrainConfig.gradient_checkpointing: expected False for model 'imagebc'"
    ):
        _cfg(actions, tmp_path / "run", model="imagebc", preset="imagebc", gradient_checkpointing=True)
    _no_gpu(
        monkeypatch, cuda=True, bnb=True
    )  # past the hardware check, the tiny preset has nothing to quantise
    with pytest.raises(ValueError, match="preset 'xs' builds its LM from config"):
        train(_cfg(actions, tmp_path / "run", lora=True, load_in="4bit"))
    assert not (tmp_path / "run").exists()
    bounds = Bounds.fit(np.stack([s.target for s in _samples(4, "action", 0)]))
    with pytest.raises(ValueError, match="preset 'xs' builds its LM from config"):
        build_vla(get_preset("xs").replace(lora=get_preset("xs").lora or _lora()), bounds, load_in="8bit")


def _lora():
    from rosa.model import LoraSettings

    return LoraSettings()


def test_quantization_config_is_qlora_nf4_with_the_tower_kept():
    q = quantization_config("4bit", torch.float32, skip=("vision_tower", "multi_modal_projector"))
    assert q.load_in_4bit and q.bnb_4bit_quant_type == "nf4" and q.bnb_4bit_use_double_quant
    assert q.bnb_4bit_compute_dtype == torch.bfloat16
    assert q.llm_int8_skip_modules == ["vision_tower", "multi_modal_projector"]
    assert quantization_config("8bit", torch.bfloat16).load_in_8bit
    assert quantization_config("full", torch.float32) is None


def test_cli_memory_flags(actions, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from rosa.cli import app

    _no_gpu(monkeypatch)
    base = ["train", "--data", str(actions), "--max-steps", "1", "--batch-size", "4", "--no-progress"]
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "q"), "--lora", "--load-in", "4bit"])
    assert (
        r.exit_code == 2
        and "4-bit loading needs a CUDA GPU and bitsandbytes; this machine has none" in r.output
    )
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "q"), "--load-in", "4bit"])
    assert r.exit_code == 2 and "unless lora is set" in r.output
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "gc"), "--gradient-checkpointing"])
    assert r.exit_code == 0, r.output
    cfg = json.loads((tmp_path / "gc" / "train_config.json").read_text())
    assert cfg["config"]["gradient_checkpointing"] is True
