"""The run directory: a rerun recognises its own run however --out and --data are spelled, a run from before a
config field existed is still the same run, and a different config is refused with the way to resume."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from rosa.train import TrainConfig
from rosa.train.run_dir import CONFIG_FILE, prepare_run_dir


def test_resume_compares_resolved_paths(tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    monkeypatch.chdir(tmp_path)
    cfg = TrainConfig(data=("data",), out="run")
    prepare_run_dir(Path("run"), cfg, overwrite=False)
    summary = {"config": cfg.to_dict(), "resolved": {"paths": {"data": [str(tmp_path / "data")]}}}
    (tmp_path / "run" / CONFIG_FILE).write_text(json.dumps(summary))
    # The same run, spelled absolute, and from another working directory.
    same = dataclasses.replace(cfg, data=(str(tmp_path / "data"),), out=str(tmp_path / "run"))
    prepare_run_dir(tmp_path / "run", same, overwrite=False)
    other = tmp_path / "elsewhere"
    other.mkdir()
    os.chdir(other)
    prepare_run_dir(
        Path("../run"), dataclasses.replace(cfg, data=("../data",), out="../run"), overwrite=False
    )
    with pytest.raises(ValueError) as e:
        prepare_run_dir(Path("../run"), dataclasses.replace(same, epochs=9), overwrite=False)
    msg = str(e.value)
    assert "epochs" in msg and "To resume it" in msg
    # Deleting the progress is never the first suggestion.
    assert msg.index("pick another --out") < msg.index("--overwrite")


def test_a_run_from_before_a_config_field_existed_is_still_the_same_run(tmp_path):
    """A run started before ``token_noise`` and ``bin_sigma`` existed has neither in its train_config.json; it
    used their defaults, so it resumes (or is reused) under the same config, and only a real change is refused."""
    run = tmp_path / "run"
    run.mkdir()
    cfg = TrainConfig(data=("d",), out=str(run))
    old = cfg.to_dict()
    del old["token_noise"], old["bin_sigma"]
    (run / CONFIG_FILE).write_text(json.dumps({"config": old}))
    prepare_run_dir(run, cfg, overwrite=False)
    with pytest.raises(ValueError, match=r"different config \(token_noise: run has"):
        prepare_run_dir(run, dataclasses.replace(cfg, token_noise=8.0), overwrite=False)


def test_a_run_from_a_bundled_vlm_resumes_from_another_checkout(tmp_path):
    # TrainConfig stores bundled:<name> as its directory; a run made in another checkout (or a removed git
    # worktree) names that checkout's copy, and is still the same run.
    (tmp_path / "data").mkdir()
    cfg = TrainConfig(data=(str(tmp_path / "data"),), out=str(tmp_path / "run"), init="bundled:xs")
    assert cfg.init.endswith(os.path.join("rosa", "model", "bundled", "xs", "final"))
    elsewhere = "/elsewhere/checkout/src/rosa/model/bundled/xs/final"
    old = {**cfg.to_dict(), "init": elsewhere}
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / CONFIG_FILE).write_text(
        json.dumps({"config": old, "resolved": {"paths": {"init": elsewhere}}})
    )
    prepare_run_dir(tmp_path / "run", cfg, overwrite=False)
    # Another bundled VLM, or a local VLM that merely sits in a folder named like one, is another run.
    for other in ("/elsewhere/checkout/src/rosa/model/bundled/xs-objects/final", "/my/bundled/xs/final"):
        summary = {"config": {**old, "init": other}, "resolved": {"paths": {"init": other}}}
        (tmp_path / "run" / CONFIG_FILE).write_text(json.dumps(summary))
        with pytest.raises(ValueError, match="different config"):
            prepare_run_dir(tmp_path / "run", cfg, overwrite=False)
