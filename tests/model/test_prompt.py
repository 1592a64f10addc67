"""PromptTemplate: both layouts, and reading one off a checkpoint's chat template (and writing one back)."""

from __future__ import annotations

import pytest

from rosa.model.prompt import PromptTemplate
from rosa.model.text import SpecialIds, add_rosa_tokens
from tests.model.helpers import save_tiny_llava

# llava-hf/llava-1.5-7b-hf's chat template, as its processor ships it.
LLAVA_15 = (
    "{% for message in messages %}{% if message['role'] != 'system' %}{{ message['role'].upper() + ': '}}"
    "{% endif %}{# Render all images first #}{% for content in message['content'] | selectattr('type', "
    "'equalto', 'image') %}{{ '<image>\n' }}{% endfor %}{# Render all text next #}{% if message['role'] != "
    "'assistant' %}{% for content in message['content'] | selectattr('type', 'equalto', 'text') %}"
    "{{ content['text'] + ' '}}{% endfor %}{% else %}{% for content in message['content'] | selectattr('type', "
    "'equalto', 'text') %}{% generation %}{{ content['text'] + ' '}}{% endgeneration %}{% endfor %}{% endif %}"
    "{% endfor %}{% if add_generation_prompt %}{{ 'ASSISTANT:' }}{% endif %}"
)
# A ChatML template that takes plain-string content (the placeholder written into the text).
CHATML = (
    "{{ '<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n' }}{% for message in messages %}"
    "{{ '<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>\n' }}{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)


@pytest.fixture(scope="module")
def tokenizer(tmp_path_factory):
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(save_tiny_llava(tmp_path_factory.mktemp("llava")))
    add_rosa_tokens(tok)
    return tok


def test_llava_15_chat_template(tokenizer):
    t = PromptTemplate.from_chat_template(tokenizer, LLAVA_15)
    assert t == PromptTemplate(
        prefix="USER: ", after_image="\n", after_instruction=" ASSISTANT:", image_first=True
    )
    assert t.render("pick it up", 2) == "USER: <image><image>\npick it up ASSISTANT:"


def test_chatml_template_with_string_content(tokenizer):
    t = PromptTemplate.from_chat_template(tokenizer, CHATML)
    assert t.image_first and t.prefix.startswith("<|im_start|>system\n") and t.prefix.endswith("user\n")
    assert t.after_image == "\n" and t.after_instruction == "<|im_end|>\n<|im_start|>assistant\n"


def test_no_or_unreadable_chat_template_gives_the_default(tokenizer):
    assert PromptTemplate.from_chat_template(tokenizer, None) == PromptTemplate()
    with pytest.warns(UserWarning, match="default prompt template"):
        assert PromptTemplate.from_chat_template(tokenizer, "{{ 'no image here' }}") == PromptTemplate()


@pytest.mark.parametrize("image_first", [False, True])
def test_a_written_chat_template_reads_back_and_tokenises_as_the_template(tokenizer, image_first):
    t = PromptTemplate(prefix="Robot: ", after_instruction=" |", after_image=" >", image_first=image_first)
    assert PromptTemplate.from_chat_template(tokenizer, t.to_chat_template(tokenizer.bos_token)) == t
    ids = SpecialIds.of(tokenizer, 256)
    prompt = t.prompt_ids(tokenizer, ids, "pick up the red cube", 3)
    assert prompt[0] == ids.bos and prompt.count(ids.image) == 3
    text = tokenizer.decode(prompt[1:])
    assert text == t.render("pick up the red cube", 3)
    images_at = prompt.index(ids.image)
    assert (images_at < len(prompt) // 2) == image_first  # the image block sits where the layout says


def test_old_template_dicts_load_as_instruction_first():
    assert (
        PromptTemplate.from_dict({"prefix": "", "after_instruction": "\n", "after_image": "\n"})
        == PromptTemplate()
    )
    t = PromptTemplate(prefix="x", image_first=True)
    assert PromptTemplate.from_dict(t.to_dict()) == t
