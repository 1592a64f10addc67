"""The prepared GPU check: one short script to run once on a lent CUDA GPU (an H100), in at most 8 minutes.

    python benchmarks/gpu.py --out DIR [--layers 4] [--steps 6] [--batch-size 8] [--budget-s 420]
    python benchmarks/gpu.py --out DIR --smoke     # the same phases on a tiny model, on the CPU too

Without a CUDA device (and without ``--smoke``) it prints "no CUDA device" and exits 0.

The model is the ``paper`` preset's shape at reduced depth: a CLIP ViT-L/14-336 tower (1024 wide, 16 heads,
336 px, penultimate layer, CLS dropped) and a Qwen2.5-7B-shaped LM (3584 wide, 28 heads, 4 KV heads, MLP 18944),
each ``--layers`` deep, random weights (the GPU machine reaches no network, so nothing is downloaded; the vocabulary
is the tiny tokenizer's), bf16. Phases, each through ``rosa.train.train`` on a synthetic dataset and each isolated
(a failure is recorded in the report and the next phase runs):

1. ``plain`` and ``checkpointing``: ``--steps`` full fine-tuning steps without and with
   ``TrainConfig.gradient_checkpointing``; reported: the peak CUDA memory ratio (checkpointing / plain), the
   throughput ratio, and whether the first step's loss agrees.
2. ``policy``: constrained decoding (rosa.policy.VLAPolicy) vs ``generate()`` restricted to the action tokens, on
   the plain run's checkpoint, batch 1 and 8: the latency ratio and whether both give the same bins.
3. ``lora``: a LoRA run on the full-precision base.
4. ``lora-4bit`` (only if bitsandbytes is installed): the LM saved with ``save_pretrained`` and loaded back through
   ``lm_id`` with ``load_in="4bit"`` (BitsAndBytesConfig + prepare_model_for_kbit_training), LoRA on it. Its
   checkpoint save is part of the phase, so a failure there shows in the report too.

As in the other benchmarks, ratios are measured within this one run on one device; the absolute figures (MiB,
samples/s, ms) are this device's only. Peak memory is ``torch.cuda.max_memory_allocated`` over a whole phase
(build, steps and the final checkpoint save) above what was allocated before it. Phases start only while the
elapsed time is under ``--budget-s``, so the script ends in time. Writes ``DIR/gpu.json`` and ``DIR/gpu.md``.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
INSTRUCTION = "put the banana in the bowl"


def _bench_module(name: str):
    """A sibling benchmark script as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"bench_{name}", HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def say(msg: str) -> None:
    print(f"[gpu {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def model_extra(layers: int, smoke: bool) -> dict[str, Any]:
    """TrainConfig.extra turning the ``paper`` preset into its shape at ``layers`` depth, built from config."""
    from rosa.model.config import LMSettings, ViTTowerSettings

    if smoke:  # the same structure, small enough for a CPU
        vit = ViTTowerSettings(
            patch_size=14, hidden_size=64, num_layers=layers, num_heads=4, intermediate_size=128
        )
        lm = LMSettings(
            hidden_size=128, num_layers=layers, num_heads=4, num_kv_heads=2, intermediate_size=256
        )
        return {"vision_id": None, "lm_id": None, "image_size": 112, "vit": vit, "lm": lm, "dtype": "float32"}
    vit = ViTTowerSettings(
        patch_size=14, hidden_size=1024, num_layers=layers, num_heads=16, intermediate_size=4096
    )
    lm = LMSettings(
        hidden_size=3584,
        num_layers=layers,
        num_heads=28,
        num_kv_heads=4,
        intermediate_size=18944,
        max_position_embeddings=2048,  # 576 image tokens + the prompt
        tie_word_embeddings=False,
    )
    return {"vision_id": None, "lm_id": None, "vit": vit, "lm": lm}


def save_lm(extra: dict[str, Any], path: Path) -> Path:
    """The Qwen2-shaped LM of ``extra`` with the tiny tokenizer, as a ``save_pretrained`` directory to load by
    ``lm_id`` (so that the quantised load goes through ``from_pretrained``, as for a hub LM)."""
    from rosa.model import get_preset
    from rosa.model.build import _tiny_lm
    from rosa.model.text import build_tiny_tokenizer, instruction_corpus

    cfg = get_preset("paper").replace(**extra)
    tokenizer = build_tiny_tokenizer(instruction_corpus([INSTRUCTION]), bins=cfg.bins)
    lm = _tiny_lm(cfg, tokenizer).to(torch.bfloat16)
    lm.save_pretrained(path)
    tokenizer.save_pretrained(path)
    return path


def peak_mib(fn: Callable[[], Any]) -> tuple[Any, float | None]:
    """``fn()`` and its peak CUDA allocation above the level before it (MiB; None without CUDA)."""
    gc.collect()
    if not torch.cuda.is_available():
        return fn(), None
    torch.cuda.empty_cache()
    torch.cuda.reset_peak_memory_stats()
    base = torch.cuda.memory_allocated()
    out = fn()
    return out, (torch.cuda.max_memory_allocated() - base) / 2**20


def metrics(run: Path) -> dict[str, Any]:
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in recs if "loss" in r and "event" not in r]
    sps = [r["samples_per_s"] for r in steps[1:]] or [r["samples_per_s"] for r in steps]  # first: warm-up
    return {"losses": [r["loss"] for r in steps], "samples_per_s": statistics.median(sps)}


