"""Episode videos: each keyframe's front view with the instruction, the step and a failure's label drawn on it (like
the paper's Fig. 6), written as a GIF that holds every keyframe long enough to read."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw

from rosa.atomic import atomic_write_bytes
from rosa.plot import ALERT, BAND, TEXT


def annotate_frame(env: Any, instruction: str, step: int, size: int, label: str) -> np.ndarray:
    """Front view at video size with the instruction and step number drawn on it (like the paper's Fig. 6)."""
    img = Image.fromarray(env.render(size=size))
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, size, 14], fill=BAND)
    draw.text((3, 2), instruction[: size // 6], fill=TEXT)
    draw.text((4, 18), str(step), fill=TEXT)
    if label:
        draw.text((4, size - 14), label, fill=ALERT)
    return np.asarray(img)


def write_episode_gif(frames: list[np.ndarray], path: Path) -> str:
    """``frames`` as a looping GIF at ``path`` (atomically); returns the path."""
    # Hold each keyframe for ~0.6 s so a person can read it; the last frame a bit longer.
    buf = io.BytesIO()
    durations = [600] * (len(frames) - 1) + [1500]
    iio.imwrite(buf, np.stack(frames), extension=".gif", duration=durations, loop=0)
    atomic_write_bytes(path, buf.getvalue())
    return str(path)
