from rosa.model.text import (
    SpecialIds,
    action_token_strings,
    build_tiny_tokenizer,
    instruction_corpus,
)
from tests.model.helpers import INSTRUCTIONS


def test_tiny_tokenizer_handles_unseen_words_without_unk():
    tok = build_tiny_tokenizer(instruction_corpus(INSTRUCTIONS))
    text = "grab the zebra-striped quokka, 3 cm left!"
    ids = tok(text, add_special_tokens=False)["input_ids"]
    assert tok.unk_token_id is None or tok.unk_token_id not in ids
    assert tok.decode(ids) == text
    # Seen words are whole tokens.
    assert len(tok("pick up the red cube", add_special_tokens=False)["input_ids"]) == 5


def test_action_tokens_are_single_distinct_ids():
    tok = build_tiny_tokenizer(instruction_corpus(INSTRUCTIONS))
    ids = SpecialIds.of(tok, 256)
    assert len(set(ids.actions.tolist())) == 256
    assert (
        tok("".join(action_token_strings(256)), add_special_tokens=False)["input_ids"] == ids.actions.tolist()
    )
    assert ids.image not in ids.actions and ids.bos is not None
