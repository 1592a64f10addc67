"""The frozen-tower feature cache: the same features and the same training run as without it, each image computed
once, and never attached where it would not be exact."""

from __future__ import annotations

import json

import numpy as np
import torch

from rosa.model import build_vla, get_preset
from rosa.train import FINAL_DIR, train
from rosa.train.tower_cache import TowerCache, attach_tower_cache
from tests.model.helpers import INSTRUCTIONS, bounds, rows
from tests.train.test_loop import _cfg, _metrics, _weights, datasets_dir  # noqa: F401  (the fixture)


def _frozen_vla():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs").replace(freeze_vision=True), bounds(), INSTRUCTIONS)
    return model.eval(), processor


def _logits(model, processor, batch: list[dict]) -> torch.Tensor:
    inputs = {k: v for k, v in processor(batch).items() if k != "labels"}
    with torch.no_grad():
        return model(**inputs).logits


def test_cached_features_equal_the_towers_and_each_image_is_computed_once():
    model, processor = _frozen_vla()
    tower = model.model.vision_tower
    a, b, c = rows(3)
    first, second = [a, b, a], [b, c, a]  # a twice in one batch
    want1, want2 = _logits(model, processor, first), _logits(model, processor, second)
    cache = attach_tower_cache(model)
    assert isinstance(cache, TowerCache)
    got1 = _logits(model, processor, first)
    assert (cache.misses, cache.hits) == (2, 1)  # a and b computed; the second a read back
    got2 = _logits(model, processor, second)
    assert (cache.misses, cache.hits) == (3, 3)  # only c is new
    torch.testing.assert_close(got1, want1)
    torch.testing.assert_close(got2, want2)
    assert cache.summary()["images"] == 3
    cache.detach()
    assert "forward" not in tower.__dict__ and not cache.store
    # The tower's own forward again: changing its weights changes the output (a cache would not notice).
    with torch.no_grad():
        next(tower.parameters()).add_(1.0)
    assert not torch.allclose(_logits(model, processor, first), want1)


def test_cache_stops_storing_past_its_byte_budget():
    model, processor = _frozen_vla()
    batch = rows(2)
    want = _logits(model, processor, batch)
    cache = attach_tower_cache(model, max_bytes=1)
    assert cache is not None
    torch.testing.assert_close(_logits(model, processor, batch), want)
    torch.testing.assert_close(_logits(model, processor, batch), want)
    assert cache.summary() == {"images": 0, "hits": 0, "misses": 4, "bytes": 0}


def test_not_attached_where_it_would_not_be_exact():
    torch.manual_seed(0)
    trainable, _ = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    assert attach_tower_cache(trainable) is None  # the tower trains
    model, _ = _frozen_vla()
    model.model.vision_tower.mlp.append(torch.nn.Dropout(0.1))
    assert attach_tower_cache(model) is None  # dropout inside the tower draws at random
    assert attach_tower_cache(torch.nn.Linear(2, 2)) is None  # no LLaVA (e.g. Image-BC)


def test_a_frozen_tower_run_is_the_same_with_and_without_the_cache(datasets_dir, tmp_path, monkeypatch):  # noqa: F811
    frozen = {"freeze_vision": True}
    cached = train(_cfg(datasets_dir, tmp_path / "cached", extra=frozen))
    monkeypatch.setattr("rosa.train.loop.attach_tower_cache", lambda model: None)
    plain = train(_cfg(datasets_dir, tmp_path / "plain", extra=frozen))
    resolved = [json.loads((r / "train_config.json").read_text())["resolved"] for r in (cached, plain)]
    assert [r["tower_cache"] for r in resolved] == [True, False]

    def losses(run):
        return [r["loss"] for r in _metrics(run) if "loss" in r and "event" not in r]

    np.testing.assert_allclose(losses(cached), losses(plain), rtol=1e-5)
    assert len(losses(cached)) >= 4
    w_cached, w_plain = _weights(cached / FINAL_DIR), _weights(plain / FINAL_DIR)
    assert w_cached.keys() == w_plain.keys()
    for k in w_plain:
        torch.testing.assert_close(w_cached[k], w_plain[k], rtol=1e-4, atol=1e-6)
