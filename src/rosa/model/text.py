"""Text tokenizers: a small byte-level BPE for the tiny presets, or a pretrained LM's own vocabulary, plus the
special tokens ROSA needs and ``bins`` action tokens ``<act_0> .. <act_{bins-1}>``.

* Tiny presets: a BPE is trained on the instruction corpus (every task template the simulator knows,
  held-out variants included, plus the instructions passed in and the state instruction). Byte-level
  pre-tokenisation means any unseen word still tokenises (into sub-words or bytes) -- never to ``<unk>``.
* Pretrained LMs keep their vocabulary untouched: the action tokens (and ``<image>``, a pad token if the LM
  has none) are *appended* as new ids, and the embeddings are resized (``rosa.model.vocab``). Existing ids are
  never repurposed.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerBase, PreTrainedTokenizerFast

from rosa.core import STATE_INSTRUCTION

IMAGE_TOKEN = "<image>"
PAD_TOKEN = "<pad>"
BOS_TOKEN = "<bos>"
EOS_TOKEN = "<eos>"
ACTION_TOKEN_FORMAT = "<act_{}>"

# A few generic words so that a tokenizer built from a handful of instructions still has whole-word tokens
# for the common manipulation vocabulary.
_BASE_CORPUS: tuple[str, ...] = (
    STATE_INSTRUCTION,
    "pick up the red cube and place it on the plate",
    "push the button, open the drawer, close the box, stack the blocks",
    "put the object in the bowl; move it to the left, right, front or back of the table",
    "the green blue yellow purple orange white black block cup mug bottle",
)


def action_token_strings(bins: int) -> list[str]:
    return [ACTION_TOKEN_FORMAT.format(i) for i in range(bins)]


# Any <act_N>, whatever the bin count: a text that looks like an action token is refused even by a model with
# fewer bins, so the same instruction is valid or invalid for every checkpoint.
_ACTION_TOKEN_RE = re.compile(r"<act_\d+>")
ROSA_RESERVED: tuple[str, ...] = (IMAGE_TOKEN, PAD_TOKEN, BOS_TOKEN, EOS_TOKEN)


def reserved_strings(tokenizer: PreTrainedTokenizerBase | None = None) -> tuple[str, ...]:
    """The strings an instruction must not contain: ROSA's own tokens plus every added or special token of
    ``tokenizer`` (a fast tokenizer matches these inside plain text and would emit their ids)."""
    if tokenizer is None:
        return ROSA_RESERVED
    # Cached per tokenizer and vocabulary size: the prompt of every training sample asks.
    key = (id(tokenizer), len(tokenizer))
    if (hit := _RESERVED_CACHE.get(key)) is not None:
        return hit
    out = set(ROSA_RESERVED) | {t for t in tokenizer.get_added_vocab() if t.strip()}
    out |= {t for t in getattr(tokenizer, "all_special_tokens", []) if isinstance(t, str) and t.strip()}
    res = tuple(sorted(t for t in out if not _ACTION_TOKEN_RE.fullmatch(t)))
    if len(_RESERVED_CACHE) > 64:
        _RESERVED_CACHE.clear()
    _RESERVED_CACHE[key] = res
    return res


_RESERVED_CACHE: dict[tuple[int, int], tuple[str, ...]] = {}


def find_reserved(text: str, reserved: Sequence[str] = ROSA_RESERVED) -> str | None:
    """The first reserved token string inside ``text`` (see :func:`reserved_strings`), or None."""
    if m := _ACTION_TOKEN_RE.search(text):
        return m.group()
    return next((r for r in reserved if r in text), None)


def instruction_corpus(instructions: Sequence[str] = ()) -> list[str]:
    """Sorted unique instructions: the given ones, every instruction the simulator's task registry knows (if
    ``rosa.sim`` provides one), and the state instruction."""
    texts = set(_BASE_CORPUS) | {s for s in instructions if isinstance(s, str) and s.strip()}
    texts |= set(_sim_instructions())
    return sorted(texts)


def _sim_instructions() -> list[str]:
    """Every template of every registered task, filled for each variation and held-out variant."""
    try:
        tasks = importlib.import_module("rosa.sim.tasks")
    except ModuleNotFoundError as e:
        if e.name is None or e.name.startswith("rosa"):
            return []  # the simulator is not part of this installation
        raise
    out: list[str] = []
    for task_cls in tasks.load_all().values():
        for variation in task_cls.variations:
            for variant in (None, *task_cls.unseen_variants):
                try:
                    task = task_cls(variation, variant)
                    words = task.words()
                except (KeyError, ValueError, AttributeError, NotImplementedError):
                    continue  # a task whose words need a reset() first: its templates still go in below
                for template in task_cls.templates.get(variation) or task_cls.templates.get("*") or ():
                    try:
                        out.append(template.format(**words))
                    except (KeyError, IndexError):
                        continue
        # Template text itself (without fillers) keeps the task words in the corpus in any case.
        for options in task_cls.templates.values():
            out += [t.replace("{", "").replace("}", "") for t in options]
    return out


def build_tiny_tokenizer(
    corpus: Sequence[str], bins: int = 256, vocab_size: int = 1024
) -> PreTrainedTokenizerFast:
    """Train a byte-level BPE on ``corpus`` and add ROSA's special and action tokens."""
    if not corpus:
        raise ValueError("build_tiny_tokenizer: empty instruction corpus")
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    specials = [PAD_TOKEN, BOS_TOKEN, EOS_TOKEN, IMAGE_TOKEN]
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(list(corpus), trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token=PAD_TOKEN, bos_token=BOS_TOKEN, eos_token=EOS_TOKEN
    )
    fast.add_tokens(action_token_strings(bins), special_tokens=True)
    return fast


