"""Policy serving latency and throughput: in-process ``predict`` vs ``rosa serve`` over loopback HTTP.

    .venv/bin/python benchmarks/serve.py                       # random-weight `xs` VLA (says so)
    .venv/bin/python benchmarks/serve.py --policy runs/x       # a trained run / checkpoint
    .venv/bin/python benchmarks/serve.py --concurrency 1,4,8 --requests 64 --max-batch 1,8 --device cuda
    .venv/bin/python benchmarks/serve.py --overhead --image-size 1280x720   # zero-cost policy: HTTP + PNG cost only
    .venv/bin/python benchmarks/serve.py --max-batch 1 --concurrency 1 --flood 200   # memory ceiling under a flood
    .venv/bin/python benchmarks/serve.py --soak 30 --out DIR   # a long steady load: leaks, drift, descriptors

The server runs as a separate process through the real CLI (``rosa serve``), so its numbers include process
isolation, HTTP, multipart parsing, PNG encode/decode and the worker-thread hand-off. Figures are printed,
never asserted.

``--soak MINUTES`` runs one server (the first ``--max-batch``) under steady load from 8 clients, each on its own
kept-alive connection: three requests in four valid (multipart PNG and base64 JSON in turn), one in four from the
malformed-request corpus (``tests/serve/corpus.py``, cases over 1 MiB left out). Each minute it reports p50/p99
latency of the valid requests, their errors (anything but 200), the malformed requests answered 5xx or not at all,
and the server's RSS and open file descriptors; at the end RSS at start and end and its slope after the first
(warm-up) minute. Writes ``DIR/soak.json`` and ``DIR/soak.md``.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SOAK_CONCURRENCY = 8
SOAK_INVALID_EVERY = 4  # one request in this many is malformed
SOAK_SAMPLE_S = 5.0  # how often the server's RSS and descriptors are read
SOAK_WARMUP_S = 60.0  # the RSS slope leaves out the first minute (allocator and caches settling)


def _random_xs_checkpoint(directory: Path) -> Path:
    """An untrained `xs` VLA: same compute as a trained one, meaningless actions."""
    from rosa.core import Bounds
    from rosa.model import build_model, get_preset, save_model

    bounds = Bounds(low=(0.3, -0.3, 0.0, -0.5, -0.5, -1.6, 0.0), high=(0.7, 0.3, 0.4, 0.5, 0.5, 1.6, 1.0))
    model, processor = build_model(get_preset("xs"), bounds, ["put the banana in the plate"])
    return save_model(model, processor, directory / "xs-random")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(lat: list[float]) -> str:
    a = np.asarray(lat) * 1000
    return f"p50 {np.percentile(a, 50):7.1f} ms  p99 {np.percentile(a, 99):7.1f} ms"


def bench_local(policy, image: np.ndarray, n: int) -> None:
    for _ in range(3):  # warm-up (first calls allocate)
        policy.predict(image, "put the banana in the plate")
    lat = []
    t0 = time.perf_counter()
    for _ in range(n):
        t = time.perf_counter()
        policy.predict(image, "put the banana in the plate")
        lat.append(time.perf_counter() - t)
    wall = time.perf_counter() - t0
    print(f"in-process predict        c=1  {_stats(lat)}  {n / wall:7.1f} req/s")


def bench_server(url: str, image: np.ndarray, concurrency: int, n: int, label: str, fmt: str = "PNG") -> None:
    from rosa.client import PolicyClient

    clients = [PolicyClient(url, timeout=120, image_format=fmt) for _ in range(concurrency)]
    for c in clients:
        c.predict(image, "put the banana in the plate")  # warm-up + connection set-up

    per = [n // concurrency + (1 if i < n % concurrency else 0) for i in range(concurrency)]

    def run(i: int) -> list[float]:
        lat = []
        for _ in range(per[i]):
            t = time.perf_counter()
            clients[i].predict(image, "put the banana in the plate")
            lat.append(time.perf_counter() - t)
        return lat

    t0 = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as ex:
        lat = [x for part in ex.map(run, range(concurrency)) for x in part]
    wall = time.perf_counter() - t0
    print(f"{label:<25} c={concurrency:<2} {_stats(lat)}  {n / wall:7.1f} req/s")
    for c in clients:
        c.close()


def _peak_rss_mb(pid: int) -> float:
    """The process's peak resident memory (Linux /proc VmHWM), in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def bench_flood(url: str, pid: int, n: int, side: int) -> None:
    """``n`` concurrent requests, each a ``side``² PNG (all zeros: tiny on the wire, ``side``² x 3 bytes once
    decoded). The server's peak RSS shows whether its queue and pixel bounds hold; refusals are 503s."""
    import httpx

    from rosa.serve.schema import encode_image

    png = encode_image(np.zeros((side, side, 3), np.uint8))
    before = _peak_rss_mb(pid)

    def one(_: int) -> int:
        with httpx.Client(base_url=url, timeout=300) as c:
            files = {"image": ("x.png", png, "image/png")}
            return c.post("/act", files=files, data={"instruction": "pick"}).status_code

    with ThreadPoolExecutor(min(n, 64)) as ex:
        codes = list(ex.map(one, range(n)))
    counts = {c: codes.count(c) for c in sorted(set(codes))}
    print(
        f"flood: {n} concurrent {side}x{side} PNGs ({len(png) / 1024:.0f} KB each): answers {counts}; "
        f"server peak RSS {before:.0f} -> {_peak_rss_mb(pid):.0f} MB"
    )


