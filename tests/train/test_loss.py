"""rosa.train.loss: the answer loss, one-hot (the paper's) and with soft bin targets."""

import pytest
import torch

import rosa  # noqa: F401
from rosa.model import build_vla, get_preset
from rosa.train import TrainConfig
from rosa.train.adapters import ModelAdapter
from rosa.train.loss import answer_loss, jitter_pose_inputs, soft_bin_targets
from tests.model.helpers import INSTRUCTIONS, bounds, rows


def test_one_hot_answer_loss_is_llavas_own_loss():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    batch = processor(rows(3))
    ids = torch.as_tensor(processor.ids.actions)
    with torch.no_grad():
        ref = model(**batch).loss
        out = model(**{k: v for k, v in batch.items() if k != "labels"})
    torch.testing.assert_close(answer_loss(out.logits, batch["labels"], ids, 0.0), ref)


def test_soft_targets_are_gaussians_over_the_bins_truncated_at_the_ends():
    q = soft_bin_targets(torch.tensor([100, 0, 255]), 256, 4.0)
    torch.testing.assert_close(q.sum(-1), torch.ones(3))
    assert q.argmax(-1).tolist() == [100, 0, 255]
    torch.testing.assert_close(q[0, 96], q[0, 104])  # symmetric
    assert q[0, 100] > q[0, 104] > q[0, 112] > 0
    assert q[1, 0] > q[0, 100]  # the truncated end holds the mass that would fall off it


def _logits_peaked_at(col: int, vocab: int = 300) -> torch.Tensor:
    lg = torch.zeros(1, 3, vocab)
    lg[0, 1, col] = 8.0  # position 1 predicts token 2
    return lg


def test_soft_targets_score_a_near_miss_better_than_a_far_one_and_one_hot_does_not():
    ids = torch.arange(10, 266)  # 256 bin tokens at vocabulary ids 10..265
    labels = torch.tensor([[-100, -100, 10 + 120]])  # the answer token is bin 120
    near, far = _logits_peaked_at(10 + 122), _logits_peaked_at(10 + 200)
    soft_near, soft_far = (answer_loss(x, labels, ids, 4.0) for x in (near, far))
    hard_near, hard_far = (answer_loss(x, labels, ids, 0.0) for x in (near, far))
    assert soft_near < soft_far - 0.5
    torch.testing.assert_close(hard_near, hard_far)
    # A non-bin label (<eos>) keeps its one-hot target whatever sigma is.
    eos = torch.tensor([[-100, -100, 3]])
    torch.testing.assert_close(answer_loss(near, eos, ids, 4.0), answer_loss(near, eos, ids, 0.0))


def test_bin_sigma_defaults_to_the_papers_one_hot_and_is_checked(tmp_path):
    assert TrainConfig(data=("d",), out=str(tmp_path)).bin_sigma == 0.0
    with pytest.raises(ValueError, match="bin_sigma"):
        TrainConfig(data=("d",), out="o", bin_sigma=-1.0)
    with pytest.raises(ValueError, match="bin_sigma"):
        TrainConfig(data=("d",), out="o", model="imagebc", preset="imagebc", bin_sigma=2.0)


