import numpy as np
import pytest
import torch

from rosa.core import Policy
from rosa.model import build_imagebc, build_vla, get_preset, save_model
from rosa.policy import ImageBCPolicy, VLAPolicy, load_policy
from tests.model.helpers import INSTRUCTIONS, bounds, perturb, rows


@pytest.fixture(scope="module")
def vla():
    torch.manual_seed(0)
    return build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)


def _valid(actions: np.ndarray, b) -> None:
    assert actions.dtype == np.float32 and np.isfinite(actions).all()
    u = b.unwrap(actions.astype(np.float64))
    eps = 1e-5
    assert (u[..., :6] >= np.asarray(b.low[:6]) - eps).all() and (
        u[..., :6] <= np.asarray(b.high[:6]) + eps
    ).all()
    assert set(np.unique(actions[..., 6])) <= {0.0, 1.0}
    assert (actions[..., 3:6] >= -np.pi).all() and (actions[..., 3:6] < np.pi).all()


def _reference_bins(model, processor, images, instructions) -> np.ndarray:
    """Masked greedy decoding without any KV cache: full forward on the growing sequence, one row at a time."""
    aid = torch.as_tensor(processor.ids.actions)
    out = []
    for im, s in zip(images, instructions, strict=True):
        b = processor.encode_prompts([im], [s])
        ids, bins = b["input_ids"], []
        for _ in range(7):
            with torch.no_grad():
                logits = model(input_ids=ids, pixel_values=b["pixel_values"]).logits[0, -1]
            masked = torch.full_like(logits, -torch.inf)
            masked[aid] = logits[aid]
            tok = int(masked.argmax())
            bins.append(int((aid == tok).nonzero()))
            ids = torch.cat([ids, torch.tensor([[tok]])], dim=1)
        out.append(bins)
    return np.array(out)


def test_random_weights_give_valid_actions_single_and_batched(vla):
    model, processor = vla
    policy = VLAPolicy(model, processor)
    assert isinstance(policy, Policy)
    rs = rows(5, size=80)
    a = policy.predict(rs[0]["image"], rs[0]["instruction"])
    assert a.shape == (7,)
    _valid(a, processor.bounds)
    batch = policy.predict([r["image"] for r in rs], [r["instruction"] for r in rs])
    assert batch.shape == (5, 7)
    _valid(batch, processor.bounds)
    np.testing.assert_array_equal(batch[0], a)


def _perturbed(lean: bool, preset: str = "xs"):
    """A VLA with non-trivial weights, its policy, and 4 prompts of different lengths (a left-padded batch)."""
    torch.manual_seed(0)
    model, processor = build_vla(get_preset(preset), bounds(), INSTRUCTIONS)
    perturb(model, std=0.3)
    model.eval()
    policy = VLAPolicy(model, processor, lean=lean)
    assert policy.lean is lean
    rs = rows(4)
    return model, processor, policy, [r["image"] for r in rs], [r["instruction"] for r in rs]


# The patch-token LLaVA (the paper's architecture) decodes through the same policy as the keypoint model.
@pytest.mark.parametrize(("lean", "preset"), [(True, "xs"), (False, "xs"), (True, "xs-vit")])
def test_constrained_kv_decoding_equals_masked_greedy_reference(lean, preset):
    model, processor, policy, images, instructions = _perturbed(lean, preset)
    got = policy.predict_bins(images, instructions)
    ref = _reference_bins(model, processor, images, instructions)
    assert len({tuple(r) for r in ref}) > 1 and len(set(ref.ravel())) > 3  # the check is not vacuous
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("lean", [True, False])
def test_answer_distribution_follows_the_greedy_path_or_the_fed_tokens(lean):
    model, processor, policy, images, instructions = _perturbed(lean)
    greedy = policy.predict_bins(images, instructions)
    bins, probs = policy.answer_distribution(images, instructions)
    np.testing.assert_array_equal(bins, greedy)
    assert probs.shape == (4, 7, processor.bins)
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(probs.argmax(-1), greedy)
    # Feeding the greedy tokens is the greedy path; feeding others changes every position after the first.
    _, same = policy.answer_distribution(images, instructions, fed_bins=greedy)
    np.testing.assert_allclose(same, probs, atol=1e-6)
    other = (greedy + 97) % processor.bins
    _, fed = policy.answer_distribution(images, instructions, fed_bins=other)
    np.testing.assert_allclose(fed[:, 0], probs[:, 0], atol=1e-6)
    assert np.abs(fed[:, 1:] - probs[:, 1:]).max() > 1e-3
    # ...and matches the cache-free reference given the same tokens.
    aid = torch.as_tensor(processor.ids.actions)
    b = processor.encode_prompts(images[:1], instructions[:1])
    ids = torch.cat([b["input_ids"], aid[torch.as_tensor(other[:1, :6])]], dim=1)
    with torch.no_grad():
        last = model(input_ids=ids, pixel_values=b["pixel_values"]).logits[0, -1, aid]
    np.testing.assert_allclose(fed[0, 6], torch.softmax(last, -1).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="fed_bins"):
        policy.answer_distribution(images, instructions, fed_bins=greedy[:2])


