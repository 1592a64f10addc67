"""What the server reads off a policy: its Bounds and action tokenizer, a description for ``/health``, why it may
be unfit to drive a robot, and what it refuses in an instruction.

Every part is optional: a policy is anything with ``predict(image, instruction)``; a VLA adds a ``processor``
(tokenizer, bounds), ``describe()`` and ``check_instruction``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rosa.atomic import to_jsonable
from rosa.core import Bounds, Policy
from rosa.model.text import find_reserved, reserved_strings
from rosa.serve.schema import InputError


def policy_bounds(policy: Policy) -> Bounds | None:
    """The Bounds a policy decodes with, if it exposes them (on itself, its ``tokenizer`` or its ``processor``)."""
    for holder in (policy, getattr(policy, "tokenizer", None), getattr(policy, "processor", None)):
        b = getattr(holder, "bounds", None)
        if isinstance(b, Bounds):
            return b
    return None


def action_tokenizer(policy: Policy) -> Any:
    """The policy's action tokenizer (``encode`` and ``bins``), on itself or its processor; None without one."""
    for tok in (
        getattr(policy, "tokenizer", None),
        getattr(getattr(policy, "processor", None), "action_tokenizer", None),
    ):
        if tok is not None and callable(getattr(tok, "encode", None)) and hasattr(tok, "bins"):
            return tok
    return None


def describe_policy(policy: Policy, source: str = "", extra: dict | None = None) -> dict[str, Any]:
    """A JSON-safe description for ``/health``: class, source path, bins, device and whatever the policy reports."""
    info: dict[str, Any] = {"class": type(policy).__name__, "source": source}
    tok = action_tokenizer(policy)
    if tok is not None:
        info["bins"] = int(tok.bins)
    if getattr(policy, "device", None) is not None:
        info["device"] = str(policy.device)
    info.update(to_jsonable(extra or {}))
    describe = getattr(policy, "describe", None)
    if callable(describe):
        try:
            info.update(to_jsonable(describe()))
        except Exception as e:  # a broken describe() must not take /health down
            info["describe_error"] = str(e)
    return info


def policy_warnings(policy: Policy) -> list[str]:
    """Why a policy may be unfit to drive a robot, for ``/health`` and the ``rosa serve`` banner."""
    b = policy_bounds(policy)
    if b is not None and "placeholder" in (b.source or ""):
        return [
            f"the action bounds are placeholders ({b.source!r}, not fitted to any robot's data): this "
            "checkpoint is pretrained only; fine-tune it before driving a robot"
        ]
    return []


def instruction_checker(policy: Policy) -> Callable[[str], None]:
    """What the policy itself refuses in an instruction, checked before the request is queued: reserved token
    strings (``<image>``, ``<act_N>``, special tokens) and, for a VLA, a prompt past the model's context."""
    proc = getattr(policy, "processor", None)
    reserved = reserved_strings(getattr(proc, "tokenizer", None))
    own_check = getattr(policy, "check_instruction", None)

    def check(text: str) -> None:
        if (found := find_reserved(text, reserved)) is not None:
            raise InputError(
                f"instruction: contains the reserved token {found!r}; expected plain text (the image "
                "placeholder, action tokens and special tokens cannot be sent as text)"
            )
        if callable(own_check):
            try:
                own_check(text)
            except ValueError as e:
                msg = str(e)
                raise InputError(msg if msg.startswith("instruction") else f"instruction: {msg}") from None

    return check