def test_the_adapters_soft_loss_trains_and_matches_the_module():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    batch = processor(rows(4))
    soft = ModelAdapter().loss_fn(processor, 4.0)
    hard = ModelAdapter().loss_fn(processor, 0.0)
    with torch.no_grad():
        assert not torch.allclose(soft(model, batch), hard(model, batch))
        torch.testing.assert_close(hard(model, batch), model(**batch).loss)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        loss = soft(model, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_the_gripper_token_keeps_a_one_hot_target():
    ids = torch.arange(10, 266)
    answer = [10 + b for b in (100, 110, 120, 130, 140, 150, 255)] + [3]  # 6 pose bins, gripper, <eos>
    labels = torch.tensor([[-100, *answer]])
    grip_pos = 6  # logits at position t predict label t + 1: the gripper label is at index 7

    def loss(col: int, pos: int, sigma: float) -> torch.Tensor:
        lg = torch.zeros(1, len(answer) + 1, 300)
        lg[0, pos, col] = 8.0
        return answer_loss(lg, labels, ids, sigma)

    # At the gripper, a bin just below 255 is as wrong as any other: soft and one-hot change alike.
    d_soft = loss(10 + 250, grip_pos, 4.0) - loss(10 + 100, grip_pos, 4.0)
    d_hard = loss(10 + 250, grip_pos, 0.0) - loss(10 + 100, grip_pos, 0.0)
    torch.testing.assert_close(d_soft, d_hard)
    torch.testing.assert_close(d_hard, torch.tensor(0.0))
    # At a pose token (x, label bin 100) the same near miss is rewarded.
    assert loss(10 + 102, 0, 4.0) < loss(10 + 200, 0, 4.0) - 0.05


def test_token_noise_moves_only_the_teacher_forced_pose_tokens():
    ids = torch.arange(10, 266)
    answer = [10 + b for b in (100, 110, 120, 130, 0, 255, 255)] + [3]  # 6 pose bins, gripper, <eos>
    input_ids = torch.tensor([[5, 6, *answer]] * 64)
    labels = torch.tensor([[-100, -100, *answer]] * 64)
    gen = torch.Generator().manual_seed(0)
    out = jitter_pose_inputs(input_ids, labels, ids, 8.0, gen)
    assert torch.equal(out[:, :2], input_ids[:, :2])  # the prompt
    assert torch.equal(out[:, 8:], input_ids[:, 8:])  # the gripper token and <eos>
    moved = out[:, 2:8] - 10
    assert ((moved >= 0) & (moved <= 255)).all()  # still bin tokens, clamped at both ends
    assert (moved[:, :4] != input_ids[:, 2:6] - 10).float().mean() > 0.8
    assert 4.0 < (moved[:, :4] - (input_ids[:, 2:6] - 10)).float().std() < 12.0
    assert moved[:, 4].min() == 0 and moved[:, 5].max() == 255
    assert torch.equal(labels[:, 2:], input_ids[:, 2:])  # labels are not touched
    assert torch.equal(jitter_pose_inputs(input_ids, labels, ids, 1e-9, gen), input_ids)


def test_the_adapter_feeds_noisy_pose_tokens_but_scores_the_true_labels():
    torch.manual_seed(0)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    batch = processor(rows(4))
    clean = ModelAdapter().loss_fn(processor, 0.0)
    noisy = ModelAdapter().loss_fn(processor, 0.0, token_noise=16.0)
    with torch.no_grad():
        ref = clean(model, batch)
        torch.manual_seed(1)
        a = noisy(model, batch)
        torch.manual_seed(1)
        b = noisy(model, batch)
    assert not torch.allclose(a, ref)
    torch.testing.assert_close(a, b)
    # On the processor's real batches the moved tokens are the answers' 6 pose tokens, nowhere else.
    ids = torch.as_tensor(processor.ids.actions)
    moved = jitter_pose_inputs(batch["input_ids"], batch["labels"], ids, 1000.0) != batch["input_ids"]
    answer = batch["labels"] != -100
    assert not (moved & ~answer).any()
    assert (moved.sum(1) >= 4).all() and (
        moved.sum(1) <= 6
    ).all()  # the noise comes from torch's (checkpointed) RNG
    with pytest.raises(ValueError, match="token_noise"):
        TrainConfig(data=("d",), out="o", token_noise=-1.0)


# --------------------------------------------------------------------------- TCP heatmap
def test_tcp_pixels_project_through_the_camera_into_grid_coordinates():
    import numpy as np

    from rosa.train.loss import tcp_pixels

    # A pinhole 100 px camera looking along +z: u = 50 + 100 x / z, v = 50 + 100 y / z.
    cam = np.array([[100.0, 0, 50, 0], [0, 100.0, 50, 0], [0, 0, 1, 0]])
    uv = tcp_pixels(np.array([[0, 0, 1, 0, 0, 0, 1], [0.25, -0.5, 1, 0, 0, 0, 0]]), cam, 100)
    np.testing.assert_allclose(uv, [[0.0, 0.0], [0.5, -1.0]], atol=1e-6)


def test_heatmap_loss_is_lowest_for_logits_peaked_at_the_label_and_ignores_invalid_rows():
    from rosa.model.tower import coordinate_grid
    from rosa.train.loss import heatmap_loss

    grid = coordinate_grid(8, 8, torch.device("cpu"), torch.float32)
    uv = grid[:, 2, 5][None]  # the centre of row 2, column 5

    def bump(row: int, col: int) -> torch.Tensor:  # log of a 1-cell Gaussian at (row, col)
        d2 = ((grid - grid[:, row, col, None, None]) ** 2).sum(0) / (2 / 8) ** 2
        return (-0.5 * d2)[None]

    near, far = bump(2, 5), bump(6, 1)
    valid = torch.tensor([True])
    assert (
        heatmap_loss(near, uv, valid)
        < heatmap_loss(torch.zeros(1, 8, 8), uv, valid)
        < heatmap_loss(far, uv, valid)
    )
    logits = torch.randn(1, 8, 8, requires_grad=True)
    masked = heatmap_loss(logits, uv, torch.tensor([False]))
    assert masked.item() == 0.0
    masked.backward()  # still part of the graph


def test_with_tcp_heatmap_adds_the_weighted_loss_and_hides_the_labels_from_the_model():
    from rosa.model import ImageBCConfig, ImageBCModel, KeypointVisionConfig
    from rosa.train.loss import heatmap_loss, with_tcp_heatmap

    torch.manual_seed(0)
    vc = KeypointVisionConfig(
        image_size=32,
        channels=[8],
        strides=[2],
        num_keypoints=2,
        hidden_size=16,
        fovea_tokens=1,
        input_size=48,
    )
    model = ImageBCModel(ImageBCConfig(vision_config=vc.to_dict(), vocab_size=10, text_hidden_size=8))
    seen = {}

    def base(m, batch):
        seen.update(batch)
        return m(**batch).loss

    batch = {
        "pixel_values": torch.randn(2, 3, 48, 48),
        "input_ids": torch.ones(2, 3, dtype=torch.long),
        "targets": torch.zeros(2, 7),
        "tcp_uv": torch.tensor([[0.1, -0.2], [0.5, 0.5]]),
        "tcp_valid": torch.tensor([True, False]),
    }
    total = with_tcp_heatmap(base, 0.5)(model, batch)
    assert "tcp_uv" not in seen and "tcp_valid" not in seen
    assert model.vision.last_fovea_logits is None  # read and let go: no graph outlives the step
    main = model(**{k: v for k, v in batch.items() if not k.startswith("tcp_")})
    hm = heatmap_loss(model.vision.last_fovea_logits, batch["tcp_uv"], batch["tcp_valid"])
    torch.testing.assert_close(total, main.loss + 0.5 * hm)