def test_policy_sees_weights_updated_in_place(vla):
    torch.manual_seed(1)
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    model.train()
    policy = VLAPolicy(model, processor)
    r = rows(1)[0]
    policy.predict_bins([r["image"]], [r["instruction"]])
    assert model.training  # a live model being trained is left in train mode
    perturb(model, std=0.3, seed=3)  # in place, as an optimiser step would
    np.testing.assert_array_equal(
        policy.predict_bins([r["image"]], [r["instruction"]]),
        _reference_bins(model.eval(), processor, [r["image"]], [r["instruction"]]),
    )


def test_load_policy_takes_a_run_directory(vla, tmp_path):
    model, processor = vla
    run = tmp_path / "run"
    for step in (5, 100):
        save_model(model, processor, run / f"checkpoint-{step}")
    policy = load_policy(run)
    assert isinstance(policy, VLAPolicy)
    r = rows(1)[0]
    np.testing.assert_array_equal(
        policy.predict(r["image"], r["instruction"]),
        VLAPolicy(model, processor).predict(r["image"], r["instruction"]),
    )
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        load_policy(tmp_path)
    with pytest.raises(ValueError, match="is a VLA checkpoint"):
        ImageBCPolicy.from_pretrained(run)


def test_a_patch_token_run_loads_as_a_policy(tmp_path):
    model, processor, policy, images, instructions = _perturbed(True, "xs-vit")
    save_model(model, processor, tmp_path / "run" / "final")
    loaded = load_policy(tmp_path / "run")
    got = loaded.predict(images, instructions)
    _valid(got, processor.bounds)
    np.testing.assert_array_equal(got, policy.predict(images, instructions))


def test_imagebc_policy(tmp_path):
    torch.manual_seed(0)
    model, processor = build_imagebc(get_preset("imagebc"), bounds(), INSTRUCTIONS)
    perturb(model, std=0.5)
    save_model(model, processor, tmp_path / "bc")
    policy = load_policy(tmp_path / "bc")
    assert isinstance(policy, ImageBCPolicy) and isinstance(policy, Policy)
    rs = rows(6, size=64)
    a = policy.predict(rs[0]["image"], rs[0]["instruction"])
    assert a.shape == (7,)
    batch = policy.predict([r["image"] for r in rs], [r["instruction"] for r in rs])
    assert batch.shape == (6, 7)
    _valid(batch, processor.bounds)
    np.testing.assert_allclose(batch[0], a, atol=1e-5)
    with pytest.raises(ValueError, match="is an Image-BC checkpoint"):
        VLAPolicy.from_pretrained(tmp_path / "bc")


def test_bad_policy_input(vla):
    policy = VLAPolicy(*vla)
    img = rows(1)[0]["image"]
    with pytest.raises(ValueError, match="images"):
        policy.predict([img, img], ["a"])
    with pytest.raises(ValueError, match="image"):
        policy.predict([img], "a")


def test_lora_model_decodes_with_its_adapters():
    from rosa.model import LoraSettings

    torch.manual_seed(0)
    model, processor = build_vla(
        get_preset("xs").replace(lora=LoraSettings(r=4, dropout=0.0)), bounds(), INSTRUCTIONS
    )
    perturb(model, std=0.3)  # adapters included: the LoRA delta is far from zero
    policy = VLAPolicy(model, processor)
    assert not policy.lean  # wrapped projections take the generic loop
    rs = rows(2)
    images, instructions = [r["image"] for r in rs], [r["instruction"] for r in rs]
    np.testing.assert_array_equal(
        policy.predict_bins(images, instructions),
        _reference_bins(model.eval(), processor, images, instructions),
    )
