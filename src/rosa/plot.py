"""The project's one palette, and the training curves of a run (``rosa plot RUN`` draws RUN/metrics.jsonl into
RUN/curves.png)."""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Any

from rosa.atomic import atomic_write_bytes

CURVES_FILE = "curves.png"

# The one palette (RGB, 0-255) of every chart and image overlay, so that a sample kind has one colour everywhere.
ACTION = (255, 40, 40)  # action samples and their curves
STATE = (0, 220, 255)  # robot-state samples and their curves
ALERT = (255, 64, 64)  # a failure's label on an episode video
TEXT = (255, 255, 255)  # text drawn on a dark band over an image
BAND = (0, 0, 0)
# Chart series in order (the arms of a comparison): matplotlib's tab10, spelled out so every chart shares it.
SERIES = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22")
KIND_COLOURS = {"action": ACTION, "state": STATE}


def mpl_colour(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
    """A palette colour as matplotlib takes it (0-1 floats)."""
    return (rgb[0] / 255, rgb[1] / 255, rgb[2] / 255)


def series_colour(k: int) -> str:
    """The colour of a chart's ``k``-th series."""
    return SERIES[k % len(SERIES)]


def read_metrics(run: str | Path) -> list[dict[str, Any]]:
    """The records of ``run/metrics.jsonl`` (a run directory or the file itself)."""
    p = Path(run)
    path = p / "metrics.jsonl" if p.is_dir() else p
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no metrics.jsonl; expected a training run directory (rosa train --out)"
        )
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}:{n}: not a JSON line ({e})") from e
    return out


class FewPointsWarning(UserWarning):
    """Curves of a run with too few points to draw (a very short run): its panels stay empty or show dots."""


def _val_metrics(val: list[dict[str, Any]]) -> list[str]:
    names = ("loss", "pos_err_m", "gripper_acc", "bin_acc")
    return [f"{k}/{n}" for k in ("action", "state") for n in names if any(f"{k}/{n}" in r for r in val)]


def sparse_curves(records: list[dict[str, Any]]) -> list[str]:
    """What :func:`plot_run` would draw from fewer than two points (a line needs two), as ``"name: n point(s)"``;
    validation, which runs at the end of an epoch, may have none yet."""
    train = [r for r in records if "loss" in r and "event" not in r]
    val = [r for r in records if r.get("event") == "val"]
    out = [f"{name}: {len(train)} point(s)" for name in ("train loss", "learning rate") if len(train) < 2]
    if not val:
        out.append("validation (loss, position error, accuracy): no points yet")
    for name in _val_metrics(val):
        n = sum(name in r for r in val)
        if n < 2:
            out.append(f"val {name}: {n} point(s)")
    return out


def plot_run(run: str | Path, out: str | Path | None = None, title: str | None = None) -> Path:
    """Train loss, learning rate and validation curves (loss, position error, gripper accuracy) -> PNG.

    A run too short for some curves is still drawn; a :class:`FewPointsWarning` names those curves."""
    # Here, not at the top: `rosa --help` loads this module (its colours), and matplotlib takes a while to import.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = read_metrics(run)
    train = [r for r in recs if "loss" in r and "event" not in r]
    val = [r for r in recs if r.get("event") == "val"]
    if not train and not val:
        raise ValueError(f"{run}: metrics.jsonl holds no training or validation records yet")
    sparse = sparse_curves(recs)
    if sparse:
        warnings.warn(
            f"{run}: too few points to draw some curves (a very short run): {'; '.join(sparse)}",
            FewPointsWarning,
            stacklevel=2,
        )
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    ax = axes[0, 0]
    if train:
        ax.plot([r["step"] for r in train], [r["loss"] for r in train], label="train", color=series_colour(0))
    for kind in ("action", "state"):
        pts = [(r["step"], r[f"{kind}/loss"]) for r in val if f"{kind}/loss" in r]
        if pts:
            ax.plot(*zip(*pts, strict=True), "o-", label=f"val {kind}", color=mpl_colour(KIND_COLOURS[kind]))
    ax.set(title="loss (next-token cross-entropy)", xlabel="step", yscale="log")
    ax.legend()
    ax = axes[0, 1]
    if train:
        ax.plot([r["step"] for r in train], [r["lr"] for r in train], color=series_colour(0))
    ax.set(title="learning rate", xlabel="step")
    ax = axes[1, 0]
    for kind in ("action", "state"):
        pts = [(r["step"], 100 * r[f"{kind}/pos_err_m"]) for r in val if f"{kind}/pos_err_m" in r]
        if pts:
            ax.plot(*zip(*pts, strict=True), "o-", label=kind, color=mpl_colour(KIND_COLOURS[kind]))
    ax.set(title="held-out position error (cm)", xlabel="step")
    if ax.lines:
        ax.legend()
    ax = axes[1, 1]
    for kind in ("action", "state"):
        for name, style in (("gripper_acc", "o-"), ("bin_acc", "s--")):
            pts = [(r["step"], r[f"{kind}/{name}"]) for r in val if f"{kind}/{name}" in r]
            if pts:
                ax.plot(
                    *zip(*pts, strict=True),
                    style,
                    label=f"{kind} {name}",
                    color=mpl_colour(KIND_COLOURS[kind]),
                )
    ax.set(title="held-out accuracy", xlabel="step", ylim=(0, 1.02))
    if ax.lines:
        ax.legend()
    for ax in axes.flat:
        if not any(len(line.get_xdata()) > 1 for line in ax.lines):  # say so on the panel, not only in a log
            ax.text(
                0.5, 0.5, "too few points yet", transform=ax.transAxes, ha="center", va="center", color="grey"
            )
    fig.suptitle(title if title is not None else str(Path(run)))  # a report names the arm, not its path
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    target = (
        Path(out)
        if out is not None
        else (Path(run) if Path(run).is_dir() else Path(run).parent) / CURVES_FILE
    )
    atomic_write_bytes(target, buf.getvalue())
    return target
