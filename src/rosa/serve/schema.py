"""The policy server's wire format: the ONE definition used by both :mod:`rosa.serve.app` and
:class:`rosa.serve.client.PolicyClient`.

``POST /act`` accepts either

* ``multipart/form-data`` with a file field ``image`` (PNG or JPEG bytes) and a text field ``instruction``; or
* ``application/json`` matching :class:`ActRequest` (``image`` is base64 PNG/JPEG, a ``data:`` URL prefix is allowed),

and answers :class:`ActResponse`. ``GET /health`` answers :class:`HealthResponse`. Every error is
:class:`ErrorResponse` (``{"detail": "..."}``) with a 4xx status for bad input and 5xx for a server fault.
"""

from __future__ import annotations

import base64
import binascii
import io
import re
import warnings
from dataclasses import dataclass, fields

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import BaseModel, ConfigDict, Field

from rosa.core import DIM_NAMES

ACT_PATH = "/act"
HEALTH_PATH = "/health"
IMAGE_FIELD = "image"
INSTRUCTION_FIELD = "instruction"
IMAGE_FORMATS: tuple[str, ...] = ("PNG", "JPEG")


@dataclass(frozen=True)
class Limits:
    """What the server accepts. The defaults admit a full-resolution D435i frame (1280x720, paper App. A.2)."""

    max_request_bytes: int = 16 * 1024 * 1024  # whole body, checked from Content-Length and while streaming
    max_image_bytes: int = 12 * 1024 * 1024  # the encoded PNG/JPEG
    max_image_side: int = 4096  # pixels, checked from the header before decoding (no decompression bombs)
    min_image_side: int = 8
    # Decoded RGB pixels: per request, and summed over every request admitted and not yet answered (a 78 KB PNG
    # can claim 4096x4096 = 48 MB once decoded, so the encoded size alone bounds nothing).
    max_image_pixels: int = 2048 * 2048
    max_pending_pixels: int = 16 * 2048 * 2048
    max_instruction_chars: int = 2000  # a cheap first cut; the real limit is the model's context, in tokens
    max_json_depth: int = 8  # the body is one flat object: nesting is only ever an attack on the parser
    max_number_digits: int = (
        64  # longer JSON numbers are never parsed (Python's int() is quadratic in digits)
    )
    # Requests whose body has arrived (parsing, queued or in the policy); more get 503 + Retry-After. A request
    # still sending its body does not count: a stalled client must not be able to fill the policy's queue.
    max_queue: int = 64
    # Request bytes held at once, counted as they arrive: with the pixel budget, this is what bounds the
    # server's memory under a flood.
    max_pending_bytes: int = 256 * 1024 * 1024
    body_timeout_s: int = 30  # a body not received by then is answered 408 (a stalled client frees its slot)
    # A request line and headers not received this long after the connection opened (or after the request's
    # first byte, on a kept-alive connection) is answered 408 and the connection closed: uvicorn itself waits
    # forever, so idle half-open connections would pile up.
    header_timeout_s: int = 10
    # Open connections one client address may hold; more are answered 503 and closed at once. Behind a
    # reverse proxy every client shares the proxy's address: raise it, or cap connections in the proxy.
    max_connections_per_address: int = 32

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"Limits.{f.name}: expected an integer >= 1, got {v!r}")
        if self.min_image_side > self.max_image_side:
            raise ValueError(
                f"Limits: min_image_side {self.min_image_side} exceeds max_image_side {self.max_image_side}"
            )
        if self.max_request_bytes > self.max_pending_bytes:
            raise ValueError(
                f"Limits: max_request_bytes {self.max_request_bytes} exceeds max_pending_bytes "
                f"{self.max_pending_bytes} (one request could never be admitted)"
            )
        if self.max_image_pixels > self.max_pending_pixels:
            raise ValueError(
                f"Limits: max_image_pixels {self.max_image_pixels} exceeds max_pending_pixels "
                f"{self.max_pending_pixels} (one request could never be admitted)"
            )


DEFAULT_LIMITS = Limits()


