"""Export a rosa dataset as LLaVA conversation JSON plus image files.

Layout of the export directory::

    OUT/llava.json    [{"id", "image", "conversations": [{"from": "human", "value": "<image>\\n<instruction>"},
                                                         {"from": "gpt", "value": "183 180 36 0 127 49 255"}]}]
    OUT/images/       one PNG per sample (the dataset's own PNG bytes, not re-encoded)
    OUT/bounds.json   the Bounds that made the tokens (JSON, ``rosa.core.Bounds.load`` reads it)
    OUT/meta.json     the tokenizer (bins + Bounds) that made the tokens, the options that fixed those Bounds, and
                      the source dataset's provenance

The Bounds are :func:`rosa.data.bounds.training_bounds` of the dataset with the given Bounds options, the very
function ``rosa train`` calls. With the same options (``states``, ``bounds``, ``bounds_margin``, ``bounds_from``,
:class:`rosa.train.TrainConfig`'s defaults by default) a ``rosa train`` run on this dataset alone tokenises with
the same low/high, so its bounds.json decodes these tokens (with the same ``bins``, 256 in every model preset).
The defaults: the action samples' min/max widened by :data:`rosa.core.FEASIBLE_MARGIN`, states left out.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import datasets

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.core import FEASIBLE_MARGIN
from rosa.data.bounds import training_bounds
from rosa.data.store import load_dataset, read_meta, target_array
from rosa.progress import progress_bar
from rosa.provenance import provenance
from rosa.tokenizer import DEFAULT_BINS, ActionTokenizer

LLAVA_FILE = "llava.json"
IMAGES_DIR = "images"
BOUNDS_FILE = "bounds.json"  # the name a checkpoint gives its Bounds (rosa.model.processor.BOUNDS_FILE)


def llava_record(index: int, image_path: str, instruction: str, tokens: str) -> dict:
    """One LLaVA conversation record."""
    return {
        "id": f"{index:07d}",
        "image": image_path,
        "conversations": [
            {"from": "human", "value": f"<image>\n{instruction}"},
            {"from": "gpt", "value": tokens},
        ],
    }


def export_llava(
    dataset_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    bins: int = DEFAULT_BINS,
    # TrainConfig's defaults (a test holds them equal): the data layer cannot import the trainer's config.
    states: Sequence[str | os.PathLike] = (),
    bounds: str = "actions",
    bounds_margin: tuple[float, float] = FEASIBLE_MARGIN,
    bounds_from: Sequence[str | os.PathLike] = (),
    progress: bool = True,
) -> Path:
    """Write ``dataset_dir`` as LLaVA JSON + images into ``out_dir`` (atomically); returns ``out_dir``.

    ``states``, ``bounds``, ``bounds_margin`` and ``bounds_from`` are the :class:`rosa.train.TrainConfig` fields of
    the same names: they fix the Bounds only (the ``states`` pool's samples are not exported; mix them in first with
    ``rosa data mix`` to export them)."""
    src_meta = read_meta(dataset_dir)
    rule = {
        "data": [str(dataset_dir)],
        "states": [str(d) for d in states],
        "bounds": bounds,
        "bounds_margin": [float(m) for m in bounds_margin],
        "bounds_from": [str(d) for d in bounds_from],
    }
    b = training_bounds(
        rule["data"],
        rule["states"],
        bounds=bounds,
        bounds_margin=bounds_margin,
        bounds_from=rule["bounds_from"],
    )
    ds = load_dataset(dataset_dir)
    tok = ActionTokenizer(b, bins=bins)
    bins_all, stats = tok.encode(target_array(ds), return_stats=True)
    texts = tok.to_text(bins_all) if len(ds) else []
    raw = ds.select_columns(["image", "instruction"]).cast_column("image", datasets.Image(decode=False))
    out = Path(out_dir)
    records = []
    with atomic_dir(out) as tmp:
        (tmp / IMAGES_DIR).mkdir()
        for i, row in enumerate(progress_bar(raw, total=len(raw), desc="export", disable=not progress)):
            rel = f"{IMAGES_DIR}/{i:07d}.png"
            (tmp / rel).write_bytes(row["image"]["bytes"])
            records.append(llava_record(i, rel, row["instruction"], texts[i]))
        (tmp / LLAVA_FILE).write_text(json.dumps(records, indent=1))
        b.save(tmp / BOUNDS_FILE)
        atomic_write_json(
            tmp / "meta.json",
            {
                "format": "rosa-llava-export",
                "num_samples": len(records),
                "tokenizer": tok.to_dict(),
                # The TrainConfig fields that fixed the Bounds, to set the same in a run that decodes these tokens.
                "bounds_rule": rule,
                "clipped": stats.as_dict(),
                "source": {
                    "path": str(Path(dataset_dir).resolve()),
                    "counts": src_meta.get("counts"),
                    "provenance": src_meta.get("provenance"),
                },
                "provenance": provenance(),
            },
        )
    return out
