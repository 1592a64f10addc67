"""The body of ``POST /act``: a JSON object or a multipart form, each checked with a message naming the field.

JSON is parsed with bounds on nesting and number length and refuses repeated keys; a multipart form is checked
part by part as its headers arrive (only ``image`` and ``instruction``, once each). Both must arrive within
``Limits.body_timeout_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Awaitable
from typing import Any, TypeVar

import numpy as np
from fastapi import Request
from pydantic import ValidationError
from starlette.formparsers import MultiPartParser
from starlette.requests import ClientDisconnect

from rosa.serve.middleware import RequestTooLarge
from rosa.serve.schema import (
    IMAGE_FIELD,
    INSTRUCTION_FIELD,
    ActRequest,
    InputError,
    Limits,
    base64_image_bytes,
    check_instruction,
    probe_image,
)

T = TypeVar("T")


def json_depth(raw: bytes, chunk: int = 1 << 20) -> int:
    """An upper bound on the ``[``/``{`` nesting the JSON parser reaches on ``raw`` (UTF-8), without parsing
    (the parser recurses once per level). Exact for valid JSON; for invalid JSON the parser stops at the first
    error, and before it every backslash is inside a string, so the escape logic below holds there. Runs in
    ``chunk``-byte pieces, so a 16 MB body costs a few MB of scratch, not hundreds."""
    if raw.count(b"[") + raw.count(b"{") <= 1:
        return min(1, raw.count(b"[") + raw.count(b"{"))
    depth = best = 0
    inside = 0  # 1 while inside a string at the chunk boundary
    run_in = 0  # backslashes right before the chunk
    for start in range(0, len(raw), chunk):
        b = np.frombuffer(raw, dtype=np.uint8, count=min(chunk, len(raw) - start), offset=start)
        idx = np.arange(len(b), dtype=np.int32)
        last_plain = np.maximum.accumulate(np.where(b == ord("\\"), -1, idx))  # last non-backslash <= i
        run = np.empty(len(b), dtype=np.int32)  # backslashes right before i: an odd run escapes a quote
        run[0] = run_in
        prev = last_plain[:-1]
        run[1:] = idx[:-1] - prev + np.where(prev < 0, run_in, 0)
        quotes = np.cumsum((b == ord('"')) & (run % 2 == 0), dtype=np.int32)
        outside = (quotes + inside) % 2 == 0  # brackets inside strings do not nest
        step = ((b == ord("[")) | (b == ord("{"))).astype(np.int32) - ((b == ord("]")) | (b == ord("}")))
        level = np.cumsum(np.where(outside, step, 0), dtype=np.int32) + depth
        best, depth = max(best, int(level.max())), int(level[-1])
        inside = int((quotes[-1] + inside) % 2)
        run_in = len(b) - 1 - int(last_plain[-1]) if last_plain[-1] >= 0 else run_in + len(b)
    return best


class _LongNumber:
    """Stands in for a JSON number with too many digits: never converted, and refused by the schema as the
    wrong type for its field (so the message names the field)."""

    def __init__(self, digits: int) -> None:
        self.digits = digits


def _loads(raw: bytes, limits: Limits) -> Any:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(
            f"body: not valid UTF-8 at byte {e.start}; expected UTF-8 JSON", status=400
        ) from None
    depth = json_depth(raw)
    if depth > limits.max_json_depth:
        raise InputError(
            f"body: JSON nested {depth} levels deep; expected at most {limits.max_json_depth} "
            "(the body is one flat object)",
            status=400,
        )

    def number(s: str) -> Any:
        return _LongNumber(len(s)) if len(s) > limits.max_number_digits else int(s)

    def unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in pairs:
            if k in out:
                raise InputError(f"{k[:40]!r}: given twice; expected each field once", status=400)
            out[k] = v
        return out

    try:
        return json.loads(
            text,
            parse_int=number,
            parse_float=lambda s: _LongNumber(len(s)) if len(s) > limits.max_number_digits else float(s),
            object_pairs_hook=unique_keys,
        )
    except json.JSONDecodeError as e:
        raise InputError(f"body: malformed JSON ({e})", status=400) from None
    except RecursionError:  # the depth check above should make this unreachable; a 4xx all the same
        raise InputError("body: JSON nested too deeply", status=400) from None


def _validation_message(e: ValidationError) -> str:
    parts = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"])
        parts.append(f"{loc}: {err['msg']}" if loc else err["msg"])
    return "; ".join(parts)


async def _within(awaitable: Awaitable[T], limits: Limits) -> T:
    """Await the body, or 408 once ``limits.body_timeout_s`` has passed (a stalled upload holds a slot)."""
    try:
        return await asyncio.wait_for(awaitable, timeout=limits.body_timeout_s)
    except TimeoutError:
        raise InputError(
            f"body: not received within {limits.body_timeout_s} s; expected the whole body promptly",
            status=408,
        ) from None


class _StrictMultiPartParser(MultiPartParser):
    """Starlette's parser, except that each part is checked as soon as its headers are in: only ``image`` (a
    file) and ``instruction`` (text), each at most once (Starlette keeps repeats and the form would silently use
    one of them); and a text field that is not UTF-8 is refused (Starlette would decode it as Latin-1 without a
    word, and the policy would see mojibake)."""

    def on_headers_finished(self) -> None:
        super().on_headers_finished()
        part = self._current_part
        name = part.field_name
        if name not in (IMAGE_FIELD, INSTRUCTION_FIELD):
            kind = "file" if part.file is not None else "text field"
            raise InputError(
                f"multipart field {name[:40]!r}: unexpected {kind}; expected only '{IMAGE_FIELD}' (file) and "
                f"'{INSTRUCTION_FIELD}' (text)"
            )
        if any(seen == name for seen, _ in self.items):  # earlier parts are in items once they end
            raise InputError(f"multipart field {name!r}: given twice; expected each field once", status=400)
        if name == IMAGE_FIELD and part.file is None:
            raise InputError(f"multipart field '{IMAGE_FIELD}': expected a PNG or JPEG file upload, got text")
        if name == INSTRUCTION_FIELD and part.file is not None:
            raise InputError(f"multipart field '{INSTRUCTION_FIELD}': expected a text field, got a file")

    def on_part_end(self) -> None:
        part = self._current_part
        if part.file is None:
            try:
                bytes(part.data).decode("utf-8")
            except UnicodeDecodeError as e:
                raise InputError(
                    f"multipart field {part.field_name[:40]!r}: not valid UTF-8 at byte {e.start}; "
                    "expected UTF-8 text"
                ) from None
        super().on_part_end()


async def parse_act(request: Request, limits: Limits) -> tuple[Any, str]:
    """The lazily opened image (header checked, not decoded) and the checked instruction, or InputError."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "application/json":
        payload = _loads(await _within(request.body(), limits), limits)
        if not isinstance(payload, dict):
            raise InputError(
                f"body: expected a JSON object {{'image': <base64 PNG/JPEG>, 'instruction': <str>}}, "
                f"got {type(payload).__name__}"
            )
        try:
            req = ActRequest.model_validate(payload)
        except ValidationError as e:
            raise InputError(
                f"body: {_validation_message(e)} (expected {{'image': <base64 PNG/JPEG>, 'instruction': <str>}})"
            ) from None
        instruction = check_instruction(req.instruction, limits)
        return probe_image(base64_image_bytes(req.image, limits), limits), instruction
    if ctype == "multipart/form-data":
        try:
            # The parser refuses a second part of either kind, naming it, before Starlette's counts (a
            # backstop) could refuse it without a name.
            async with contextlib.aclosing(request.stream()) as stream:
                parser = _StrictMultiPartParser(request.headers, stream, max_files=2, max_fields=2)
                form = await _within(parser.parse(), limits)
        except (RequestTooLarge, ClientDisconnect, InputError):
            raise
        except Exception as e:  # python-multipart / starlette parse errors
            raise InputError(f"body: malformed multipart form ({e})", status=400) from None
        try:
            # Names, kinds and repeats were checked part by part; what is left is a missing part.
            upload = form.get(IMAGE_FIELD)
            if upload is None or isinstance(upload, str):
                raise InputError(
                    f"multipart field '{IMAGE_FIELD}': missing; expected a PNG or JPEG file upload"
                )
            text = form.get(INSTRUCTION_FIELD, "")
            if not isinstance(text, str):
                raise InputError(f"multipart field '{INSTRUCTION_FIELD}': expected a text field, got a file")
            instruction = check_instruction(text, limits)
            data = await upload.read()
        finally:
            await form.close()
        return probe_image(data, limits), instruction
    raise InputError(
        f"Content-Type: expected multipart/form-data or application/json, got {ctype[:80] or 'none'!r}",
        status=415,
    )
