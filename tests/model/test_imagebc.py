import numpy as np
import torch

from rosa.model import ImageBCModel, build_imagebc, get_preset, load_model, save_model
from rosa.model.processor import ImageBCProcessor
from tests.model.helpers import INSTRUCTIONS, bounds, rows


def test_imagebc_builds_and_lowers_its_loss():
    torch.manual_seed(0)
    model, processor = build_imagebc(get_preset("imagebc"), bounds(), INSTRUCTIONS)
    assert isinstance(model, ImageBCModel) and isinstance(processor, ImageBCProcessor)
    batch = processor(rows(4))
    assert set(batch) == {"pixel_values", "input_ids", "attention_mask", "targets"}
    assert batch["targets"].shape == (4, 7) and batch["targets"][:, :6].abs().max() <= 1.0 + 1e-6
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(20):
        loss = model(**batch).loss
        assert torch.isfinite(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


def test_imagebc_normalisation_round_trips():
    _, processor = build_imagebc(get_preset("imagebc"), bounds(), INSTRUCTIONS)
    t = np.stack([r["target"] for r in rows(6)])
    u = processor.normalise(t)
    u[:, 6] = np.where(u[:, 6] > 0.5, 5.0, -5.0)  # as logits
    back = processor.denormalise(u)
    np.testing.assert_allclose(back[:, :3], t[:, :3], atol=1e-5)
    ang = np.angle(np.exp(1j * (back[:, 3:6] - t[:, 3:6])))
    np.testing.assert_allclose(ang, 0, atol=1e-5)
    np.testing.assert_array_equal(back[:, 6], t[:, 6])


def test_imagebc_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model, processor = build_imagebc(get_preset("imagebc"), bounds(), INSTRUCTIONS)
    model.eval()
    save_model(model, processor, tmp_path / "bc")
    again, proc2 = load_model(tmp_path / "bc")
    assert isinstance(again, ImageBCModel) and isinstance(proc2, ImageBCProcessor)
    batch = processor(rows(2))
    with torch.no_grad():
        torch.testing.assert_close(again(**batch).prediction, model(**batch).prediction)
