"""Vision-language pretraining of a tiny preset on simulator VQA: a stand-in for the web-scale VQA pretraining
behind the paper's VLM (Sec. 3.3 fine-tunes an *already pretrained* LLaVA; our tiny presets start from nothing).

    rosa pretrain --out P [--preset xs --scenes 600 --epochs 4 --seed 0]
    rosa train --data DEMOS --init P --out RUN        # fine-tune from it

It runs in two phases. **Phase 1** (``tower_steps`` > 0) trains the vision tower alone by direct regression:
tower + a small head predicts the named object's image position ``(u, v)`` from the ``where`` questions -- a
stand-in for the paper's pretrained CLIP encoder. The head (:class:`TowerRegressor`)
lets the object's name attend over the tower's tokens and answers with the attended keypoints' own ``(x, y)``,
so keypoints must land on objects (measurements: docs/research/2026-12-15-tiny-vlm-pretraining.md). Why a phase 1 at all:
trained end to end with next-token cross-entropy, the tiny LM memorises answer sequences long before the weak
gradient that reaches a random-init tower teaches it to localise, so the VLA ignores the image. **Phase 2**
copies that tower into the LLaVA and trains the whole model on all the VQA with CE. Its learning rate decides
whether the LM learns to read positions off the tokens at all (the VLM's own decoded ``where`` answers are
scored in ``where_error.json``).

The data holds **no robot state and no actions**: every sample is a rendered task scene with a question about
the scene and its answer, generated from privileged simulator state. The arm stands at home, or, in an
``arm_fraction`` share of the scenes, at a random safe pose drawn as the robot-state collector draws them
(:mod:`rosa.data.states`) or, in an ``arm_near_fraction`` share of those, with the fingertips just above a scene
object, and those scenes also ask where the gripper is in the image:

* ``what objects are on the table?`` -> ``the banana and the plate`` (names in alphabetical order);
* ``what colour is the {object}?`` -> a colour word (nearest named colour of the object's mean RGBA);
* ``where is the {object} in the image?`` -> two bin tokens ``<act_u><act_v>``: the object's projected
  centre (``env.project``) quantised to 256 bins over the image width and height -- the same tokens the
  actions use, so the model starts fine-tuning with spatial meanings attached to them. With
  ``PretrainConfig.where_answer="text"`` (``rosa pretrain --where-answer text``) the answer is digits instead,
  ``37 52``: two integers 0-99, the centre in per cent of the image width (from the left) and height (from the
  top), floored -- a point as a web VLM writes one; no answer then holds an action token, so those mean nothing
  before fine-tuning (the tiny tokenizer's corpus gets every number 0-99, so each is one token);
* ``is the {a} left or right of the {b}?`` -> ``left`` / ``right`` (in the image);
* ``where is the gripper in the image?`` -> the fingertips' projected centre, as for the objects (posed-arm
  scenes only): 2-D grounding of a visible thing, as a web VLM has, never the pose in the robot's frame.

A VLM never asked about the robot and whose action tokens mean nothing before fine-tuning is
``--arm-fraction 0 --where-answer text`` (bundled as ``bundled/xs-objects``, and for the patch-token ``xs-vit``
preset as ``bundled/xs-vit``, whose phase 1 reads the ViT's patch tokens through
:class:`~rosa.pretrain.tower_phase.PatchRegressor`).

Scenes come from ``PretrainConfig.tasks`` in turn (by default the fruit-and-container tasks pick_place and
two_in_container; ``EVERY_TASK`` for all of the benchmark's), each scene's seed derived from ``(seed, index)``.
The objects asked about are the free bodies and the fixed or mocap bodies the task says a policy must see
(``Task.object_bodies``: slide_block's coloured targets, open_drawer's drawers), named by ``Task.object_word``.
With ``PretrainConfig.unseen_fraction`` a share of the scenes shows their task's held-out variants (the cube, the
box, the puck, distractors): objects a web VLM knows but the demos and robot states never show.
The dataset -- and, on CPU, the checkpoint -- is reproducible from the seed. The VQA
answers are free text, which the sample schema (``rosa.data.schema``: a 7-float target) cannot hold, so the
set is stored in the same on-disk layout as the data stage's datasets (``P/data/data`` = ``datasets``
Arrow, ``P/data/meta.json`` with counts, config and provenance, written atomically) under its own format
name ``rosa-vqa``. Training goes through the rosa trainer (:func:`rosa.train.train`), so the checkpoint
``P/final`` is an ordinary, self-contained VLA checkpoint (its bounds are placeholders; fine-tuning replaces
them with the run's).

Modules, one per job: :mod:`~rosa.pretrain.config` (the run's config and task lists),
:mod:`~rosa.pretrain.vqa` (scene rendering and the questions), :mod:`~rosa.pretrain.dataset` (the set as the
trainer's data), :mod:`~rosa.pretrain.tower_phase` (phase 1), :mod:`~rosa.pretrain.adapter` (phase 2's trainer
adapter) and :mod:`~rosa.pretrain.bundled` (the shipped VLMs). The stage sits between the model and the trainer
and imports neither the trainer nor the policy: the run that hands phase 2 to the trainer,
:func:`rosa.train.pretrain.pretrain`, and the check that decodes the VLM's own *where* answers,
:mod:`rosa.train.where_eval`, sit above it, in :mod:`rosa.train`.
"""

