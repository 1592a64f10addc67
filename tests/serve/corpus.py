"""A corpus of malformed ``POST /act`` requests, each with the 4xx it must get and a word its message must hold.

Used by ``tests/serve/test_corpus.py`` (in-process) and runnable against a live server to count outcomes:

    PYTHONPATH=src python -m tests.serve.corpus            # starts `rosa serve` on the bundled xs checkpoint
    PYTHONPATH=src python -m tests.serve.corpus --max-batch 8   # the same, batching
    PYTHONPATH=src python -m tests.serve.corpus --url URL  # a server that is already running

Every case is what a hostile but fair client could send; none needs more than a few MB.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import io
import json
import struct
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# The limits the corpus is written against (the defaults of `rosa serve`).
MAX_INSTRUCTION_CHARS = 2000
MAX_REQUEST_BYTES = 16 * 1024 * 1024


@dataclass(frozen=True)
class Case:
    name: str
    kwargs: dict[str, Any] = field(repr=False)  # httpx request arguments
    status: int | tuple[int, ...]  # the exact 4xx expected
    needle: str  # must appear in the error's detail: the field or the thing that is wrong
    method: str = "POST"
    path: str = "/act"

    def statuses(self) -> tuple[int, ...]:
        return self.status if isinstance(self.status, tuple) else (self.status,)


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def png_header(width: int, height: int, idat: bytes | None = None) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` (valid CRCs), with a tiny or given IDAT."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = zlib.compress(b"\x00" * 16) if idat is None else idat
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def good_image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(48, 64, 3), dtype=np.uint8)


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _raw_json(text: str) -> dict[str, Any]:
    return {"content": text.encode("utf-8", "surrogatepass"), "headers": {"content-type": "application/json"}}


def _multipart_raw(parts: list[tuple[str, str | None, bytes]], boundary: str = "XbOuNdArY") -> dict[str, Any]:
    """A multipart body built by hand (so a field can hold bytes no client library would send)."""
    out = b""
    for name, filename, data in parts:
        disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += f"--{boundary}\r\nContent-Disposition: {disp}\r\n".encode()
        if filename:
            out += b"Content-Type: application/octet-stream\r\n"
        out += b"\r\n" + data + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return {"content": out, "headers": {"content-type": f"multipart/form-data; boundary={boundary}"}}


def cases() -> list[Case]:
    png = _png(good_image())
    b64 = _b64(png)

    def j(instruction: Any = "pick up the banana", image: Any = b64, **extra: Any) -> dict[str, Any]:
        return {"json": {"image": image, "instruction": instruction, **extra}}

    def raw_instr(literal: str) -> dict[str, Any]:  # the instruction as a raw JSON literal
        return _raw_json('{"image": "' + b64 + '", "instruction": ' + literal + "}")

    def mp(instruction: str = "pick up the banana", data: bytes = png) -> dict[str, Any]:
        return {"files": {"image": ("x.png", data, "image/png")}, "data": {"instruction": instruction}}

    gif = io.BytesIO()
    from PIL import Image

    Image.fromarray(good_image()).save(gif, format="GIF")
    jpeg = io.BytesIO()
    Image.fromarray(good_image()).save(jpeg, format="JPEG")
    corrupt_idat = png_header(64, 48, idat=b"\x78\x9c" + b"\xff" * 64)
    c = [
        # ---------------------------------------------------------------- JSON structure
        Case("deep-array-100k", _raw_json("[" * 100_000 + "]" * 100_000), 400, "nested"),
        Case("deep-object-50k", _raw_json('{"a":' * 50_000 + "1" + "}" * 50_000), 400, "nested"),
        Case("deep-in-instruction", raw_instr("[" * 20 + "]" * 20), 400, "nested"),
        Case("deep-unterminated", _raw_json("[" * 200_000), 400, "nested"),
        Case("int-5000-digits-instruction", raw_instr("9" * 5000), 422, "instruction"),
        Case(
            "int-5000-digits-image",
            _raw_json('{"image": ' + "1" * 5000 + ', "instruction": "x"}'),
            422,
            "image",
        ),
        Case("float-5000-digits", raw_instr("1" * 5000 + ".5"), 422, "instruction"),
        Case("float-overflow", raw_instr("1e999"), 422, "instruction"),
        Case("nan-literal", raw_instr("NaN"), 422, "instruction"),
        Case("instruction-null", j(None), 422, "instruction"),
        Case("instruction-list", j(["pick"]), 422, "instruction"),
        Case("instruction-object", j({"text": "pick"}), 422, "instruction"),
        Case("instruction-bool", j(True), 422, "instruction"),
        Case("instruction-int", j(7), 422, "instruction"),
        Case("instruction-missing", {"json": {"image": b64}}, 422, "instruction"),
        Case("image-missing", {"json": {"instruction": "pick"}}, 422, "image"),
        Case("image-null", j(image=None), 422, "image"),
        Case("image-int", j(image=12), 422, "image"),
        Case("image-list", j(image=[1, 2]), 422, "image"),
        Case("extra-field", j(extra_field=1), 422, "extra_field"),
        Case(
            "duplicate-key",
            _raw_json('{"image": "' + b64 + '", "instruction": "a", "instruction": "b"}'),
            400,
            "instruction",
        ),
        Case("body-array", {"json": [1, 2, 3]}, 422, "body"),
        Case("body-string", {"json": "pick"}, 422, "body"),
        Case("body-number", {"json": 3}, 422, "body"),
        Case("body-null", _raw_json("null"), 422, "body"),
        Case("malformed-json", _raw_json("{"), 400, "malformed JSON"),
        Case("empty-json-body", _raw_json(""), 400, "malformed JSON"),
        Case("trailing-garbage", _raw_json('{"image": "x", "instruction": "y"} junk'), 400, "malformed JSON"),
        Case("single-quotes", _raw_json("{'image': 'x'}"), 400, "malformed JSON"),
        # ---------------------------------------------------------------- encodings and Unicode
        Case("lone-high-surrogate", raw_instr('"a\\ud800b"'), 422, "instruction"),
        Case("lone-low-surrogate", raw_instr('"\\udc00 pick"'), 422, "instruction"),
        Case(
            "invalid-utf8",
            {
                "content": b'{"image": "x", "instruction": "\xff\xfe"}',
                "headers": {"content-type": "application/json"},
            },
            400,
            "UTF-8",
        ),
        Case(
            "utf8-encoded-surrogate",
            {
                "content": b'{"image": "x", "instruction": "\xed\xa0\x80"}',
                "headers": {"content-type": "application/json"},
            },
            400,
            "UTF-8",
        ),
        Case(
            "utf16-body",
            {
                "content": json.dumps({"image": b64, "instruction": "x"}).encode("utf-16"),
                "headers": {"content-type": "application/json"},
            },
            400,
            "UTF-8",
        ),
        Case(
            "utf8-bom",
            {"content": b"\xef\xbb\xbf{}", "headers": {"content-type": "application/json"}},
            400,
            "JSON",
        ),
        Case("nul-in-instruction", j("pick\x00up"), 422, "instruction"),
        Case("escape-sequence", j("\x1b[31mpick"), 422, "instruction"),
        Case("c1-control", j("pick\x85up"), 422, "instruction"),
        Case("noncharacter", j("pick\uffff"), 422, "instruction"),
        # ---------------------------------------------------------------- control-token injection
        Case("image-token", j("pick <image> up"), 422, "<image>"),
        Case("action-token", j("pick <act_12> up"), 422, "<act_12>"),
        Case("action-token-out-of-range", j("<act_99999>"), 422, "<act_99999>"),
        Case("eos-token", j("pick up<eos>"), 422, "<eos>"),
        Case("pad-token", j("<pad><pad>"), 422, "<pad>"),
        Case("bos-token", j("<bos> pick"), 422, "<bos>"),
        Case("image-token-multipart", mp("look <image>"), 422, "<image>"),
        # ---------------------------------------------------------------- instruction length
        Case("empty-instruction", j(""), 422, "instruction"),
        Case("blank-instruction", j(" \n\t "), 422, "instruction"),
        Case("chars-over-limit", j("x" * (MAX_INSTRUCTION_CHARS + 1)), 413, "instruction"),
        Case("chars-far-over-limit", j("x" * (4 * MAX_INSTRUCTION_CHARS + 1)), 413, "instruction"),
        # 2000 emoji: under the character limit, but several tokens each, far past the context.
        Case("emoji-past-context", j("\U0001f600" * MAX_INSTRUCTION_CHARS), 422, "context"),
        Case("words-past-context", j("pick up the banana " * 100), 422, "context"),
        # ---------------------------------------------------------------- images
        Case("bad-base64", j(image="!!!notbase64"), 422, "base64"),
        Case("non-ascii-base64", j(image="ä" * 8), 422, "base64"),
        Case("base64-of-text", j(image=_b64(b"hello world, not an image")), 415, "image"),
        Case("empty-image", j(image=""), 422, "image"),
        Case("data-url-not-base64", j(image="data:image/png," + b64), 422, "data URL"),
        Case("gif-image", j(image=_b64(gif.getvalue())), 415, "GIF"),
        Case("bomb-60000", j(image=_b64(png_header(60000, 60000))), 413, "image"),
        Case("bomb-60000-multipart", mp(data=png_header(60000, 60000)), 413, "image"),
        Case("side-too-long", j(image=_b64(png_header(5000, 10))), 422, "5000"),
        Case("pixels-over-cap", j(image=_b64(png_header(4096, 4096))), 413, "pixels"),
        Case("too-small", j(image=_b64(_png(np.zeros((4, 4, 3), np.uint8)))), 422, "image"),
        Case("truncated-png", j(image=_b64(png[:200])), 422, "image"),
        Case("corrupt-idat", j(image=_b64(corrupt_idat)), 422, "image"),
        Case("truncated-jpeg", j(image=_b64(jpeg.getvalue()[:300])), 422, "image"),
        Case("png-signature-only", j(image=_b64(b"\x89PNG\r\n\x1a\n")), (415, 422), "image"),
        # ---------------------------------------------------------------- transport
        Case(
            "text-plain",
            {"content": b"hello", "headers": {"content-type": "text/plain"}},
            415,
            "Content-Type",
        ),
        Case("no-content-type", {"content": b"{}"}, 415, "Content-Type"),
        Case(
            "long-content-type",
            {"content": b"{}", "headers": {"content-type": "x/" + "a" * 2000}},
            415,
            "Content-Type",
        ),
        Case(
            "body-over-limit",
            {"content": b"0" * (MAX_REQUEST_BYTES + 1), "headers": {"content-type": "application/json"}},
            413,
            "limit",
        ),
        Case("get-act", {}, 405, "Method", method="GET"),
        Case("post-health", {}, 405, "Method", path="/health"),
        # ---------------------------------------------------------------- multipart
        Case(
            "multipart-no-image",
            {"data": {"instruction": "x"}, "files": {"other": ("x", b"1")}},
            422,
            "image",
        ),
        Case(
            "multipart-image-as-text",
            {"data": {"instruction": "x", "image": "abc"}, "files": {"z": ("z", b"1")}},
            422,
            "image",
        ),
        Case(
            "multipart-instruction-as-file",
            _multipart_raw([("image", "x.png", png), ("instruction", "i.txt", b"pick")]),
            422,
            "instruction",
        ),
        Case(
            "multipart-two-files",
            _multipart_raw([("image", "a.png", png), ("image2", "b.png", png)]),
            422,
            "image2",
        ),
        Case(
            "multipart-invalid-utf8-instruction",
            _multipart_raw([("image", "x.png", png), ("instruction", None, b"pick \xff\xfe up")]),
            422,
            "instruction",
        ),
        Case(
            "multipart-surrogate-bytes",
            _multipart_raw([("image", "x.png", png), ("instruction", None, b"a\xed\xa0\x80b")]),
            422,
            "instruction",
        ),
        Case(
            "multipart-garbage",
            {"content": b"garbage", "headers": {"content-type": "multipart/form-data; boundary=zz"}},
            (400, 422),
            "",
        ),
        Case(
            "multipart-no-boundary",
            {"content": b"garbage", "headers": {"content-type": "multipart/form-data"}},
            400,
            "multipart",
        ),
        Case("multipart-gif", mp(data=gif.getvalue()), 415, "GIF"),
        Case("multipart-empty-file", mp(data=b""), 422, "image"),
        Case("multipart-action-token", mp("go <act_0><act_1>"), 422, "<act_0>"),
        Case("multipart-nul", mp("pick\x00"), 422, "instruction"),
        Case(
            "multipart-three-files",
            _multipart_raw([("image", "a.png", png), ("b", "b.png", png), ("c", "c.png", png)]),
            422,
            "'b'",
        ),
        Case(
            "multipart-image-twice",
            _multipart_raw(
                [("image", "a.png", png), ("instruction", None, b"pick"), ("image", "b.png", png)]
            ),
            400,
            "'image'",
        ),
        Case(
            "multipart-instruction-twice",
            _multipart_raw(
                [("image", "a.png", png), ("instruction", None, b"a"), ("instruction", None, b"b")]
            ),
            400,
            "'instruction'",
        ),
        Case(
            "multipart-unknown-file-first",
            _multipart_raw([("scan", "s.png", png), ("image", "a.png", png), ("instruction", None, b"pick")]),
            422,
            "'scan'",
        ),
        Case(
            "multipart-unknown-text-field",
            {**mp(), "data": {"instruction": "x", "mode": "fast"}},
            422,
            "mode",
        ),
    ]
    names = [x.name for x in c]
    assert len(names) == len(set(names)), "case names must be unique"
    return c


def valid_request() -> dict[str, Any]:
    return {"json": {"image": _b64(_png(good_image())), "instruction": "pick up the banana"}}


def run(send: Callable[[Case], Any], alive: Callable[[], bool]) -> dict[str, Any]:
    """Send every case; count 4xx, 5xx, wrong 4xx and whether the server is alive after each."""
    counts = {"tried": 0, "4xx": 0, "5xx": 0, "other": 0, "crashes": 0, "wrong": []}
    for case in cases():
        counts["tried"] += 1
        try:
            r = send(case)
        except Exception as e:  # the connection itself failed: the server may be gone
            counts["other"] += 1
            counts["wrong"].append((case.name, f"{type(e).__name__}: {e}"))
            r = None
        if r is not None:
            code = r.status_code
            counts["4xx" if 400 <= code < 500 else "5xx" if code >= 500 else "other"] += 1
            detail = ""
            with contextlib.suppress(ValueError):
                detail = str(r.json().get("detail", ""))
            if code not in case.statuses() or case.needle not in detail:
                counts["wrong"].append((case.name, f"{code} {detail[:120]!r}"))
        if not alive():
            counts["crashes"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    import os
    import socket
    import subprocess
    import time

    import httpx

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default=None, help="a running server (default: start one on the bundled xs)")
    ap.add_argument("--max-batch", default="1", help="--max-batch of the server this starts")
    args = ap.parse_args(argv)
    proc = None
    url = args.url
    if url is None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        from rosa.pretrain import BUNDLED_DIR

        env = dict(os.environ, OMP_NUM_THREADS="1")
        code = "import sys; from rosa.cli import main; sys.argv[0] = 'rosa'; main()"
        ckpt = BUNDLED_DIR / "xs" / "final"
        cmd = [sys.executable, "-c", code, "serve", "--policy", str(ckpt), "--port", str(port)]
        cmd += ["--max-batch", args.max_batch]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        url = f"http://127.0.0.1:{port}"
    http = httpx.Client(base_url=url, timeout=60.0)
    try:
        for _ in range(600):  # the server is up once /health answers
            try:
                if http.get("/health").status_code == 200:
                    break
            except httpx.TransportError:
                if proc is not None and proc.poll() is not None:
                    print(proc.stderr.read().decode(), file=sys.stderr)
                    return 1
                time.sleep(0.2)

        def alive() -> bool:
            if proc is not None and proc.poll() is not None:
                return False
            try:
                return (
                    http.get("/health").status_code == 200
                    and http.post("/act", **valid_request()).status_code == 200
                )
            except httpx.TransportError:
                return False

        counts = run(lambda c: http.request(c.method, c.path, **c.kwargs), alive)
    finally:
        http.close()
        if proc is not None:
            proc.terminate()
            proc.wait(timeout=30)
    print(
        f"tried {counts['tried']}, 4xx {counts['4xx']}, 5xx {counts['5xx']}, other {counts['other']}, "
        f"crashes {counts['crashes']}, unexpected status/message {len(counts['wrong'])}"
    )
    for name, what in counts["wrong"]:
        print(f"  {name}: {what}")
    return 0 if not counts["wrong"] and not counts["5xx"] and not counts["crashes"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
