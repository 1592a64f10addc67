"""The pretrained tiny VLMs shipped in the package, found by the recipe that made them."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from rosa.model.locate import bundled_dir
from rosa.pretrain.config import VQA_TASKS, PretrainConfig

BUNDLED_DIR = bundled_dir()
"""Pretrained tiny VLMs shipped in the package: ``bundled/<preset>/`` holds a ``rosa pretrain`` checkpoint
(``final/``) beside ``recipe.json`` (the PretrainConfig fields that fix its content) and the run's
``tower_pretrain.json`` and ``metrics.jsonl``. Regenerate one with the command in its ``recipe.json``."""

RECIPE_EXCLUDE = ("out", "workers", "progress")  # where and how a run executes, not what it produces


def recipe_of(cfg: PretrainConfig) -> dict[str, Any]:
    """The fields of ``cfg`` that determine the checkpoint (the key a cached or bundled VLM must match)."""
    recipe = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in RECIPE_EXCLUDE}
    if not recipe["arm_near_fraction"] or not recipe["arm_fraction"]:  # likewise; no posed scenes: no effect
        del recipe["arm_near_fraction"]
    if not recipe["arm_fraction"]:  # recipes from before the field keep their key
        del recipe["arm_fraction"]
    if not recipe["unseen_fraction"]:  # likewise
        del recipe["unseen_fraction"]
    if recipe["where_answer"] == "tokens":  # likewise
        del recipe["where_answer"]
    if tuple(recipe["tasks"]) == VQA_TASKS:  # recipes from before the field keep their key
        del recipe["tasks"]
    else:
        recipe["tasks"] = list(recipe["tasks"])  # as recipe.json holds it
    return recipe


def bundled_checkpoint(recipe: dict[str, Any]) -> Path | None:
    """The bundled checkpoint made by exactly ``recipe``, or None (a changed recipe never reuses a stale one).

    ``bundled/<preset>/`` holds the preset's default VLM, ``bundled/<preset>-<name>/`` others of the same preset
    (e.g. one that also knows the held-out variants' objects); each is found by its recipe alone."""
    preset = str(recipe.get("preset", ""))
    for d in [BUNDLED_DIR / preset, *sorted(BUNDLED_DIR.glob(f"{preset}-*"))]:
        f = d / "recipe.json"
        if not f.is_file() or not (d / "final" / "model.safetensors").is_file():
            continue
        if json.loads(f.read_text()).get("recipe") == recipe:
            return d / "final"
    return None
