"""The prompt template, documented once.

Every sample -- action or state (state samples simply carry :data:`rosa.core.STATE_INSTRUCTION`) -- becomes::

    [<bos>] {prefix}{instruction}{after_instruction} <image> x N {after_image} <act_a1> ... <act_a7> <eos>
    '------------------------ prompt (labels -100) -----------------------' '-- answer (supervised) --'

with the defaults ``prefix=""``, ``after_instruction="\\n"``, ``after_image="\\n"``; ``<bos>`` only if the
tokenizer has one (Qwen2.5 does not). ``image_first=True`` puts the image before the instruction::

    [<bos>] {prefix} <image> x N {after_image}{instruction}{after_instruction} <act_a1> ... <act_a7> <eos>

which is how LLaVA-style chat templates lay out a user turn (``USER: <image>\\n{instruction} ASSISTANT:``);
:meth:`PromptTemplate.from_chat_template` reads the pieces off a checkpoint's chat template. ``N`` is the number of visual tokens the vision tower produces per image
(LLaVA replaces each ``<image>`` placeholder with one projected visual token). The 7 answer tokens are the
robot tokens of paper Sec. 3.2, one per dimension ``[x, y, z, roll, pitch, yaw, gripper]``; the loss counts
only them and ``<eos>``.

The prompt is tokenised piece by piece (text pieces through the text tokenizer, placeholders and action
tokens as ids), so the answer positions are exact and no BPE merge can cross a piece boundary.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from transformers import PreTrainedTokenizerBase

from rosa.core import POSE_DIM
from rosa.model.text import IMAGE_TOKEN, SpecialIds, find_reserved, reserved_strings

ANSWER_LENGTH = POSE_DIM + 1  # 7 action tokens + <eos>


@dataclass(frozen=True)
class PromptTemplate:
    prefix: str = ""
    after_instruction: str = "\n"
    after_image: str = "\n"
    image_first: bool = False

    def render(self, instruction: str, num_image_tokens: int, image_token: str = IMAGE_TOKEN) -> str:
        """The prompt as text (for logs and docs; tokenisation goes through :meth:`prompt_ids`)."""
        image = image_token * num_image_tokens
        if self.image_first:
            return f"{self.prefix}{image}{self.after_image}{instruction}{self.after_instruction}"
        return f"{self.prefix}{instruction}{self.after_instruction}{image}{self.after_image}"

    def prompt_ids(
        self,
        tokenizer: PreTrainedTokenizerBase,
        ids: SpecialIds,
        instruction: str,
        image: int | Sequence[int],
    ) -> list[int]:
        """The prompt's ids. ``image``: the ids that stand for the image (a VLM family's image block, see
        :mod:`rosa.model.families`), or a count N for ``<image>`` x N."""
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError(f"prompt: expected a non-empty instruction string, got {instruction!r}")
        # Training data and served requests both come through here: text must never become control tokens.
        if (found := find_reserved(instruction, reserved_strings(tokenizer))) is not None:
            raise ValueError(
                f"prompt: the instruction {instruction[:80]!r} contains the reserved token {found!r} "
                f"(e.g. {IMAGE_TOKEN!r}, action or special tokens); expected plain text"
            )
        block = [ids.image] * image if isinstance(image, int) else [int(i) for i in image]
        out: list[int] = [] if ids.bos is None else [ids.bos]
        if self.image_first:
            out += _encode(tokenizer, self.prefix)
            out += block
            out += _encode(tokenizer, f"{self.after_image}{instruction}{self.after_instruction}")
            return out
        out += _encode(tokenizer, f"{self.prefix}{instruction}{self.after_instruction}")
        out += block
        out += _encode(tokenizer, self.after_image)
        return out

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PromptTemplate:
        text = {k: str(v) for k, v in d.items() if k in ("prefix", "after_instruction", "after_image")}
        return cls(**text, image_first=bool(d.get("image_first", False)))

    @classmethod
    def from_chat_template(
        cls, tokenizer: PreTrainedTokenizerBase, chat_template: str | None, image_token: str = IMAGE_TOKEN
    ) -> PromptTemplate:
        """The template a checkpoint's chat template gives one user turn (an image and the instruction) followed
        by the generation prompt; the default template (with a warning) when there is none or it cannot be read.

        The turn is rendered with a marker for the instruction, and the text around the image placeholder and
        the marker becomes the pieces; a leading ``<bos>`` is dropped, since :meth:`prompt_ids` adds its id."""
        if not chat_template:
            return cls()
        # Invisible separators around the marker: no template or instruction contains it.
        marker = "\u2063ROSA_INSTRUCTION\u2063"
        turns = (
            [{"type": "image"}, {"type": "text", "text": marker}],
            f"{image_token}\n{marker}",  # templates that take plain-string content with the placeholder inline
        )
        for content in turns:
            try:
                text = tokenizer.apply_chat_template(
                    [{"role": "user", "content": content}],
                    chat_template=chat_template,
                    add_generation_prompt=True,
                    tokenize=False,
                )
            except Exception:  # noqa: BLE001 - a template that rejects this message shape: try the next one
                continue
            if not isinstance(text, str) or text.count(marker) != 1 or text.count(image_token) != 1:
                continue
            bos = tokenizer.bos_token
            if bos and text.startswith(bos):
                text = text[len(bos) :]
            i, m = text.index(image_token), text.index(marker)
            if i < m:
                return cls(
                    prefix=text[:i],
                    after_image=text[i + len(image_token) : m],
                    after_instruction=text[m + len(marker) :],
                    image_first=True,
                )
            return cls(
                prefix=text[:m],
                after_instruction=text[m + len(marker) : i],
                after_image=text[i + len(image_token) :],
            )
        warnings.warn(
            "chat template: could not place one image and one instruction in a user turn; "
            "using rosa's default prompt template",
            stacklevel=2,
        )
        return cls()

    def to_chat_template(self, bos_token: str | None = None, image_token: str = IMAGE_TOKEN) -> str:
        """A Jinja chat template that renders one user turn (its text parts and one image) as this template
        does, so ``AutoProcessor`` on a saved checkpoint builds rosa's prompt. ``bos_token``: written first, for
        a tokenizer that does not add it itself; ``image_token``: the placeholder the processor expands."""

        def lit(s: str) -> str:
            return "{{ " + json.dumps(s) + " }}" if s else ""

        text = (
            "{%- if message['content'] is string -%}{%- set instruction = message['content'] -%}"
            "{%- else -%}{%- set instruction = message['content'] | selectattr('type', 'equalto', 'text') "
            "| map(attribute='text') | join(' ') -%}{%- endif -%}"
        )
        if self.image_first:
            body = f"{lit(self.prefix)}{lit(image_token)}{lit(self.after_image)}{{{{ instruction }}}}{lit(self.after_instruction)}"
        else:
            body = f"{lit(self.prefix)}{{{{ instruction }}}}{lit(self.after_instruction)}{lit(image_token)}{lit(self.after_image)}"
        return (
            f"{lit(bos_token or '')}{{%- for message in messages -%}}{{%- if message['role'] == 'user' -%}}"
            f"{text}{body}{{%- endif -%}}{{%- endfor -%}}"
        )


def _encode(tokenizer: PreTrainedTokenizerBase, text: str) -> list[int]:
    return list(tokenizer(text, add_special_tokens=False)["input_ids"]) if text else []