def _proc_status(pid: int) -> tuple[float, int]:
    """The process's resident memory now (MB) and its open file descriptors."""
    rss = float("nan")
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


def _faulty(outcome: str) -> bool:
    """A 5xx or no answer at all. A malformed request's 4xx (or, under a policy without the corpus's context
    and token checks, a 200) is the server doing its job."""
    return not outcome.isdigit() or int(outcome) >= 500


def _slope_per_hour(samples: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of ``(seconds, value)`` samples, per hour; None with fewer than two."""
    if len(samples) < 2:
        return None
    t, v = np.asarray(samples, dtype=np.float64).T
    if np.ptp(t) == 0:
        return None
    return float(np.polyfit(t, v, 1)[0] * 3600)


def _soak_requests(image: np.ndarray) -> tuple[list[dict[str, Any]], list[tuple[str, dict[str, Any]]]]:
    """The valid requests (httpx arguments) and the malformed ones ``(name, arguments)`` the soak cycles through."""
    import httpx

    from rosa.serve.schema import encode_image

    sys.path.insert(0, str(ROOT))  # the malformed-request corpus lives with the tests
    from tests.serve.corpus import cases

    png = encode_image(image)
    instruction = "put the banana in the plate"
    valid = [
        {"files": {"image": ("x.png", png, "image/png")}, "data": {"instruction": instruction}},
        {"json": {"image": base64.b64encode(png).decode(), "instruction": instruction}},
    ]
    invalid = []
    for c in cases():
        size = len(httpx.Request(c.method, f"http://x{c.path}", **c.kwargs).read())
        if size <= 1 << 20:  # the large ones test a limit, not a day's wear; they would dominate the load
            invalid.append((c.name, {"method": c.method, "url": c.path, **c.kwargs}))
    return valid, invalid


def bench_soak(url: str, pid: int, image: np.ndarray, minutes: float, out: Path, about: dict) -> dict:
    """Steady mixed load for ``minutes``; per-minute latency, errors, RSS and descriptors (see the module doc)."""
    import httpx

    valid, invalid = _soak_requests(image)
    records: list[tuple[float, bool, float, str]] = []  # (seconds since start, valid?, latency s, outcome)
    bad_kinds: dict[
        str, int
    ] = {}  # "case: outcome" -> count, for malformed requests answered 5xx or not at all
    lock = threading.Lock()
    stop = threading.Event()
    t0 = time.monotonic()

    def client(i: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as c:
            k = i  # workers start at different places in the cycle
            while not stop.is_set():
                k += 1
                is_valid = k % SOAK_INVALID_EVERY != 0
                if is_valid:
                    name, req = "valid", {"method": "POST", "url": "/act", **valid[k % len(valid)]}
                else:
                    name, req = invalid[(k // SOAK_INVALID_EVERY) % len(invalid)]
                t = time.perf_counter()
                try:
                    outcome = str(c.request(**req).status_code)
                except httpx.HTTPError as e:  # no answer at all: a crash, a reset, a timeout
                    outcome = type(e).__name__
                records.append((time.monotonic() - t0, is_valid, time.perf_counter() - t, outcome))
                if not is_valid and _faulty(outcome):
                    with lock:
                        bad_kinds[f"{name}: {outcome}"] = bad_kinds.get(f"{name}: {outcome}", 0) + 1

    rss0, fds0 = _proc_status(pid)
    samples = [(0.0, rss0, fds0)]
    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(SOAK_CONCURRENCY)]
    for th in threads:
        th.start()
    end = minutes * 60
    per_minute: list[dict[str, Any]] = []
    print(
        f"soak: {minutes:g} min, {SOAK_CONCURRENCY} clients, 1 in {SOAK_INVALID_EVERY} malformed "
        f"({len(invalid)} corpus cases); server RSS {rss0:.0f} MB, {fds0} fds at start"
    )
    print("  min   valid  p50 ms  p99 ms  errors  malformed  bad  RSS MB   fds")
    minute, next_sample = 1, SOAK_SAMPLE_S
    while True:
        now = time.monotonic() - t0
        if now >= next_sample:
            samples.append((now, *_proc_status(pid)))
            next_sample += SOAK_SAMPLE_S
        if now >= (hi := min(minute * 60, end)):
            lo = (minute - 1) * 60
            rows = [r for r in records if lo <= r[0] < hi]
            lat = np.asarray([r[2] for r in rows if r[1]]) * 1000
            row = {
                "minute": minute,
                "valid": int(lat.size),
                "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
                "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
                "valid_errors": sum(1 for r in rows if r[1] and r[3] != "200"),
                "malformed": sum(1 for r in rows if not r[1]),
                "malformed_bad": sum(1 for r in rows if not r[1] and _faulty(r[3])),
                "rss_mb": samples[-1][1],
                "fds": samples[-1][2],
            }
            per_minute.append(row)
            fmt = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
            print(
                f"  {minute:3d} {row['valid']:7d} {fmt(row['p50_ms']):>7} {fmt(row['p99_ms']):>7} "
                f"{row['valid_errors']:7d} {row['malformed']:10d} {row['malformed_bad']:4d} "
                f"{row['rss_mb']:7.0f} {row['fds']:5d}",
                flush=True,
            )
            minute += 1
        if now >= end:
            break
        time.sleep(0.1)
    stop.set()
    for th in threads:
        th.join(timeout=180)
    rss1, fds1 = _proc_status(pid)
    samples.append((time.monotonic() - t0, rss1, fds1))
    valid_outcomes = [r[3] for r in records if r[1] and r[0] < end]
    errors = sorted({o for o in valid_outcomes if o != "200"})
    report = {
        **about,
        "minutes": minutes,
        "concurrency": SOAK_CONCURRENCY,
        "malformed_share": 1 / SOAK_INVALID_EVERY,
        "corpus_cases": len(invalid),
        "per_minute": per_minute,
        "valid_requests": len(valid_outcomes),
        "valid_errors": sum(o != "200" for o in valid_outcomes),
        "valid_error_kinds": errors,
        "malformed_bad": sum(row["malformed_bad"] for row in per_minute),
        "malformed_bad_kinds": dict(sorted(bad_kinds.items())),
        "rss_mb": {
            "start": rss0,
            "end": rss1,
            "slope_mb_per_hour_after_warmup": _slope_per_hour(
                [(t, r) for t, r, _ in samples if t >= SOAK_WARMUP_S]
            ),
        },
        "fds": {"start": fds0, "end": fds1, "max": max(f for _, _, f in samples)},
        "samples": [{"s": round(t, 1), "rss_mb": r, "fds": f} for t, r, f in samples],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "soak.md").write_text(soak_markdown(report))
    slope = report["rss_mb"]["slope_mb_per_hour_after_warmup"]
    for kind, n in report["malformed_bad_kinds"].items():
        print(f"  malformed answered 5xx or not at all: {kind} x{n}")
    print(
        f"soak: {report['valid_requests']} valid requests, {report['valid_errors']} errors"
        f"{f' {errors}' if errors else ''}; {report['malformed_bad']} malformed answered 5xx or not at all; RSS {rss0:.0f} -> "
        f"{rss1:.0f} MB (slope after warm-up: {'-' if slope is None else f'{slope:+.1f} MB/h'}); fds {fds0} -> "
        f"{fds1} (max {report['fds']['max']}); wrote {out / 'soak.json'} and {out / 'soak.md'}"
    )
    return report


def soak_markdown(report: dict[str, Any]) -> str:
    fmt = lambda v: "-" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v))  # noqa: E731
    rss, fds = report["rss_mb"], report["fds"]
    slope = rss["slope_mb_per_hour_after_warmup"]
    lines = [
        "# Serving soak (benchmarks/serve.py --soak)",
        "",
        f"Policy: {report['policy']}; image {report['image']}; server --max-batch {report['max_batch']}; "
        f"{report['cpus']} CPUs. {report['minutes']:g} min, {report['concurrency']} clients on kept-alive "
        f"connections, 1 request in {round(1 / report['malformed_share'])} malformed "
        f"({report['corpus_cases']} corpus cases).",
        "",
        "| minute | valid | p50 ms | p99 ms | errors (valid) | malformed | malformed 5xx/none | RSS MB | fds |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["per_minute"]:
        lines.append(
            f"| {r['minute']} | {r['valid']} | {fmt(r['p50_ms'])} | {fmt(r['p99_ms'])} | {r['valid_errors']} | "
            f"{r['malformed']} | {r['malformed_bad']} | {fmt(r['rss_mb'])} | {r['fds']} |"
        )
    lines += [
        "",
        f"- valid requests: {report['valid_requests']}, errors: {report['valid_errors']}"
        + (f" {report['valid_error_kinds']}" if report["valid_error_kinds"] else ""),
        f"- RSS: {fmt(rss['start'])} MB at start, {fmt(rss['end'])} MB at the end; slope after the warm-up "
        f"minute: {'-' if slope is None else f'{slope:+.1f} MB/h'}",
        f"- open file descriptors: {fds['start']} at start, {fds['end']} at the end, {fds['max']} at most",
    ]
    if report["malformed_bad_kinds"]:
        lines += ["", "Malformed requests answered 5xx or not at all:", ""]
        lines += [f"- {k}: {n}" for k, n in report["malformed_bad_kinds"].items()]
    return "\n".join(lines) + "\n"


class ConstantPolicy:
    """Costs nothing: isolates the serving overhead (PNG, HTTP, multipart, worker hand-off)."""

    def predict(self, image, instruction):
        if isinstance(instruction, str):
            return np.zeros(7, np.float32)
        return np.zeros((len(instruction), 7), np.float32)


def _serve_constant(port: int, max_batch: int, max_connections: int | None) -> None:
    from rosa.serve.config import ServerConfig
    from rosa.serve.schema import Limits
    from rosa.serve.server import serve

    limits = Limits() if max_connections is None else Limits(max_connections_per_address=max_connections)
    serve(ConstantPolicy(), ServerConfig(port=port, max_batch=max_batch, limits=limits), source="constant")


def start_server(
    policy_dir: str | None, port: int, max_batch: int, device: str, max_connections: int | None = None
) -> subprocess.Popen:
    from rosa.client import PolicyClient

    cap = [] if max_connections is None else ["--max-connections-per-address", str(max_connections)]
    if policy_dir is None:
        cmd = [sys.executable, __file__, "--_serve-constant", str(port), "--max-batch", str(max_batch), *cap]
    else:
        rosa = Path(sys.executable).with_name("rosa")
        cmd = [
            str(rosa),
            "serve",
            "--policy",
            policy_dir,
            "--port",
            str(port),
            "--max-batch",
            str(max_batch),
            "--device",
            device,
            *cap,
        ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=os.environ.copy())
    deadline = time.monotonic() + 180
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"rosa serve exited: {proc.stderr.read().decode()[-2000:]}")
        try:
            PolicyClient(f"http://127.0.0.1:{port}", timeout=2).health()
            return proc
        except ConnectionError:
            if time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError("rosa serve did not come up in 180 s") from None
            time.sleep(0.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", help="run or checkpoint directory (default: a random-weight xs VLA)")
    ap.add_argument(
        "--image-size", default="128", help="N (square, sim default 128) or WxH, e.g. 1280x720 (D435i)"
    )
    ap.add_argument("--requests", type=int, default=48, help="requests per measurement")
    ap.add_argument("--concurrency", default="1,4,8", help="comma-separated client counts")
    ap.add_argument("--max-batch", default="1,8", help="comma-separated server --max-batch values")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--format", default="PNG", choices=["PNG", "JPEG"], help="image encoding on the wire")
    ap.add_argument(
        "--overhead", action="store_true", help="zero-cost policy: measure the serving overhead only"
    )
    ap.add_argument("--flood", type=int, default=0, help="also send this many concurrent large images")
    ap.add_argument("--flood-side", type=int, default=2048, help="side of the flood's square PNGs (px)")
    ap.add_argument(
        "--max-connections-per-address",
        type=int,
        default=None,
        help="the server's per-address connection cap (default: its own; a flood raises it to its size, since "
        "all of it comes from this one address)",
    )
    ap.add_argument("--soak", type=float, default=0.0, metavar="MINUTES", help="steady mixed load instead")
    ap.add_argument("--out", type=Path, default=None, help="directory for soak.json and soak.md (--soak)")
    ap.add_argument("--_serve-constant", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._serve_constant is not None:
        _serve_constant(
            args._serve_constant, int(args.max_batch.split(",")[0]), args.max_connections_per_address
        )
        return
    if args.soak and args.out is None:
        ap.error("--soak needs --out DIR (where soak.json and soak.md go)")

    import torch

    from rosa.policy import load_policy

    tmp = tempfile.TemporaryDirectory()
    if args.overhead:
        policy_dir, what = None, "CONSTANT (zero-cost) policy: serving overhead only"
    elif args.policy:
        policy_dir, what = args.policy, f"checkpoint {args.policy}"
    else:
        policy_dir, what = (
            str(_random_xs_checkpoint(Path(tmp.name))),
            "RANDOM-WEIGHT xs VLA (no trained run given)",
        )
    rng = np.random.default_rng(0)
    w, _, h = args.image_size.partition("x")
    w, h = int(w), int(h or w)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    print(
        f"policy: {what}; image {w}x{h} (random noise: worst case for PNG); device {args.device}; "
        f"torch threads {torch.get_num_threads()}; {os.cpu_count()} CPUs"
    )

    if args.soak:
        mb = int(args.max_batch.split(",")[0])
        port = _free_port()
        proc = start_server(policy_dir, port, mb, args.device, args.max_connections_per_address)
        try:
            from rosa.client import PolicyClient

            with PolicyClient(f"http://127.0.0.1:{port}", timeout=120) as warm:
                warm.predict(image, "put the banana in the plate")  # the first call allocates
            about = {
                "policy": what,
                "image": f"{w}x{h}",
                "max_batch": mb,
                "device": args.device,
                "cpus": os.cpu_count(),
            }
            bench_soak(f"http://127.0.0.1:{port}", proc.pid, image, args.soak, args.out, about)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        tmp.cleanup()
        return

    policy = ConstantPolicy() if policy_dir is None else load_policy(policy_dir, device=args.device)
    bench_local(policy, image, args.requests)
    del policy

    for mb in (int(v) for v in args.max_batch.split(",")):
        port = _free_port()
        cap = args.max_connections_per_address
        if args.flood:
            cap = max(cap or 0, min(args.flood, 64) + 16)  # the flood's connections, plus the clients'
        proc = start_server(policy_dir, port, mb, args.device, cap)
        try:
            for c in (int(v) for v in args.concurrency.split(",")):
                label = f"HTTP {args.format} max_batch={mb}"
                bench_server(f"http://127.0.0.1:{port}", image, c, args.requests, label, args.format)
            if args.flood:
                bench_flood(f"http://127.0.0.1:{port}", proc.pid, args.flood, args.flood_side)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    tmp.cleanup()


if __name__ == "__main__":
    main()
