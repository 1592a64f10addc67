"""Policy serving latency and throughput: in-process ``predict`` vs ``rosa serve`` over loopback HTTP.

    .venv/bin/python benchmarks/serve.py                       # random-weight `xs` VLA (says so)
    .venv/bin/python benchmarks/serve.py --policy runs/x       # a trained run / checkpoint
    .venv/bin/python benchmarks/serve.py --concurrency 1,4,8 --requests 64 --max-batch 1,8 --device cuda
    .venv/bin/python benchmarks/serve.py --overhead --image-size 1280x720   # zero-cost policy: HTTP + PNG cost only
    .venv/bin/python benchmarks/serve.py --max-batch 1 --concurrency 1 --flood 200   # memory ceiling under a flood

The server runs as a separate process through the real CLI (``rosa serve``), so its numbers include process
isolation, HTTP, multipart parsing, PNG encode/decode and the worker-thread hand-off. Figures are printed,
never asserted.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np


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


class ConstantPolicy:
    """Costs nothing: isolates the serving overhead (PNG, HTTP, multipart, worker hand-off)."""

    def predict(self, image, instruction):
        if isinstance(instruction, str):
            return np.zeros(7, np.float32)
        return np.zeros((len(instruction), 7), np.float32)


def _serve_constant(port: int, max_batch: int) -> None:
    from rosa.serve.server import ServerConfig, serve

    serve(ConstantPolicy(), ServerConfig(port=port, max_batch=max_batch), source="constant")


def start_server(policy_dir: str | None, port: int, max_batch: int, device: str) -> subprocess.Popen:
    from rosa.client import PolicyClient

    if policy_dir is None:
        cmd = [sys.executable, __file__, "--_serve-constant", str(port), "--max-batch", str(max_batch)]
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
    ap.add_argument("--_serve-constant", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._serve_constant is not None:
        _serve_constant(args._serve_constant, int(args.max_batch.split(",")[0]))
        return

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

    policy = ConstantPolicy() if policy_dir is None else load_policy(policy_dir, device=args.device)
    bench_local(policy, image, args.requests)
    del policy

    for mb in (int(v) for v in args.max_batch.split(",")):
        port = _free_port()
        proc = start_server(policy_dir, port, mb, args.device)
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
