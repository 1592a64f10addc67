"""Export a rosa dataset as LLaVA conversation JSON plus image files.

Layout of the export directory::

    OUT/llava.json    [{"id", "image", "conversations": [{"from": "human", "value": "<image>\\n<instruction>"},
                                                         {"from": "gpt", "value": "183 180 36 0 127 49 255"}]}]
    OUT/images/       one PNG per sample (the dataset's own PNG bytes, not re-encoded)
    OUT/meta.json     the tokenizer (bins + Bounds) that made the tokens, and the source dataset's provenance

The tokens use the dataset's own Bounds from its ``meta.json`` (min/max, or q01/q99 with ``quantile=True``),
the same Bounds a model trained on this data must decode with.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import datasets
from tqdm.auto import tqdm

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.data.store import bounds_of, load_dataset, read_meta, target_array
from rosa.provenance import provenance
from rosa.tokenizer import DEFAULT_BINS, ActionTokenizer

LLAVA_FILE = "llava.json"
IMAGES_DIR = "images"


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
    quantile: bool = False,
    progress: bool = True,
) -> Path:
    """Write ``dataset_dir`` as LLaVA JSON + images into ``out_dir`` (atomically); returns ``out_dir``."""
    src_meta = read_meta(dataset_dir)
    ds = load_dataset(dataset_dir)
    tok = ActionTokenizer(bounds_of(src_meta, quantile=quantile), bins=bins)
    bins_all, stats = tok.encode(target_array(ds), return_stats=True)
    texts = tok.to_text(bins_all) if len(ds) else []
    raw = ds.select_columns(["image", "instruction"]).cast_column("image", datasets.Image(decode=False))
    out = Path(out_dir)
    records = []
    with atomic_dir(out) as tmp:
        (tmp / IMAGES_DIR).mkdir()
        for i, row in enumerate(tqdm(raw, total=len(raw), desc="export", disable=not progress)):
            rel = f"{IMAGES_DIR}/{i:07d}.png"
            (tmp / rel).write_bytes(row["image"]["bytes"])
            records.append(llava_record(i, rel, row["instruction"], texts[i]))
        (tmp / LLAVA_FILE).write_text(json.dumps(records, indent=1))
        atomic_write_json(
            tmp / "meta.json",
            {
                "format": "rosa-llava-export",
                "num_samples": len(records),
                "tokenizer": tok.to_dict(),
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