def train_phase(name: str, data: Path, root: Path, args: argparse.Namespace, **kw) -> dict[str, Any]:
    from rosa.train import TrainConfig, train

    cfg = TrainConfig(
        data=(str(data),),
        out=str(root / name),
        preset="paper",
        max_steps=args.steps,
        batch_size=args.batch_size,
        val_fraction=0.0,  # a memory and speed check, not a learning one
        save_epoch_checkpoints=False,
        save_every_steps=10**6,
        log_every_steps=1,
        lr=1e-5,
        progress=False,
        **kw,
    )
    t0 = time.perf_counter()
    run, peak = peak_mib(lambda: train(cfg))
    out = {"peak_mib": peak, "wall_s": time.perf_counter() - t0, **metrics(run)}
    resolved = json.loads((run / "train_config.json").read_text())["resolved"]
    out["parameters"] = resolved["model"].get("parameters")
    out["trainable_parameters"] = resolved["model"].get("trainable_parameters")
    out["checkpointed"] = resolved["model"].get("gradient_checkpointing", [])
    out["mixed_precision"] = resolved["mixed_precision"]
    out["run"] = str(run)
    return out


def policy_phase(run: Path, device: str, reps: int) -> dict[str, Any]:
    from rosa.policy import VLAPolicy

    bench = _bench_module("policy")
    policy = VLAPolicy.from_pretrained(run, device=device)
    size = policy.processor.image.size
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    for b in (1, 8):
        images = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(b)]
        texts = [INSTRUCTION] * b
        same = bool(
            np.array_equal(policy.predict_bins(images, texts), bench.generate_bins(policy, images, texts))
        )

        def ours(images=images, texts=texts) -> None:
            policy.predict(images, texts)
            if device == "cuda":
                torch.cuda.synchronize()

        def gen(images=images, texts=texts) -> None:
            bench.generate_bins(policy, images, texts)
            if device == "cuda":
                torch.cuda.synchronize()

        with torch.inference_mode():
            t = bench.timeit({"ours": ours, "generate": gen}, reps)
        out[f"batch{b}"] = {
            "ours_ms_per_call": t["ours"][0] * 1e3,
            "generate_ms_per_call": t["generate"][0] * 1e3,
            "speedup_vs_generate": t["generate"][0] / t["ours"][0],
            "same_bins": same,
        }
    return out


def summarise(report: dict[str, Any]) -> dict[str, Any]:
    """The ratios of one run: checkpointing / plain peak memory and throughput, first-step loss agreement."""
    p, c = report["phases"].get("plain", {}), report["phases"].get("checkpointing", {})
    out: dict[str, Any] = {}
    if "losses" in p and "losses" in c:
        if p.get("peak_mib") and c.get("peak_mib"):
            out["checkpointing_peak_memory_ratio"] = c["peak_mib"] / p["peak_mib"]
        out["checkpointing_throughput_ratio"] = c["samples_per_s"] / p["samples_per_s"]
        out["first_step_loss_abs_diff"] = abs(c["losses"][0] - p["losses"][0])
    for name in ("lora", "lora-4bit"):
        q = report["phases"].get(name, {})
        if q.get("peak_mib") and p.get("peak_mib"):
            out[f"{name}_peak_memory_ratio_vs_plain"] = q["peak_mib"] / p["peak_mib"]
    return out


