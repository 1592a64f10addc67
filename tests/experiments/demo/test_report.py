"""The demo's report: what it says of the runs it was given."""

from __future__ import annotations

import json

from rosa.experiments.demo.report import _objective, _start, noise_note


def test_report_names_what_the_arms_started_from():
    assert _start("pretrained") == "the tiny pretrained VLM" and _start("random") == "random init"
    assert _start("runs/vlm/final") == "the checkpoint `runs/vlm/final`"  # not "random init"


def test_noise_note_only_when_the_gap_is_inside_two_standard_errors():
    assert "within sampling noise" in noise_note(4.0, 5.3, 75)  # SE of the difference ~3.4 points
    assert "3.4 points" in noise_note(4.0, 5.3, 75)
    assert noise_note(10.0, 60.0, 75) == ""  # a real gap
    assert noise_note(0.0, 0.0, 75) == ""  # nothing to compare
    assert noise_note(5.0, 6.0, 0) == ""


def test_the_report_names_the_objective_each_run_resolved(tmp_path):
    def said(**resolved) -> str:
        (tmp_path / "train_config.json").write_text(json.dumps({"resolved": resolved}))
        return _objective(tmp_path)

    assert "one-hot cross-entropy (the paper's objective)" in said(bin_sigma=0.0, token_noise=0.0)
    soft = said(bin_sigma=16.0, token_noise=8.0)
    assert "a Gaussian of 16 bins" in soft and "noise of 8 bins" in soft and "paper's objective" not in soft
    assert _objective(tmp_path / "missing") == ""