import importlib
from typing import TYPE_CHECKING, Any

from rosa.pretrain.bundled import BUNDLED_DIR, RECIPE_EXCLUDE, bundled_checkpoint, recipe_of
from rosa.pretrain.config import EVERY_TASK, VQA_TASKS, WHERE_ANSWERS, PretrainConfig

if TYPE_CHECKING:  # what type checkers and the API docs read; at run time __getattr__ below imports them
    from rosa.pretrain.dataset import (
        PLACEHOLDER_BOUNDS,
        VQACollator,
        VQAData,
        VQATable,
        load_vqa,
        where_rows,
    )
    from rosa.pretrain.tower_phase import TOWER_METRICS, TowerRegressor, pretrain_tower
    from rosa.pretrain.vqa import (
        GRIPPER,
        NEAR_HEIGHT,
        NEAR_JITTER,
        TEXT_BINS,
        VQA_FORMAT,
        format_where,
        generate_vqa,
        parse_where,
        scene_questions,
        scene_variant,
        where_question,
    )

# The other modules (torch, datasets, the simulator) load on first use, so that reading PretrainConfig's defaults,
# as the CLI's options do, stays cheap.
_LAZY = {
    **dict.fromkeys(
        ("PLACEHOLDER_BOUNDS", "VQACollator", "VQAData", "VQATable", "load_vqa", "where_rows"), "dataset"
    ),
    **dict.fromkeys(("TOWER_METRICS", "TowerRegressor", "pretrain_tower"), "tower_phase"),
    **dict.fromkeys(
        (
            "GRIPPER",
            "NEAR_HEIGHT",
            "NEAR_JITTER",
            "TEXT_BINS",
            "VQA_FORMAT",
            "format_where",
            "generate_vqa",
            "parse_where",
            "scene_questions",
            "scene_variant",
            "where_question",
        ),
        "vqa",
    ),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f"rosa.pretrain.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rosa.pretrain' has no attribute {name!r}")


__all__ = [
    "BUNDLED_DIR",
    "EVERY_TASK",
    "GRIPPER",
    "NEAR_HEIGHT",
    "NEAR_JITTER",
    "PLACEHOLDER_BOUNDS",
    "RECIPE_EXCLUDE",
    "TEXT_BINS",
    "TOWER_METRICS",
    "VQA_FORMAT",
    "VQA_TASKS",
    "WHERE_ANSWERS",
    "PretrainConfig",
    "TowerRegressor",
    "VQACollator",
    "VQAData",
    "VQATable",
    "bundled_checkpoint",
    "format_where",
    "generate_vqa",
    "load_vqa",
    "parse_where",
    "pretrain_tower",
    "recipe_of",
    "scene_questions",
    "scene_variant",
    "where_question",
    "where_rows",
]
