"""Which patch-token ViT for the tiny LLaVA: phase-1 localisation error and training cost, per patch size and
LLaVA feature layer, on the benchmark's VQA scenes.

    # the xs-objects recipe (the arm at home, no gripper question, where answers in text); its VQA set is P/data
    rosa pretrain --out P --seed 300000000 --arm-fraction 0 --where-answer text
    PYTHONPATH=src python benchmarks/patch_tower.py --vqa P/data --out outputs/patch_tower \\
        [--configs keypoint,16:-2,12:-2,8:-2,12:-1] [--steps 1500] [--threads 1]

A config ``P:L`` is the ``xs-clip`` preset (a from-scratch CLIP ViT: 4 layers, width 128, 96 px) with patch size
``P`` and ``vision_feature_layer`` ``L`` (LLaVA-1.5 reads the penultimate layer, ``-2``; CLS dropped, the
``default`` strategy); ``keypoint`` is the ``xs`` keypoint tower, for reference. Each config runs phase 1 of
pretraining (:func:`rosa.pretrain.tower_phase.pretrain_tower`: the recipe's steps, learning rate, batch and seed)
and reports the validation scenes' pixel error of the named object's position (mean and median, 96 px images).
Cost: CPU seconds per phase-1 step and per whole-VLA training step (forward and backward of a VQA batch, the image
tokens in the LM's sequence), each as a ratio to the keypoint tower's, measured in this one run. CPU seconds, not
wall time: on a shared machine they are the fair comparison. Finished configs are cached in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from rosa.model import build_vla, get_preset
from rosa.model.config import ModelConfig
from rosa.model.tower import num_image_tokens
from rosa.pretrain import PretrainConfig, load_vqa
from rosa.pretrain.dataset import PLACEHOLDER_BOUNDS, VQACollator
from rosa.pretrain.tower_phase import pretrain_tower


def model_config(name: str) -> ModelConfig:
    """``keypoint`` -> the xs preset; ``P:L`` -> xs-clip with patch size P and feature layer L."""
    if name == "keypoint":
        return get_preset("xs")
    try:
        patch, layer = (int(x) for x in name.split(":"))
    except ValueError:
        raise SystemExit(
            f"--configs: expected 'keypoint' or 'PATCH:LAYER' such as '16:-2', got {name!r}"
        ) from None
    base = get_preset("xs-clip")
    if base.image_size % patch:
        raise SystemExit(f"--configs {name}: the patch size must divide the image size {base.image_size}")
    return replace(
        base,
        name=f"xs-vit-p{patch}-l{layer}",
        vit=replace(base.vit, patch_size=patch),
        vision_feature_layer=layer,
    )


def step_cost(model, collator, rows: list[dict], steps: int) -> float:
    """CPU seconds per forward + backward of the whole VLA on ``rows`` (median over ``steps`` after one warm-up)."""
    batch = collator(rows)
    times = []
    for _ in range(steps + 1):
        t = time.process_time()
        model(**batch).loss.backward()
        times.append(time.process_time() - t)
        model.zero_grad(set_to_none=True)
    return float(np.median(times[1:]))


def run_config(name: str, data, corpus: list[str], args) -> dict:
    mcfg = model_config(name)
    torch.manual_seed(0)
    model, processor = build_vla(mcfg, PLACEHOLDER_BOUNDS, corpus)
    rows = data.table.rows(data.train_actions[: args.batch_size])
    vla_step = step_cost(model, VQACollator(processor), rows, args.cost_steps)
    recipe = PretrainConfig(out=str(args.out))
    t = time.process_time()
    metrics = pretrain_tower(
        model.model.vision_tower, processor, data, args.steps, recipe.tower_lr, recipe.tower_batch_size,
        recipe.seed, progress=not args.no_progress, feature_layer=model.config.vision_feature_layer,
        strategy=model.config.vision_feature_select_strategy,
    )  # fmt: skip
    cpu = time.process_time() - t
    return {
        "config": name,
        "image_tokens": num_image_tokens(
            model.config.vision_config, model.config.vision_feature_select_strategy
        ),
        "tower_parameters": int(sum(p.numel() for p in model.model.vision_tower.parameters())),
        "phase1_steps": args.steps,
        "val_pixel_error_before": metrics["val_pixel_error_before"],
        "val_pixel_error_after": metrics["val_pixel_error_after"],
        "phase1_cpu_s_per_step": cpu / max(1, args.steps),
        "vla_step_cpu_s": vla_step,
        "threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vqa", required=True, help="A VQA set (rosa pretrain's P/data).")
    ap.add_argument("--out", type=Path, default=Path("outputs/patch_tower"))
    ap.add_argument("--configs", default="keypoint,16:-2,12:-2,8:-2,12:-1")
    ap.add_argument("--steps", type=int, default=PretrainConfig(out="x").tower_steps, help="Phase-1 steps.")
    ap.add_argument("--batch-size", type=int, default=16, help="Batch of the whole-VLA cost measurement.")
    ap.add_argument("--cost-steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    recipe = PretrainConfig(out=str(args.out))
    data = load_vqa(args.vqa, recipe.seed, recipe.val_fraction)
    corpus = sorted(set(data.table.instructions) | {a for a in data.table.answers if "<act_" not in a})
    results = []
    for name in args.configs.split(","):
        path = args.out / f"{name.replace(':', '_')}.json"
        if path.is_file() and json.loads(path.read_text()).get("phase1_steps") == args.steps:
            results.append(json.loads(path.read_text()))
            continue
        print(f"[patch_tower] {name} ...", file=sys.stderr, flush=True)
        r = run_config(name, data, corpus, args)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(r, indent=1))
        tmp.replace(path)  # atomic: a killed run leaves no half-written result
        results.append(r)
    ref = next((r for r in results if r["config"] == "keypoint"), None)

    def cost(r: dict, key: str) -> str:
        return f"{r[key]:.3f}" + (f" ({r[key] / ref[key]:.2f}x)" if ref else "")

    print(
        "| tower | image tokens | phase-1 val error, mean / median (px) | phase-1 CPU s/step | VLA step CPU s |"
    )
    print("|---|---|---|---|---|")
    for r in results:
        mean, median = r["val_pixel_error_after"]
        print(
            f"| {r['config']} | {r['image_tokens']} | {mean:.2f} / {median:.2f} | "
            f"{cost(r, 'phase1_cpu_s_per_step')} | {cost(r, 'vla_step_cpu_s')} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