class InputError(ValueError):
    """A request the server understood but refuses; ``status`` is the HTTP code to answer with."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


# --------------------------------------------------------------------------- pydantic models
class ActRequest(BaseModel):
    """JSON body of ``POST /act``."""

    model_config = ConfigDict(extra="forbid")

    image: str = Field(
        description="PNG or JPEG bytes, base64-encoded (a 'data:image/...;base64,' prefix is allowed)"
    )
    instruction: str = Field(description="Language instruction, e.g. 'put the banana in the plate'")


class ActResponse(BaseModel):
    """The predicted 7-DoF action in physical units (see rosa.core), plus its bin tokens when the policy has them."""

    action: list[float] = Field(
        min_length=7, max_length=7, description="[x, y, z, roll, pitch, yaw, gripper]"
    )
    names: list[str] = Field(default_factory=lambda: list(DIM_NAMES))
    tokens: list[int] | None = Field(
        default=None, description="the 7 bin indices the policy decoded, if it exposes them"
    )
    latency_ms: float = Field(
        description="server-side time spent in the policy for this request (batching included)"
    )


class BoundsModel(BaseModel):
    low: list[float]
    high: list[float]
    method: str = "minmax"
    quantiles: list[float] = Field(default_factory=lambda: [0.0, 1.0])
    source: str = ""
    dims: list[str] = Field(default_factory=lambda: list(DIM_NAMES))


class HealthResponse(BaseModel):
    status: str = "ok"
    model: dict = Field(
        default_factory=dict,
        description="what the loaded policy says about itself (class and bins; more with --verbose-health)",
    )
    bounds: BoundsModel | None = None
    limits: dict = Field(default_factory=dict)
    max_batch: int = 1
    warnings: list[str] = Field(default_factory=list, description="why this policy may not be fit to drive")


class ErrorResponse(BaseModel):
    detail: str


# --------------------------------------------------------------------------- image codec (both sides)
def encode_image(image: np.ndarray, fmt: str = "PNG", quality: int = 95) -> bytes:
    """uint8 ``(H, W, 3)`` RGB -> PNG (lossless, default) or JPEG bytes."""
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image: expected uint8 RGB array of shape (H, W, 3), got {a.dtype} {a.shape}")
    fmt = fmt.upper()
    if fmt not in IMAGE_FORMATS:
        raise ValueError(f"image format: expected one of {IMAGE_FORMATS}, got {fmt!r}")
    buf = io.BytesIO()
    # compress_level=1: PNG size barely matters on loopback, encode time does.
    kwargs = {"quality": quality} if fmt == "JPEG" else {"compress_level": 1}
    Image.fromarray(a).save(buf, format=fmt, **kwargs)
    return buf.getvalue()


def probe_image(data: bytes, limits: Limits = DEFAULT_LIMITS):
    """Check an encoded PNG/JPEG from its header alone (format, sides, pixel count) and return the lazily
    opened Pillow image; :class:`InputError` says what is wrong. Nothing is decoded yet."""
    if not data:
        raise InputError("image: empty upload; expected PNG or JPEG bytes")
    if len(data) > limits.max_image_bytes:
        raise InputError(
            f"image: {len(data)} bytes exceeds the limit of {limits.max_image_bytes}", status=413
        )
    try:
        with warnings.catch_warnings():
            # Pillow only warns below twice its own pixel limit; our limits below are the ones that count.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data))  # lazy: reads the header only
    except Image.DecompressionBombError as e:
        raise InputError(
            f"image: {e}; expected at most {limits.max_image_pixels} pixels", status=413
        ) from None
    except UnidentifiedImageError:
        raise InputError(
            f"image: not a recognised image; expected one of {IMAGE_FORMATS}", status=415
        ) from None
    except (OSError, ValueError, SyntaxError) as e:  # a header that Pillow recognises but cannot read
        raise InputError(f"image: unreadable header ({e}); expected a PNG or JPEG file") from None
    if img.format not in IMAGE_FORMATS:
        raise InputError(
            f"image: format {img.format} is not accepted; expected one of {IMAGE_FORMATS}", status=415
        )
    w, h = img.size
    if max(w, h) > limits.max_image_side or min(w, h) < limits.min_image_side:
        raise InputError(
            f"image: size {w}x{h} is outside the accepted range "
            f"[{limits.min_image_side}, {limits.max_image_side}] pixels per side"
        )
    if w * h > limits.max_image_pixels:
        raise InputError(
            f"image: size {w}x{h} = {w * h} pixels exceeds the limit of {limits.max_image_pixels}", status=413
        )
    return img


def decode_probed(img) -> np.ndarray:
    """A :func:`probe_image` result -> uint8 ``(H, W, 3)`` RGB, or :class:`InputError` for corrupt data."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            rgb = img.convert("RGB")  # drops alpha, expands greyscale/palette
        a = np.asarray(rgb, dtype=np.uint8)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:  # truncated or corrupt
        raise InputError(f"image: could not decode the {img.format} data ({e})") from None
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"image: decoded to shape {a.shape}; expected (H, W, 3)")
    return a.copy()


