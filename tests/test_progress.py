"""rosa.progress: in a log file, bars become plain lines, written at least every LOG_EVERY_S seconds."""

from __future__ import annotations

import time

import pytest

from rosa import progress
from rosa.progress import Heartbeat, LogBar, progress_bar


def test_in_a_log_file_a_bar_is_plain_lines(capsys: pytest.CaptureFixture[str]) -> None:
    bar = progress_bar(total=3, desc="train", unit="step")  # captured stdout is not a terminal
    assert isinstance(bar, LogBar)
    bar.set_postfix(loss="0.5")
    bar.update(1)  # within the interval: no line
    bar.update(2)
    bar.close()
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("train: 0/3 steps") and lines[-1].startswith("train: 3/3 steps, loss 0.5")
    assert len(lines) == 2 and "\r" not in "".join(lines)


def test_a_log_bar_writes_again_once_the_interval_has_passed(capsys: pytest.CaptureFixture[str]) -> None:
    seen = [x for x in LogBar(range(3), desc="eval", unit="episode", every=0.0)]
    assert seen == [0, 1, 2]
    assert [line.split(",")[0] for line in capsys.readouterr().out.splitlines()] == [
        "eval: 0/3 episodes",
        "eval: 1/3 episodes",
        "eval: 2/3 episodes",
        "eval: 3/3 episodes",
    ]


def test_disabled_bars_say_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    for _ in progress_bar(range(3), desc="x", disable=True):
        pass
    assert capsys.readouterr().out == ""


def test_a_quiet_stage_gets_a_heartbeat_line(capsys: pytest.CaptureFixture[str]) -> None:
    with Heartbeat("collect", lambda: "3 shards", every=0.05):
        time.sleep(0.5)
    out = capsys.readouterr().out
    assert "collect: 3 shards" in out


def test_on_a_terminal_the_bar_is_tqdm(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(progress, "on_terminal", lambda: True)
    bar = progress_bar(total=1, desc="x")
    assert not isinstance(bar, LogBar)
    bar.close()


def test_a_bar_without_a_unit_counts_items(capsys: pytest.CaptureFixture[str]) -> None:
    bar = progress_bar(total=2, desc="eval episodes")  # tqdm's default unit "it" would read "0/2 its"
    bar.update(2)
    bar.close()
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("eval episodes: 0/2 items") and lines[-1].startswith(
        "eval episodes: 2/2 items"
    )