def add_rosa_tokens(
    tokenizer: PreTrainedTokenizerBase, bins: int = 256, image_token: str = IMAGE_TOKEN
) -> int:
    """Append the image placeholder ``image_token`` (a VLM family's own, ``<image>`` by default), a pad token if
    missing, and the action tokens to a pretrained tokenizer.

    Returns the number of ids added; every existing id keeps its meaning.
    """
    n0 = len(tokenizer)
    vocab = tokenizer.get_vocab()
    new = [t for t in [image_token, *action_token_strings(bins)] if t not in vocab]
    tokenizer.add_tokens(new, special_tokens=True)
    if tokenizer.pad_token is None:
        tokenizer.add_tokens([PAD_TOKEN], special_tokens=True)
        tokenizer.pad_token = PAD_TOKEN
    if tokenizer.eos_token is None:
        tokenizer.add_tokens([EOS_TOKEN], special_tokens=True)
        tokenizer.eos_token = EOS_TOKEN
    return len(tokenizer) - n0


@dataclass(frozen=True)
class SpecialIds:
    """The token ids the prompt template and the decoder need."""

    pad: int
    eos: int
    bos: int | None
    image: int  # the image placeholder: <image>, or the VLM family's own (rosa.model.families)
    actions: np.ndarray  # (bins,) id of <act_i>

    @classmethod
    def of(cls, tokenizer: PreTrainedTokenizerBase, bins: int, image_token: str = IMAGE_TOKEN) -> SpecialIds:
        vocab = tokenizer.get_vocab()
        missing = [t for t in [image_token, *action_token_strings(bins)] if t not in vocab]
        if missing:
            raise ValueError(
                f"tokenizer lacks {len(missing)} ROSA tokens (first: {missing[0]!r}); build it with "
                "build_tiny_tokenizer or add_rosa_tokens"
            )
        if tokenizer.pad_token_id is None or tokenizer.eos_token_id is None:
            raise ValueError("tokenizer: expected a pad and an eos token")
        return cls(
            pad=int(tokenizer.pad_token_id),
            eos=int(tokenizer.eos_token_id),
            bos=None if tokenizer.bos_token_id is None else int(tokenizer.bos_token_id),
            image=int(vocab[image_token]),
            actions=np.array([vocab[t] for t in action_token_strings(bins)], dtype=np.int64),
        )