def decode_image(data: bytes, limits: Limits = DEFAULT_LIMITS) -> np.ndarray:
    """PNG/JPEG bytes -> uint8 ``(H, W, 3)`` RGB, or :class:`InputError` saying what is wrong."""
    return decode_probed(probe_image(data, limits))


def base64_image_bytes(text: str, limits: Limits = DEFAULT_LIMITS) -> bytes:
    """A base64 string (optionally a ``data:image/...;base64,`` URL) -> the encoded image bytes."""
    if text.startswith("data:"):
        head, sep, text = text.partition(",")
        if not sep or ";base64" not in head:
            raise InputError("image: a data URL must look like 'data:image/png;base64,<data>'")
    if len(text) > (limits.max_image_bytes * 4) // 3 + 4:
        raise InputError(
            f"image: base64 payload exceeds the limit of {limits.max_image_bytes} bytes", status=413
        )
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise InputError("image: not valid base64") from None


def decode_base64_image(text: str, limits: Limits = DEFAULT_LIMITS) -> np.ndarray:
    """A base64 string (optionally a ``data:image/...;base64,`` URL) -> uint8 ``(H, W, 3)``."""
    return decode_image(base64_image_bytes(text, limits), limits)


# C0/C1 controls other than tab and newlines, and Unicode noncharacters: no instruction needs them, and they
# (NUL, escape sequences) confuse logs and tokenizers.
_BAD_CHARS = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ufdd0-\ufdef\ufffe\uffff]")


def check_instruction(text: object, limits: Limits = DEFAULT_LIMITS) -> str:
    """Return the stripped instruction or raise :class:`InputError` (type, emptiness, length, Unicode)."""
    if not isinstance(text, str):
        raise InputError(f"instruction: expected a string, got {type(text).__name__}")
    if len(text) > 4 * limits.max_instruction_chars:  # before strip(), which would copy a huge string
        raise InputError(
            f"instruction: {len(text)} characters exceeds the limit of {limits.max_instruction_chars}",
            status=413,
        )
    s = text.strip()
    if not s:
        raise InputError("instruction: empty; expected a non-empty language instruction")
    if len(s) > limits.max_instruction_chars:
        raise InputError(
            f"instruction: {len(s)} characters exceeds the limit of {limits.max_instruction_chars}",
            status=413,
        )
    try:
        s.encode("utf-8")
    except UnicodeEncodeError as e:  # a lone surrogate, e.g. from a JSON "\ud800" escape
        raise InputError(
            f"instruction: invalid Unicode at character {e.start} (U+{ord(s[e.start]):04X}, an unpaired "
            "surrogate); expected valid UTF-8 text"
        ) from None
    if (i := s.find("\ufffd")) >= 0:  # what a lenient decoder (e.g. of a form field) leaves for bad bytes
        raise InputError(
            f"instruction: U+FFFD (the replacement character) at character {i}: the text was not valid UTF-8; "
            "expected valid UTF-8 text"
        )
    if m := _BAD_CHARS.search(s):
        raise InputError(
            f"instruction: control character U+{ord(m.group()):04X} at character {m.start()}; "
            "expected printable text (tab and newline are allowed)"
        )
    return s
