"""Policy latency: ms per action for a preset, our constrained KV-cache decoding vs ``generate()``.

    .venv/bin/python benchmarks/policy.py --preset xs --threads 1

Figures are medians over ``--reps`` calls. Random weights (latency does not depend on them: exactly 7 tokens are decoded either way). ``generate()`` gets a
logits processor that masks everything but the action tokens, so both decode the same thing; the script checks
that they return the same bins.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np
import torch
from transformers import LogitsProcessor, LogitsProcessorList

from rosa.core import Bounds
from rosa.model import build_vla, get_preset
from rosa.policy import VLAPolicy


class ActionOnly(LogitsProcessor):
    def __init__(self, action_ids: torch.Tensor) -> None:
        self.action_ids = action_ids

    def __call__(self, input_ids: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        masked = torch.full_like(scores, -float("inf"))
        masked[:, self.action_ids] = scores[:, self.action_ids]
        return masked


def generate_bins(policy: VLAPolicy, images, instructions) -> np.ndarray:
    batch = policy.processor.encode_prompts(images, instructions)
    batch.pop("position_ids")  # generate() derives positions from the attention mask
    aid = policy.action_ids
    out = policy.model.generate(
        **batch,
        max_new_tokens=7,
        min_new_tokens=7,
        do_sample=False,
        num_beams=1,
        logits_processor=LogitsProcessorList([ActionOnly(aid)]),
        pad_token_id=policy.processor.ids.pad,
        eos_token_id=None,
    )
    new = out[:, -7:]
    lookup = {int(t): i for i, t in enumerate(aid.tolist())}
    return np.array([[lookup[int(t)] for t in row] for row in new])


def timeit(fns: dict[str, Callable[[], object]], reps: int) -> dict[str, tuple[float, float]]:
    """Median (wall, process-CPU) seconds per call of each function, interleaved call by call so that load
    from other processes hits every method alike. On a shared machine the CPU time is the fairer latency figure
    (it excludes time spent descheduled); on an idle machine with one thread the two agree."""
    for fn in fns.values():
        fn()  # warm-up
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: (float(np.median(wall[k])), float(np.median(cpu[k]))) for k in fns}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="xs")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 16])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    t = rng.uniform(-0.3, 0.3, (64, 7)).astype(np.float32)
    t[:, 6] = rng.integers(0, 2, 64)
    instruction = "pick up the red cube and place it on the plate"
    model, processor = build_vla(get_preset(args.preset), Bounds.fit(t), [instruction])
    policy = VLAPolicy(model, processor)  # lean incremental steps (the default for Qwen2)
    generic = VLAPolicy(model, processor, lean=False)  # same prefill, steps through forward(cache=...)
    size = processor.image.size
    n_params = sum(p.numel() for p in model.parameters())
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(
        f"preset={args.preset} params={n_params / 1e6:.2f}M image={size}px visual_tokens={processor.num_image_tokens} "
        f"threads={torch.get_num_threads()} reps={args.reps}"
    )
    for b in args.batch:
        images = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(b)]
        instructions = [instruction] * b
        ref = generate_bins(policy, images, instructions)
        same = np.array_equal(policy.predict_bins(images, instructions), ref) and np.array_equal(
            generic.predict_bins(images, instructions), ref
        )
        with torch.inference_mode():
            t = timeit(
                {
                    "ours": lambda images=images, instructions=instructions: policy.predict(
                        images, instructions
                    ),
                    "loop": lambda images=images, instructions=instructions: generic.predict(
                        images, instructions
                    ),
                    "gen": lambda images=images, instructions=instructions: generate_bins(
                        policy, images, instructions
                    ),
                },
                args.reps,
            )
        ours, loop, gen = t["ours"], t["loop"], t["gen"]
        for k, what in enumerate(("wall", "cpu ")):
            print(
                f"batch={b:3d} {what}  ours {ours[k] * 1e3 / b:6.2f} ms/action ({ours[k] * 1e3:6.1f} ms/call)  "
                f"generic loop {loop[k] * 1e3 / b:6.2f}  generate() {gen[k] * 1e3 / b:6.2f} ms/action  "
                f"speed-up vs generate() x{gen[k] / ours[k]:4.2f}  same bins: {same}"
            )


if __name__ == "__main__":
    main()
