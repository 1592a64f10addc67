"""Learnability: the keypoint tower must make predictions depend on *where* an object is.

Four grey-noise images with a 6-px red square at different places, each with its own target. A model that
ignores the image can only predict the mean (error = the spread of the targets); one whose tower localises
the square fits all four. The Image-BC path (tower + MLP head) is the fastest one that exercises the tower.
"""

import numpy as np
import torch

from rosa.core import Bounds
from rosa.model import build_model, get_preset

_PLACES = [(10, 10), (70, 20), (30, 60), (75, 80)]  # (row, col) of the square's corner, 96 px images


def _square_rows() -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for r, c in _PLACES:
        img = np.clip(rng.normal(128, 30, (96, 96, 3)), 0, 255).astype(np.uint8)
        img[r : r + 6, c : c + 6] = (220, 30, 30)
        t = np.zeros(7, np.float32)
        t[0] = 0.4 + ((c + 3) / 96 - 0.5) * 0.4  # x from the column, y from the row: 0.4 m across the image
        t[1] = ((r + 3) / 96 - 0.5) * 0.4
        t[2], t[6] = 0.1, 1.0
        rows.append({"image": img, "instruction": "pick up the red cube", "target": t})
    return rows


def _bounds() -> Bounds:
    return Bounds((0.2, -0.2, 0.0, -0.1, -0.1, -0.1, 0.0), (0.6, 0.2, 0.2, 0.1, 0.1, 0.1, 1.0))


def test_tower_tokens_depend_on_the_image_and_get_gradients():
    torch.manual_seed(0)
    model, proc = build_model(get_preset("imagebc"), _bounds(), ["pick up the red cube"])
    batch = proc(_square_rows())
    tokens = model.vision(batch["pixel_values"]).last_hidden_state
    # Across-image spread of the tokens is a sizeable part of their total spread (not a constant + noise).
    assert tokens.std(0).mean() > 0.1 * tokens.std()
    model(**batch).loss.backward()
    first = model.vision.blocks[0].conv.weight.grad
    assert first is not None and float(first.norm()) > 0


def test_imagebc_localises_four_squares():
    torch.manual_seed(0)
    model, proc = build_model(get_preset("imagebc"), _bounds(), ["pick up the red cube"])
    rows = _square_rows()
    batch = proc(rows)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.0)
    model.train()
    for _ in range(150):
        loss = model(**batch).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = proc.denormalise(
            model(**{k: v for k, v in batch.items() if k != "targets"}).prediction.numpy()
        )
    t = np.stack([r["target"] for r in rows])
    err = np.linalg.norm(pred[:, :2] - t[:, :2], axis=1)
    prior = np.linalg.norm(t[:, :2] - t[:, :2].mean(0), axis=1)
    assert err.max() < 0.25 * prior.min(), (err, prior)
