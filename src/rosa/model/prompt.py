"""The prompt template, documented once.

Every sample -- action or state (state samples simply carry :data:`rosa.core.STATE_INSTRUCTION`) -- becomes::

    [<bos>] {prefix}{instruction}{after_instruction} <image> x N {after_image} <act_a1> ... <act_a7> <eos>
    '------------------------ prompt (labels -100) -----------------------' '-- answer (supervised) --'

with the defaults ``prefix=""``, ``after_instruction="\\n"``, ``after_image="\\n"``; ``<bos>`` only if the
tokenizer has one (Qwen2.5 does not). ``N`` is the number of visual tokens the vision tower produces per image
(LLaVA replaces each ``<image>`` placeholder with one projected visual token). The 7 answer tokens are the
robot tokens of paper Sec. 3.2, one per dimension ``[x, y, z, roll, pitch, yaw, gripper]``; the loss counts
only them and ``<eos>``.

The prompt is tokenised piece by piece (text pieces through the text tokenizer, placeholders and action
tokens as ids), so the answer positions are exact and no BPE merge can cross a piece boundary.
"""

from __future__ import annotations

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

    def render(self, instruction: str, num_image_tokens: int) -> str:
        """The prompt as text (for logs and docs; tokenisation goes through :meth:`prompt_ids`)."""
        return f"{self.prefix}{instruction}{self.after_instruction}{IMAGE_TOKEN * num_image_tokens}{self.after_image}"

    def prompt_ids(
        self, tokenizer: PreTrainedTokenizerBase, ids: SpecialIds, instruction: str, num_image_tokens: int
    ) -> list[int]:
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError(f"prompt: expected a non-empty instruction string, got {instruction!r}")
        # Training data and served requests both come through here: text must never become control tokens.
        if (found := find_reserved(instruction, reserved_strings(tokenizer))) is not None:
            raise ValueError(
                f"prompt: the instruction {instruction[:80]!r} contains the reserved token {found!r} "
                f"(e.g. {IMAGE_TOKEN!r}, action or special tokens); expected plain text"
            )
        out: list[int] = [] if ids.bos is None else [ids.bos]
        out += _encode(tokenizer, f"{self.prefix}{instruction}{self.after_instruction}")
        out += [ids.image] * num_image_tokens
        out += _encode(tokenizer, self.after_image)
        return out

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PromptTemplate:
        return cls(**{k: str(v) for k, v in d.items() if k in ("prefix", "after_instruction", "after_image")})


def _encode(tokenizer: PreTrainedTokenizerBase, text: str) -> list[int]:
    return list(tokenizer(text, add_special_tokens=False)["input_ids"]) if text else []
