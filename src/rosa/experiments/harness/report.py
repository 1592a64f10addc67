"""Reports a person can look at: one structure rendered to Markdown and to standalone HTML, plus plots."""

from __future__ import annotations

import html
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rosa.atomic import atomic_write_text
from rosa.plot import series_colour


@dataclass
class Report:
    """An ordered list of blocks; images are referenced relative to the report's directory."""

    title: str
    blocks: list[tuple[str, object]] = field(default_factory=list)

    def heading(self, text: str) -> Report:
        self.blocks.append(("h2", text))
        return self

    def text(self, text: str) -> Report:
        self.blocks.append(("p", text))
        return self

    def table(self, headers: Sequence[str], rows: Sequence[Sequence[object]]) -> Report:
        self.blocks.append(("table", (list(headers), [[str(c) for c in r] for r in rows])))
        return self

    def image(self, path: str | Path, caption: str = "") -> Report:
        self.blocks.append(("img", (str(path), caption)))
        return self

    def gallery(self, images: Sequence[tuple[str | Path, str]], columns: int | None = None) -> Report:
        """Images side by side: ``columns`` per row in HTML (as many as fit where None), one after another in
        Markdown. ``images`` are ``(path, caption)`` pairs."""
        self.blocks.append(("grid", ([(str(p), c) for p, c in images], columns)))
        return self

    def code(self, text: str) -> Report:
        self.blocks.append(("code", text))
        return self

    def write(self, out_dir: str | Path, stem: str = "report") -> tuple[Path, Path]:
        out = Path(out_dir)
        md, page = self.to_markdown(out), self.to_html(out)
        atomic_write_text(out / f"{stem}.md", md)
        atomic_write_text(out / f"{stem}.html", page)
        return out / f"{stem}.md", out / f"{stem}.html"

    def to_markdown(self, base: Path) -> str:
        lines = [f"# {self.title}", ""]
        for kind, v in self.blocks:
            if kind == "h2":
                lines += [f"## {v}", ""]
            elif kind == "p":
                lines += [str(v), ""]
            elif kind == "code":
                lines += ["```", str(v), "```", ""]
            elif kind == "table":
                headers, rows = v  # type: ignore[misc]
                lines.append("| " + " | ".join(headers) + " |")
                lines.append("|" + "---|" * len(headers))
                lines += ["| " + " | ".join(r) + " |" for r in rows]
                lines.append("")
            elif kind == "img":
                path, caption = v  # type: ignore[misc]
                lines += [f"![{caption}]({_rel(path, base)})", f"*{caption}*" if caption else "", ""]
            elif kind == "grid":
                images, _ = v  # type: ignore[misc]
                for path, caption in images:
                    lines += [f"![{caption}]({_rel(path, base)})", f"*{caption}*" if caption else "", ""]
        return "\n".join(lines)

    def to_html(self, base: Path) -> str:
        e, c = html.escape, _inline_html

        def figure(path: str, caption: str) -> str:
            return (
                f'<figure><img src="{e(_rel(path, base))}" alt="{e(_plain(caption))}">'
                f"<figcaption>{c(caption)}</figcaption></figure>"
            )

        body = [f"<h1>{c(self.title)}</h1>"]
        for kind, v in self.blocks:
            if kind == "h2":
                body.append(f"<h2>{c(str(v))}</h2>")
            elif kind == "p":
                body.append(f"<p>{c(str(v))}</p>")
            elif kind == "code":
                body.append(f"<pre>{e(str(v))}</pre>")
            elif kind == "table":
                headers, rows = v  # type: ignore[misc]
                head = "".join(f"<th>{c(h)}</th>" for h in headers)
                trs = "".join("<tr>" + "".join(f"<td>{c(x)}</td>" for x in r) + "</tr>" for r in rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{trs}</tbody></table>")
            elif kind == "img":
                body.append(figure(*v))  # type: ignore[misc]
            elif kind == "grid":
                images, columns = v  # type: ignore[misc]
                track = (
                    f"repeat({columns},minmax(0,1fr))" if columns else "repeat(auto-fill,minmax(220px,1fr))"
                )
                cells = "".join(figure(path, caption) for path, caption in images)
                body.append(f'<div class="grid" style="grid-template-columns:{track}">{cells}</div>')
        style = (
            "body{font-family:system-ui,sans-serif;max-width:960px;margin:2em auto;padding:0 1em;color:#222}"
            "table{border-collapse:collapse;margin:1em 0;display:block;max-width:100%;overflow-x:auto}td,th{border:1px solid #ccc;padding:4px 10px;text-align:right}"
            "td:first-child,th:first-child{text-align:left}img{max-width:100%}figure{margin:1em 0}"
            "figcaption{color:#555;font-size:90%}pre{background:#f5f5f5;padding:.6em;overflow-x:auto}"
            "code{background:#f2f2f2;padding:0 .2em;border-radius:3px;font-size:92%}"
            ".grid{display:grid;gap:.8em 1em}.grid figure{margin:0}.grid img{width:100%}"
        )
        return (
            f"<!doctype html><html><head><meta charset='utf-8'><title>{e(_plain(self.title))}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
        )


# A Markdown code span: the report's text is written once, for both renderings, with `code` in backticks.
CODE_SPAN = re.compile(r"`([^`]+)`")


def _inline_html(text: str) -> str:
    """``text`` escaped for HTML, its `code` spans as ``<code>`` elements."""
    parts = CODE_SPAN.split(text)  # even indices: plain text, odd: the inside of a code span
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts))


