import torch
from safetensors.torch import load_file
from transformers import AutoTokenizer

from rosa.model import build_vla, get_preset
from rosa.model.text import IMAGE_TOKEN
from rosa.model.vocab import ordinal_code
from tests.model.helpers import INSTRUCTIONS, bounds, rows, save_tiny_qwen2


def test_pretrained_lm_keeps_its_vocabulary_and_gets_256_appended_ids(tmp_path):
    lm_dir = save_tiny_qwen2(tmp_path / "lm", with_pad=False)
    old_tok = AutoTokenizer.from_pretrained(lm_dir)
    old_vocab = old_tok.get_vocab()
    old_emb = load_file(str(lm_dir / "model.safetensors"))
    old_rows = old_emb["model.embed_tokens.weight"].shape[0]
    assert old_rows < len(old_tok) + 258  # the new tokens do not fit: the matrix must grow

    model, processor = build_vla(get_preset("xs").replace(lm_id=str(lm_dir)), bounds())
    tok = processor.tokenizer
    vocab = tok.get_vocab()
    # Every old token keeps its id, and encodes text exactly as before.
    assert all(vocab[t] == i for t, i in old_vocab.items())
    text = "the quick brown fox"
    assert (
        tok(text, add_special_tokens=False)["input_ids"]
        == old_tok(text, add_special_tokens=False)["input_ids"]
    )
    ids = processor.ids
    n_old = len(old_tok)
    assert sorted(ids.actions.tolist()) == ids.actions.tolist()
    assert min(ids.actions) >= n_old and ids.image >= n_old and ids.pad >= n_old  # no pad before: one added
    assert len(tok) == n_old + 256 + 2  # <image>, 256 actions, <pad>
    emb = model.get_input_embeddings().weight
    assert emb.shape[0] >= len(tok) and model.config.text_config.vocab_size == emb.shape[0]
    # Old rows are untouched (input and untied output embeddings); new rows start at the old mean (+ the
    # ordinal code of the bin index at the old rows' spread, by default).
    old_in = old_emb["model.embed_tokens.weight"][:n_old]
    torch.testing.assert_close(emb[:n_old], old_in)
    torch.testing.assert_close(model.lm_head.weight[:n_old], old_emb["lm_head.weight"][:n_old])
    torch.testing.assert_close(emb[ids.image], old_in.mean(0))
    code = ordinal_code(256, emb.shape[1]) * old_in.std()
    torch.testing.assert_close(emb[ids.actions], old_in.mean(0) + code)
    assert torch.isfinite(model(**processor(rows(2))).loss)
    plain, p2 = build_vla(get_preset("xs").replace(lm_id=str(lm_dir), action_embedding_init="mean"), bounds())
    torch.testing.assert_close(plain.get_input_embeddings().weight[p2.ids.actions[7]], old_in.mean(0))


def test_ordinal_action_embeddings_make_neighbouring_bins_similar():
    code = ordinal_code(256, 64)
    assert torch.allclose(code.pow(2).mean(), torch.tensor(1.0), atol=1e-3)
    sim = code @ code.T
    assert (sim.diagonal() >= sim.max(1).values - 1e-4).all()  # each bin is most similar to itself
    assert sim[100, 101] > sim[100, 103] > 2 * sim[100, 200].abs()
    model, processor = build_vla(get_preset("xs"), bounds(), INSTRUCTIONS)
    rows_ = model.get_input_embeddings().weight[processor.ids.actions]
    torch.testing.assert_close(rows_ / rows_.std(), code_of(rows_.shape[1]) / code_of(rows_.shape[1]).std())


def code_of(dim: int) -> torch.Tensor:
    return ordinal_code(256, dim)


def test_pretrained_lm_with_padded_embeddings_is_not_shrunk(tmp_path):
    lm_dir = save_tiny_qwen2(tmp_path / "lm")
    rows_before = load_file(str(lm_dir / "model.safetensors"))["model.embed_tokens.weight"].shape[0]
    model, processor = build_vla(get_preset("xs").replace(lm_id=str(lm_dir)), bounds())
    assert model.get_input_embeddings().weight.shape[0] >= max(rows_before, len(processor.tokenizer))
    assert IMAGE_TOKEN in processor.tokenizer.get_vocab()