def markdown(report: dict[str, Any]) -> str:
    fmt = lambda v: "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = [
        "# GPU check (benchmarks/gpu.py)",
        "",
        f"Device: {report['device']}; torch {report['torch']}; model: {report['model']}.",
        "Ratios are within this run; absolute figures are this device's only.",
        "",
        "| phase | status | peak MiB | samples/s | first loss | trainable params | checkpointed | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, ph in report["phases"].items():
        if name == "policy":
            continue
        status = "ok" if "error" not in ph else ("skipped" if ph.get("skipped") else "FAILED")
        first = ph["losses"][0] if ph.get("losses") else None
        lines.append(
            f"| {name} | {status} | {fmt(ph.get('peak_mib'))} | {fmt(ph.get('samples_per_s'))} | {fmt(first)} | "
            f"{fmt(ph.get('trainable_parameters'))} | {', '.join(ph.get('checkpointed', [])) or '-'} | "
            f"{fmt(ph.get('wall_s'))} |"
        )
    pol = report["phases"].get("policy", {})
    if "error" not in pol and pol:
        lines += [
            "",
            "| policy batch | ours ms/call | generate() ms/call | speed-up | same bins |",
            "|---|---|---|---|---|",
        ]
        for b, r in pol.items():
            lines.append(
                f"| {b} | {fmt(r['ours_ms_per_call'])} | {fmt(r['generate_ms_per_call'])} | "
                f"{fmt(r['speedup_vs_generate'])} | {r['same_bins']} |"
            )
    lines += ["", "Ratios:", ""] + [f"- {k}: {fmt(v)}" for k, v in report["summary"].items()]
    errors = {k: v["error"] for k, v in report["phases"].items() if "error" in v}
    if errors:
        lines += ["", "Errors / skips:", ""] + [f"- {k}: {v}" for k, v in errors.items()]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="Directory for gpu.json and gpu.md.")
    ap.add_argument(
        "--layers", type=int, default=4, help="Depth of the tower and of the LM (paper: 24 and 28)."
    )
    ap.add_argument("--steps", type=int, default=6, help="Optimizer steps per training phase.")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--reps", type=int, default=10, help="Timed calls per policy measurement.")
    ap.add_argument("--budget-s", type=float, default=420.0, help="Start no phase after this many seconds.")
    ap.add_argument("--smoke", action="store_true", help="A tiny model, on the CPU if there is no GPU.")
    args = ap.parse_args()
    cuda = torch.cuda.is_available()
    if not cuda and not args.smoke:
        print("no CUDA device")
        return 0
    t_start = time.perf_counter()
    device = "cuda" if cuda else "cpu"
    extra = model_extra(2 if args.smoke else args.layers, args.smoke)
    report: dict[str, Any] = {
        "device": torch.cuda.get_device_name(0) if cuda else "cpu (smoke)",
        "torch": torch.__version__,
        "model": f"paper-shaped, {2 if args.smoke else args.layers} layers{' (smoke: tiny widths)' if args.smoke else ''}",
        "args": {k: str(v) for k, v in vars(args).items()},
        "phases": {},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    have_bnb = importlib.util.find_spec("bitsandbytes") is not None

    with tempfile.TemporaryDirectory(prefix="rosa-gpu-") as tmp:
        root = Path(tmp)
        say(f"{report['device']}: writing a synthetic dataset")
        data = _bench_module("train").synthetic_dataset(root, n=8 * args.batch_size, size=64)

        def phase(name: str, fn: Callable[[], dict[str, Any]], skip: str | None = None) -> None:
            elapsed = time.perf_counter() - t_start
            if skip is None and elapsed > args.budget_s:
                skip = f"out of time ({elapsed:.0f} s > --budget-s {args.budget_s:.0f})"
            if skip is not None:
                report["phases"][name] = {"error": skip, "skipped": True}
                say(f"{name}: skipped ({skip})")
                return
            say(f"{name}: start")
            try:
                report["phases"][name] = fn()
                say(f"{name}: done {json.dumps(_brief(report['phases'][name]))}")
            except Exception as e:  # one failing phase must not lose the others' figures
                report["phases"][name] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"}
                say(f"{name}: FAILED\n{traceback.format_exc()}")
            gc.collect()
            if cuda:
                torch.cuda.empty_cache()

        phase("plain", lambda: train_phase("plain", data, root, args, extra=extra))
        phase(
            "checkpointing",
            lambda: train_phase("checkpointing", data, root, args, extra=extra, gradient_checkpointing=True),
        )
        plain_ok = "error" not in report["phases"].get("plain", {"error": ""})
        phase(
            "policy",
            lambda: policy_phase(root / "plain", device, 3 if args.smoke else args.reps),
            skip=None if plain_ok else "the plain run failed",
        )
        phase("lora", lambda: train_phase("lora", data, root, args, extra=extra, lora=True))

        def lora_4bit() -> dict[str, Any]:
            lm_dir = save_lm(extra, root / "lm")
            return train_phase(
                "lora-4bit",
                data,
                root,
                args,
                extra={**extra, "lm_id": str(lm_dir)},
                lora=True,
                load_in="4bit",
            )

        no_4bit = (
            None if cuda and have_bnb else ("no CUDA device" if not cuda else "bitsandbytes is not installed")
        )
        phase("lora-4bit", lora_4bit, skip=no_4bit)
        report["summary"] = summarise(report)
        report["wall_s"] = time.perf_counter() - t_start
        (args.out / "gpu.json").write_text(json.dumps(report, indent=2) + "\n")
        (args.out / "gpu.md").write_text(markdown(report))
    say(f"wrote {args.out / 'gpu.json'} and {args.out / 'gpu.md'} in {report['wall_s']:.0f} s")
    print(markdown(report))
    return 0


def _brief(ph: dict[str, Any]) -> dict[str, Any]:
    keep = ("peak_mib", "samples_per_s", "wall_s")
    out = {k: round(v, 2) for k, v in ph.items() if k in keep and isinstance(v, float)}
    if "losses" in ph:
        out["first_loss"] = round(ph["losses"][0], 4)
    return out


if __name__ == "__main__":
    sys.exit(main())
