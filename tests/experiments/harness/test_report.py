"""The HTML report: code spans as code, failure reasons as columns, rollouts in a grid, a plain title."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from PIL import Image

from rosa.data.schema import FORMAT_NAME, SCHEMA_VERSION
from rosa.experiments.demo import DemoConfig, write_report
from rosa.experiments.harness.report import Report

TASKS = ("pick_place", "slide_block", "open_drawer")


class _Tables(HTMLParser):
    """Every table of a page as its rows of cell texts (the header row first)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append(self._cell)
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell += data


def _tables(page: str) -> list[list[list[str]]]:
    parser = _Tables()
    parser.feed(page)
    return parser.tables


def test_code_spans_render_as_code_in_html_and_stay_markdown(tmp_path):
    rep = (
        Report("Run of `xs`").text("Preset `xs` <96 px> and `a<b`").table(["`k`"], [["`v`"]]).code("echo `x`")
    )
    page = rep.to_html(tmp_path)
    assert "<h1>Run of <code>xs</code></h1>" in page and "<title>Run of xs</title>" in page
    assert "<p>Preset <code>xs</code> &lt;96 px&gt; and <code>a&lt;b</code></p>" in page
    assert "<th><code>k</code></th>" in page and "<td><code>v</code></td>" in page
    assert "<pre>echo `x`</pre>" in page  # a code block is shown as written
    assert "Preset `xs` <96 px>" in rep.to_markdown(tmp_path)  # Markdown keeps its own syntax


def test_gallery_is_a_grid_in_html_and_images_in_markdown(tmp_path):
    images = [(tmp_path / f"{i}.gif", f"episode {i}") for i in range(4)]
    rep = Report("t").gallery(images, columns=2)
    page = rep.to_html(tmp_path)
    grid = re.search(r'<div class="grid" style="grid-template-columns:repeat\(2,[^"]*">(.*?)</div>', page)
    assert grid and grid.group(1).count("<img ") == 4
    assert "repeat(auto-fill" in Report("t").gallery(images).to_html(tmp_path)
    md = rep.to_markdown(tmp_path)
    assert all(f"![episode {i}]({i}.gif)" in md for i in range(4))


def _dataset(path: Path, counts: dict) -> Path:
    path.mkdir(parents=True)
    meta = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION, "counts": counts}
    (path / "meta.json").write_text(json.dumps(meta))
    return path


def _run(path: Path) -> Path:
    path.mkdir(parents=True)
    records = [{"step": s, "loss": 2.0 / s, "lr": 1e-3} for s in range(1, 4)]
    records += [
        {"event": "val", "step": s, "action/pos_err_m": 0.1 / s, "action/gripper_acc": 0.9} for s in (2, 3)
    ]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (path / "train_config.json").write_text(json.dumps({"resolved": {"bin_sigma": 16.0, "token_noise": 8.0}}))
    return path


def _result(tmp_path: Path, arm: str, reasons: dict[str, int]) -> dict:
    tasks = {}
    for k, t in enumerate(TASKS):
        gif = tmp_path / "videos" / f"{arm}_{t}.gif"
        gif.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((8, 8, 3), 40 * k, dtype=np.uint8)).save(gif)
        tasks[t] = {
            "success_rate_mean": 20.0 * k,
            "success_rate_std": 0.0,
            "per_repeat": [20.0 * k],
            "videos": [str(gif)],
        }
    return {
        "tasks": tasks,
        "average": {"success_rate_mean": 20.0, "success_rate_std": 0.0},
        "failure_reasons": reasons,
    }


def test_demo_report_html_reads_as_a_page(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    work = tmp_path / "work"
    cfg = DemoConfig(out=str(out), tasks=TASKS, init="runs/vlm/final")
    runs = {arm: _run(work / "runs" / f"a-long/run-path/{arm}") for arm in ("baseline", "rosa")}
    results = {
        "baseline": _result(work, "baseline", {"stalled": 40, "ik_failure": 2}),
        "rosa": _result(work, "rosa", {"looping": 3, "max_steps": 30, "terminated": 1}),
    }
    demos = _dataset(work / "demos", {"num_samples": 12, "by_task": {t: 4 for t in TASKS}})
    states = _dataset(work / "states", {"num_samples": 16})
    write_report(cfg, out, runs, results, {"collect": 1.0}, demos, states, "rosa demo --out demo")
    page = (out / "report.html").read_text()

    assert "`" not in page  # code spans are <code>, not literal backticks
    assert f"Preset <code>{cfg.preset}</code>" in page and "<code>runs/vlm/final</code>" in page
    title = re.search(r"<h1>(.*?)</h1>", page).group(1)
    assert "embedded" not in title and cfg.preset in title

    failures = next(t for t in _tables(page) if "stalled" in t[0])
    header, rows = failures[0], {r[0]: dict(zip(failures[0], r, strict=True)) for r in failures[1:]}
    # The step-limit labels always, then the env's and any other label that occurred, then the total.
    assert header == ["method", "stalled", "looping", "max_steps", "ik_failure", "terminated", "failed"]
    assert not any("{" in cell for row in failures for cell in row)  # no JSON dicts
    assert rows["baseline"]["stalled"] == "40" and rows["baseline"]["ik_failure"] == "2"
    assert rows["baseline"]["looping"] == "0" and rows["ROSA"]["failed"] == "34"

    grid = re.search(r'<div class="grid" style="grid-template-columns:repeat\(3,[^"]*">(.*?)</div>', page)
    assert grid, "the rollouts are one grid, one column per task"
    assert grid.group(1).count("<img ") == 2 * len(TASKS) and "rollouts/rosa_open_drawer.gif" in grid.group(1)
    assert (out / "curves_baseline.png").stat().st_size > 0 and (
        out / "rollouts/baseline_pick_place.gif"
    ).is_file()
    md = (out / "report.md").read_text()
    assert "| method | stalled | looping |" in md and "rollouts/baseline_slide_block.gif" in md
