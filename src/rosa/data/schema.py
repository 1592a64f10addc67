"""The on-disk sample schema (Hugging Face ``datasets`` features), shared by every reader and writer."""

from __future__ import annotations

import datasets

SCHEMA_VERSION = 1
FORMAT_NAME = "rosa-samples"

FEATURES = datasets.Features(
    {
        "image": datasets.Image(),  # RGB uint8 (H, W, 3), stored PNG-encoded
        "instruction": datasets.Value("string"),
        "target": datasets.Sequence(
            datasets.Value("float32"), length=7
        ),  # [x, y, z, roll, pitch, yaw, gripper]
        "kind": datasets.Value("string"),  # "action" | "state"
        "task": datasets.Value("string"),
        "variation": datasets.Value("string"),
        "episode": datasets.Value("int64"),
        "step": datasets.Value("int64"),
        "scene": datasets.Value("string"),
    }
)
COLUMNS: tuple[str, ...] = tuple(FEATURES.keys())