def _plain(text: str) -> str:
    """``text`` with its code spans' backticks dropped (a page title or an alt text holds no markup)."""
    return CODE_SPAN.sub(r"\1", text)


def _rel(path: str, base: Path) -> str:
    try:
        return os.path.relpath(path, base)
    except ValueError:
        return path


def sample_std(values: Sequence[float]) -> float | None:
    """The sample standard deviation (ddof=1) of per-seed values: what every table's "± std" is. None for fewer
    than two values, where the spread is undefined (a population std would print a silent 0.0)."""
    v = np.asarray(list(values), dtype=np.float64)
    return float(v.std(ddof=1)) if len(v) >= 2 else None


def fmt_ms(mean: float, std: float | None, digits: int = 1) -> str:
    """``mean ± std``, or ``mean (n=1)`` where one value leaves the spread undefined."""
    return f"{mean:.{digits}f} (n=1)" if std is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def fmt_sr(mean: float, std: float | None) -> str:
    return fmt_ms(mean, std)


def _bars(stds: Sequence[float | None]) -> list[float]:
    # An undefined spread (one seed) draws no error bar; the table beside the chart says n=1.
    return [0.0 if s is None else float(s) for s in stds]


def bar_chart(
    groups: Sequence[str],
    series: dict[str, tuple[Sequence[float], Sequence[float | None]]],
    path: str | Path,
    ylabel: str = "success rate (%)",
    title: str = "",
) -> Path:
    """Grouped bars (one group per task, one bar per series) with std error bars, saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {k: (m, _bars(s)) for k, (m, s) in series.items()}
    n = len(series)
    x = np.arange(len(groups))
    w = 0.8 / max(n, 1)
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(groups) + 2), 3.6), dpi=120)
    for k, (name, (means, stds)) in enumerate(series.items()):
        bars = ax.bar(
            x + (k - (n - 1) / 2) * w, means, w, yerr=stds, capsize=3, label=name, color=series_colour(k)
        )
        ax.bar_label(bars, fmt="%.1f", fontsize=7, padding=2)  # a 0 % bar is otherwise invisible
    ax.set_xticks(x, groups, rotation=15)
    ax.set_ylabel(ylabel)
    if "%" in ylabel:  # a percentage axis, zoomed to the bars: rates of a few % would be invisible on 0-100
        top = max((m + s for ms, ss in series.values() for m, s in zip(ms, ss, strict=True)), default=0.0)
        ax.set_ylim(0, min(105.0, max(5.0, 1.2 * top)))
    else:
        ax.set_ylim(0, None)
    if n > 1:
        ax.legend(frameon=False)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def line_chart(
    xs: Sequence[float],
    series: dict[str, tuple[Sequence[float], Sequence[float | None]]],
    path: str | Path,
    xlabel: str,
    ylabel: str = "success rate (%)",
    title: str = "",
    logx: bool = False,
) -> Path:
    """Lines with a std band (e.g. SR against demos per task, like the paper's Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    for k, (name, (means, stds)) in enumerate(series.items()):
        m, s = np.asarray(means, float), np.asarray(_bars(stds), float)
        ax.plot(xs, m, marker="o", label=name, color=series_colour(k))
        ax.fill_between(xs, m - s, m + s, alpha=0.2, color=series_colour(k))
    if logx:
        ax.set_xscale("log")
        ax.set_xticks(list(xs), [f"{x:g}" for x in xs])  # the measured points, not 6x10^0-style decades
        ax.minorticks_off()
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(frameon=False)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
