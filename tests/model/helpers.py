"""Shared test data for the model and policy tests: Bounds, rows, tiny "pretrained" checkpoints on disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from rosa.core import STATE_INSTRUCTION, Bounds

INSTRUCTIONS = ["pick up the red cube", "push the green button", "place the blue block on the plate"]


def targets(n: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.zeros((n, 7), dtype=np.float32)
    t[:, 0] = rng.uniform(0.2, 0.6, n)
    t[:, 1] = rng.uniform(-0.3, 0.3, n)
    t[:, 2] = rng.uniform(0.0, 0.4, n)
    t[:, 3:5] = rng.uniform(-0.3, 0.3, (n, 2))
    t[:, 5] = rng.uniform(2.8, 3.6, n)  # yaw across the +-pi seam
    t[:, 5] = (t[:, 5] + np.pi) % (2 * np.pi) - np.pi
    t[:, 6] = rng.integers(0, 2, n)
    return t


def bounds() -> Bounds:
    return Bounds.fit(targets())


def rows(n: int = 4, size: int = 96, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    t = targets(n, seed + 1)
    out = []
    for i in range(n):
        instruction = STATE_INSTRUCTION if i % 4 == 3 else INSTRUCTIONS[i % len(INSTRUCTIONS)]
        out.append(
            {
                "image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                "instruction": instruction,
                "target": t[i],
                "kind": "state" if i % 4 == 3 else "action",
            }
        )
    return out


def perturb(model: torch.nn.Module, std: float = 0.3, seed: int = 0) -> None:
    """Large random weights, so greedy decoding emits varied tokens (a fresh init decodes one token 7 times)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            if p.ndim >= 2:
                p.copy_(torch.randn(p.shape, generator=g) * std)


# The tiny checkpoints' decoder and vision encoder sizes.
TINY_TEXT = dict(
    hidden_size=64,
    intermediate_size=128,
    num_hidden_layers=2,
    num_attention_heads=4,
    num_key_value_heads=2,
    tie_word_embeddings=False,
)
TINY_VISION = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)


def _padded_vocab(tokenizer) -> int:
    """The embedding rows of a hub-like checkpoint: padded beyond the tokenizer to a multiple of 64."""
    return (len(tokenizer) + 63) // 64 * 64


