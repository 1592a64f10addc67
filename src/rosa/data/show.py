"""Inspect a dataset: counts and Bounds as tables, and a contact sheet of random samples with their targets.

On the contact sheet each tile is one sample, its instruction under the image and its target drawn on it:
the target's end-effector position projected with the camera matrix stored in ``meta.json`` (a cross; red
for an action target, cyan for a state), and the gripper ("open"/"closed") in the caption. For a state
sample the cross must sit on the gripper in the image -- the quickest visual check of state labels.
"""

from __future__ import annotations

import io
import os
import textwrap
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from rich.console import Console
from rich.table import Table

from rosa.atomic import atomic_write_bytes
from rosa.core import DIM_NAMES, GRIPPER_DIM
from rosa.data.store import load_dataset, read_meta, sample_from_row
from rosa.plot import KIND_COLOURS


def camera_projection(meta: dict, image_size: int) -> np.ndarray | None:
    """The 3x4 pixel projection for ``image_size`` images from ``meta["camera"]`` (None when unknown).

    ``meta["camera"] = {"matrix": 3x4, "image_size": S}``; a pinhole matrix for S-pixel square images scales
    to another size by ``diag(s, s, 1)``, ``s = image_size / S``.
    """
    cam = meta.get("camera")
    if not cam or cam.get("matrix") is None:
        return None
    p = np.asarray(cam["matrix"], dtype=np.float64).reshape(3, 4)
    s = image_size / float(cam.get("image_size", image_size))
    return np.diag([s, s, 1.0]) @ p


def project_points(p: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(N, 3)`` base-frame points -> ``(N, 2)`` pixel coordinates ``(u = column, v = row)``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ p.T
    return h[:, :2] / h[:, 2:3]


def print_summary(dataset_dir: str | os.PathLike) -> dict:
    """Print counts and Bounds of a dataset as rich tables; returns its meta."""
    meta = read_meta(dataset_dir)
    console = Console()
    counts = meta.get("counts", {})
    t = Table(title=f"{dataset_dir}: {counts.get('num_samples', 0)} samples")
    t.add_column("kind")
    t.add_column("task")
    t.add_column("samples", justify="right")
    for kind, by_task in counts.get("by_kind_task", {}).items():
        for task, c in by_task.items():
            t.add_row(kind, task, str(c))
    console.print(t)
    for key, title in (("bounds", "Bounds (min/max)"), ("bounds_q01_q99", "Bounds (q01/q99)")):
        b = meta.get(key)
        if not b:
            continue
        bt = Table(title=title)
        for col in ("dim", "low", "high", "range"):
            bt.add_column(col, justify="right" if col != "dim" else "left")
        for name, lo, hi in zip(DIM_NAMES, b["low"], b["high"], strict=True):
            bt.add_row(name, f"{lo:.4f}", f"{hi:.4f}", f"{hi - lo:.4f}")
        console.print(bt)
    # Per-unit records (episodes, scenes) and index lists are for machines; print the totals only.
    skip = {"episodes", "units", "state_indices"}
    for key in ("collection", "mix"):
        if key in meta:
            console.print(f"{key}:", {k: v for k, v in meta[key].items() if k not in skip})
    console.print(
        f"camera matrix: {'yes' if meta.get('camera') else 'no'}; provenance: {meta.get('provenance')}"
    )
    return meta


def _draw_cross(draw: ImageDraw.ImageDraw, u: float, v: float, colour: tuple[int, int, int], r: int) -> None:
    draw.line([(u - r, v), (u + r, v)], fill=colour, width=2)
    draw.line([(u, v - r), (u, v + r)], fill=colour, width=2)
    draw.ellipse([(u - r, v - r), (u + r, v + r)], outline=colour, width=1)


def contact_sheet(
    dataset_dir: str | os.PathLike,
    out_png: str | os.PathLike,
    n: int = 16,
    seed: int = 0,
    columns: int = 4,
    tile: int = 256,
) -> Path:
    """Write a PNG grid of ``n`` random samples (seeded) with instruction and projected target."""
    if n < 1 or columns < 1:
        raise ValueError(f"contact_sheet: n and columns must be >= 1, got n={n}, columns={columns}")
    meta = read_meta(dataset_dir)
    ds = load_dataset(dataset_dir)
    if len(ds) == 0:
        raise ValueError(f"contact_sheet: {dataset_dir} is empty")
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(ds), size=min(n, len(ds)), replace=False))
    font = ImageFont.load_default()
    caption_h = 58
    rows = (len(idx) + columns - 1) // columns
    sheet = Image.new("RGB", (columns * tile, rows * (tile + caption_h)), (255, 255, 255))
    for k, i in enumerate(idx):
        s = sample_from_row(ds[int(i)])
        h, w = s.image.shape[:2]
        img = Image.fromarray(s.image).resize((tile, tile), Image.NEAREST)
        draw = ImageDraw.Draw(img)
        p = camera_projection(meta, w)
        colour = KIND_COLOURS[s.kind]
        if p is not None:
            u, v = project_points(p, s.target[:3])[0] * (tile / w)
            _draw_cross(draw, float(u), float(v), colour, r=7)
        x0, y0 = (k % columns) * tile, (k // columns) * (tile + caption_h)
        sheet.paste(img, (x0, y0))
        d = ImageDraw.Draw(sheet)
        grip = "open" if s.target[GRIPPER_DIM] >= 0.5 else "closed"
        xyz = ", ".join(f"{c:.3f}" for c in s.target[:3])
        lines = textwrap.wrap(s.instruction, width=tile // 6)[:2]
        lines.append(f"{s.kind} #{int(i)} [{xyz}] {grip}")
        lines.append(f"rpy [{', '.join(f'{c:.2f}' for c in s.target[3:6])}] {s.task or s.scene}")
        for j, line in enumerate(lines):
            d.text(
                (x0 + 3, y0 + tile + 2 + 13 * j),
                line,
                fill=colour if j == len(lines) - 2 else (0, 0, 0),
                font=font,
            )
    out = Path(out_png)
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    return out