def save_tiny_qwen2(directory: Path, with_pad: bool = True) -> Path:
    """A tiny Qwen2 causal LM with its own (non-rosa) BPE tokenizer, saved like a hub checkpoint."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast, Qwen2Config, Qwen2ForCausalLM

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    specials = ["<|endoftext|>", "<|im_end|>"]
    trainer = trainers.BpeTrainer(
        vocab_size=400,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(
        ["the quick brown fox jumps over the lazy dog", *INSTRUCTIONS] * 3, trainer=trainer
    )
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>" if with_pad else None
    )
    torch.manual_seed(0)
    # Like Qwen2.5, the embedding matrix is padded beyond the tokenizer.
    lm = Qwen2ForCausalLM(Qwen2Config(vocab_size=_padded_vocab(fast), **TINY_TEXT))
    lm.save_pretrained(directory)
    fast.save_pretrained(directory)
    return directory


def save_tiny_clip(directory: Path, image_size: int = 64, full: bool = False) -> Path:
    """A tiny CLIP vision tower (or a whole dual-encoder CLIPModel when ``full``) saved like a hub checkpoint."""
    import json

    from transformers import CLIPConfig, CLIPModel, CLIPVisionConfig, CLIPVisionModel

    torch.manual_seed(1)
    vc = dict(
        image_size=image_size,
        patch_size=16,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
    )
    if full:
        CLIPModel(
            CLIPConfig(
                vision_config=vc,
                text_config=dict(
                    hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2
                ),
            )
        ).save_pretrained(directory)
    else:
        CLIPVisionModel(CLIPVisionConfig(**vc)).save_pretrained(directory)
    (directory / "preprocessor_config.json").write_text(
        json.dumps({"image_mean": [0.1, 0.2, 0.3], "image_std": [0.4, 0.5, 0.6], "crop_size": image_size})
    )
    return directory


def _tiny_bpe(specials: list[str], words: list[str]):
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=400,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(words * 3, trainer=trainer)
    return tok


LLAVA_CHAT_TEMPLATE = (
    "{% for message in messages %}{% if message['role'] == 'user' %}USER: "
    "{% for c in message['content'] %}{% if c['type'] == 'image' %}<image>\n"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}{% endfor %} {% endif %}{% endfor %}"
    "{% if add_generation_prompt %}ASSISTANT:{% endif %}"
)


def save_tiny_llava(
    directory: Path,
    text: str = "llama",
    image_size: int = 32,
    mean: float = 0.5,
    legacy_processor_file: bool = False,
) -> Path:
    """A tiny random llava-hf style checkpoint (CLIP tower + Llama or Qwen2 LM, LlavaProcessor with a chat
    template) written by ``save_pretrained``, as a hub download would hold it. ``legacy_processor_file``: the
    image processor alone in preprocessor_config.json (transformers 4), not transformers 5's
    processor_config.json."""
    import json

    from tokenizers import processors
    from transformers import (
        CLIPImageProcessorPil,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
        PreTrainedTokenizerFast,
        Qwen2Config,
    )

    words = ["USER: ASSISTANT: the quick brown fox", *INSTRUCTIONS]
    if text == "llama":
        tok = _tiny_bpe(["<unk>", "<s>", "</s>", "<image>"], words)
        # Like Llama's tokenizer: <s> is added in front of every encoded text.
        tok.post_processor = processors.TemplateProcessing(single="<s> $A", special_tokens=[("<s>", 1)])
        fast = PreTrainedTokenizerFast(
            tokenizer_object=tok, bos_token="<s>", eos_token="</s>", unk_token="<unk>"
        )
        text_config = LlamaConfig
    elif text == "qwen2":
        tok = _tiny_bpe(["<|endoftext|>", "<|im_end|>", "<image>"], words)
        fast = PreTrainedTokenizerFast(
            tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>"
        )
        text_config = Qwen2Config
    else:
        raise ValueError(f"save_tiny_llava: text must be 'llama' or 'qwen2', got {text!r}")
    torch.manual_seed(2)
    patch = 8
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(image_size=image_size, patch_size=patch, **TINY_VISION),
        text_config=text_config(vocab_size=_padded_vocab(fast), **TINY_TEXT),
        image_token_index=fast.convert_tokens_to_ids("<image>"),
        image_seq_length=(image_size // patch) ** 2,
        vision_feature_layer=-2,
        vision_feature_select_strategy="default",
    )
    LlavaForConditionalGeneration(config).save_pretrained(directory)
    image_processor = CLIPImageProcessorPil(
        size={"shortest_edge": image_size},
        crop_size={"height": image_size, "width": image_size},
        image_mean=[mean] * 3,
        image_std=[0.25] * 3,
    )
    processor = LlavaProcessor(
        image_processor=image_processor,
        tokenizer=fast,
        patch_size=patch,
        vision_feature_select_strategy="default",
        chat_template=LLAVA_CHAT_TEMPLATE,
        num_additional_image_tokens=1,
    )
    processor.save_pretrained(directory)
    if legacy_processor_file:
        nested = json.loads((directory / "processor_config.json").read_text())["image_processor"]
        (directory / "processor_config.json").unlink()
        (directory / "preprocessor_config.json").write_text(json.dumps(nested))
    return directory


IDEFICS3_CHAT_TEMPLATE = (
    "<|im_start|>{% for message in messages %}{{ message['role'] | capitalize }}"
    "{% if message['content'][0]['type'] == 'image' %}{{ ':' }}{% else %}{{ ': ' }}{% endif %}"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %}{{ line['text'] }}"
    "{% elif line['type'] == 'image' %}{{ '<image>' }}{% endif %}{% endfor %}<end_of_utterance>\n{% endfor %}"
    "{% if add_generation_prompt %}{{ 'Assistant:' }}{% endif %}"
)


def save_tiny_idefics3(
    directory: Path, image_size: int = 32, mean: float = 0.5, std: float = 0.25, splitting: bool = True
) -> Path:
    """A tiny random Idefics3 checkpoint (SigLIP encoder, pixel-shuffle connector, Llama LM, Idefics3Processor
    with SmolVLM's chat template) written by ``save_pretrained``, as a hub download would hold it. ``splitting``:
    the processor splits large images into tiles, as the released checkpoints' do (rosa turns it off)."""
    from transformers import (
        Idefics3Config,
        Idefics3ForConditionalGeneration,
        Idefics3ImageProcessorPil,
        Idefics3Processor,
        PreTrainedTokenizerFast,
    )

    specials = ["<|endoftext|>", "<|im_start|>", "<end_of_utterance>", "<fake_token_around_image>"]
    tok = _tiny_bpe(
        [*specials, "<global-img>", "<image>"], ["User: Assistant: the quick brown fox", *INSTRUCTIONS]
    )
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<|im_start|>",
        eos_token="<end_of_utterance>",
        pad_token="<|endoftext|>",
    )
    torch.manual_seed(3)
    patch, scale = 4, 2
    config = Idefics3Config(
        text_config=dict(
            model_type="llama", vocab_size=_padded_vocab(fast), pad_token_id=fast.pad_token_id, **TINY_TEXT
        ),
        vision_config=dict(image_size=image_size, patch_size=patch, **TINY_VISION),
        scale_factor=scale,
        image_token_id=fast.convert_tokens_to_ids("<image>"),
    )
    Idefics3ForConditionalGeneration(config).save_pretrained(directory)
    image_processor = Idefics3ImageProcessorPil(
        do_image_splitting=splitting,
        size={"longest_edge": 4 * image_size},
        max_image_size={"longest_edge": image_size},
        image_mean=[mean] * 3,
        image_std=[std] * 3,
    )
    Idefics3Processor(
        image_processor=image_processor,
        tokenizer=fast,
        image_seq_len=(image_size // patch) ** 2 // scale**2,
        chat_template=IDEFICS3_CHAT_TEMPLATE,
    ).save_pretrained(directory)
    return directory


QWEN2_VL_CHAT_TEMPLATE = (
    "{% for message in messages %}{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
    "{% else %}{% for content in message['content'] %}{% if content['type'] == 'image' %}"
    "<|vision_start|><|image_pad|><|vision_end|>{% elif content['type'] == 'text' %}{{ content['text'] }}"
    "{% endif %}{% endfor %}<|im_end|>\n{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


def save_tiny_qwen2_vl(directory: Path, mean: float = 0.5, std: float = 0.25, version: str = "2") -> Path:
    """A tiny random Qwen2-VL (``version="2.5"``: Qwen2.5-VL) checkpoint laid out as the hub's (weights and
    config, the image processor in preprocessor_config.json, the tokenizer with Qwen2-VL's chat template), each
    written by ``save_pretrained``. Qwen2VLProcessor itself needs torchvision (for its video processor), so it is
    not assembled here."""
    from transformers import (
        PreTrainedTokenizerFast,
        Qwen2_5_VLConfig,
        Qwen2_5_VLForConditionalGeneration,
        Qwen2VLConfig,
        Qwen2VLForConditionalGeneration,
        Qwen2VLImageProcessorPil,
    )

    specials = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>"]
    tok = _tiny_bpe(
        [*specials, "<|image_pad|>", "<|video_pad|>"],
        ["system user assistant You are a helpful assistant.", *INSTRUCTIONS],
    )
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>")
    fast.chat_template = QWEN2_VL_CHAT_TEMPLATE
    torch.manual_seed(4)
    ids = {t: fast.convert_tokens_to_ids(t) for t in specials[3:] + ["<|image_pad|>", "<|video_pad|>"]}
    if version == "2":
        config_class, model_class = Qwen2VLConfig, Qwen2VLForConditionalGeneration
        vision = dict(depth=2, embed_dim=32, hidden_size=64, num_heads=2, mlp_ratio=2, patch_size=14)
    elif version == "2.5":
        config_class, model_class = Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration
        vision = dict(
            depth=2,
            hidden_size=32,
            intermediate_size=64,
            num_heads=2,
            out_hidden_size=64,
            window_size=56,
            fullatt_block_indexes=[1],
        )
    else:
        raise ValueError(f"save_tiny_qwen2_vl: version must be '2' or '2.5', got {version!r}")
    config = config_class(
        # head_dim 16: M-RoPE's temporal/height/width sections split its 8 frequencies.
        text_config=dict(
            vocab_size=_padded_vocab(fast),
            rope_scaling={"type": "mrope", "mrope_section": [2, 3, 3]},
            bos_token_id=None,
            eos_token_id=fast.eos_token_id,
            **TINY_TEXT,
        ),
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    model_class(config).save_pretrained(directory)
    Qwen2VLImageProcessorPil(
        min_pixels=56 * 56, max_pixels=28 * 28 * 256, image_mean=[mean] * 3, image_std=[std] * 3
    ).save_pretrained(directory)
    fast.save_pretrained(directory)
    return directory
