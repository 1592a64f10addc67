"""rosa.model.locate: one rule tells bundled VLMs, local paths and hub ids apart, and a path never reaches the hub."""

from __future__ import annotations

import re
from pathlib import Path

import huggingface_hub.constants
import pytest
from typer.testing import CliRunner

import rosa.model.checkpoint as checkpoint
from rosa.model.locate import (
    bundled_dir,
    bundled_names,
    bundled_path,
    expand_pretrained,
    locate,
    resolve,
)
from rosa.pretrain.bundled import BUNDLED_DIR

HUB_ID = "llava-hf/llava-1.5-7b-hf"


@pytest.fixture
def no_hub(monkeypatch):
    """Nothing may ask the hub: offline mode, and AutoConfig (the loaders' first hub call) refuses and records every
    source that is not a local directory."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    asked: list[str] = []
    real = checkpoint.AutoConfig.from_pretrained

    def refuse(source, *args, **kwargs):
        if Path(source).is_dir():
            return real(source, *args, **kwargs)
        asked.append(str(source))
        raise OSError(f"{source}: offline (test)")

    monkeypatch.setattr(checkpoint.AutoConfig, "from_pretrained", refuse)
    return asked


@pytest.fixture
def elsewhere(tmp_path, monkeypatch) -> Path:
    """A working directory outside the repository, with a runs/ folder (as after a first `rosa train`)."""
    (tmp_path / "runs").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_bundled_names_are_the_shipped_vlms_and_resolve_from_any_folder(elsewhere):
    assert {"xs", "xs-objects", "xs-wide"} <= set(bundled_names())
    assert bundled_dir() == BUNDLED_DIR  # the same directory the pretraining stage reuses
    ref = locate("bundled:xs")
    assert ref.kind == "bundled" and ref.path == BUNDLED_DIR / "xs" / "final"
    assert (ref.path / "config.json").is_file() and resolve("bundled:xs") == str(ref.path)
    assert bundled_path("xs-wide") == BUNDLED_DIR / "xs-wide" / "final"


def test_an_unknown_bundled_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="bundled:nope: no such bundled VLM; expected one of bundled:xs, "):
        locate("bundled:nope")
    with pytest.raises(
        FileNotFoundError, match="bundled:nope"
    ):  # for callers that report missing checkpoints
        checkpoint.load_vlm_checkpoint("bundled:nope")


@pytest.mark.parametrize(
    "ref",
    [
        "runs/vlm",  # one '/', but runs/ is a local directory: a path not made yet
        "./x",
        "../x",
        ".x",
        "~/no-such-rosa-dir",
        "/abs/x",
        "a/b/c",  # hub ids have exactly one '/'
        "vlm",  # and an owner
        "runs/",
        "owner/",
        "a\\b",
        "bad..name/x",  # not a valid hub id
    ],
)
def test_what_looks_like_a_path_is_local(elsewhere, ref):
    assert locate(ref).kind == "local"


@pytest.mark.parametrize("ref", [HUB_ID, "Qwen/Qwen2.5-7B-Instruct", "some-owner/vlm"])
def test_owner_slash_name_that_is_not_local_is_a_hub_id(elsewhere, ref):
    r = locate(ref)
    assert r.kind == "hub" and r.path is None and r.source == ref


def test_an_existing_directory_wins_over_the_hub(elsewhere):
    (elsewhere / "llava-hf" / "llava-1.5-7b-hf").mkdir(parents=True)
    assert locate(HUB_ID).kind == "local"
    assert locate(Path("some-owner/vlm")).kind == "local"  # a Path object is a path whatever its shape


@pytest.mark.parametrize("ref", ["runs/vlm", "./x", "/abs/x", "a/b/c", "src/rosa/model/bundled/xs/final"])
def test_a_missing_path_fails_at_once_naming_it_without_the_network(elsewhere, no_hub, ref):
    with pytest.raises(FileNotFoundError, match=re.escape(ref) + ": no such directory .*not a hub id"):
        checkpoint.load_vlm_checkpoint(ref)
    assert no_hub == []  # AutoConfig (the first hub call) was never reached


def test_the_repository_path_outside_the_repository_points_at_the_bundled_name(elsewhere):
    with pytest.raises(FileNotFoundError, match="named bundled:xs, "):
        resolve("src/rosa/model/bundled/xs/final")


def test_a_hub_id_goes_to_the_hub_and_fails_clearly_when_offline(elsewhere, no_hub):
    with pytest.raises(FileNotFoundError, match=re.escape(HUB_ID) + ": no such local directory.*hub"):
        checkpoint.load_vlm_checkpoint(HUB_ID)
    assert no_hub == [HUB_ID]


def test_the_loaders_take_a_bundled_name(elsewhere):
    model, tokenizer, family = checkpoint.load_vlm_checkpoint("bundled:xs")
    assert family.name == "llava" and len(tokenizer) == model.get_input_embeddings().weight.shape[0]
    assert checkpoint.checkpoint_arch("bundled:xs") == "llava"
    again, processor = checkpoint.load_model("bundled:xs")
    assert processor.tokenizer.get_vocab() == tokenizer.get_vocab()


def test_policies_and_train_configs_take_a_bundled_name(elsewhere):
    from rosa.model.checkpoint import resolve_checkpoint
    from rosa.train.config import TrainConfig

    assert resolve_checkpoint("bundled:xs") == BUNDLED_DIR / "xs" / "final"
    # Stored as the directory, so the run key and resume check are those of a run started from the path.
    cfg = TrainConfig(data=("d",), out="o", init="bundled:xs")
    assert cfg.init == str(BUNDLED_DIR / "xs" / "final")
    assert TrainConfig(data=("d",), out="o", init=cfg.init) == cfg
    with pytest.raises(ValueError, match="expected one of bundled:xs"):
        TrainConfig(data=("d",), out="o", init="bundled:xl")


def test_pretrained_is_the_bundled_vlm_of_the_preset(elsewhere):
    assert expand_pretrained("pretrained", "xs") == "bundled:xs"
    assert expand_pretrained("runs/vlm", "xs") == "runs/vlm" and expand_pretrained(None, "xs") is None
    with pytest.raises(ValueError, match="ships none for it.*rosa pretrain --preset s"):
        expand_pretrained("pretrained", "s")
    (elsewhere / "pretrained").mkdir()  # a local folder of that name keeps meaning the folder
    assert expand_pretrained("pretrained", "xs") == "pretrained"


def test_rosa_train_with_a_missing_init_path_fails_fast(elsewhere, no_hub, monkeypatch):
    import rosa.train

    def never(*args, **kwargs):
        raise AssertionError("train() must not start")

    monkeypatch.setattr(rosa.train, "train", never)
    from rosa.cli import app

    args = ["train", "--data", "data/demos", "--out", "runs/rosa", "--init", "runs/vlm", "--no-progress"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert "runs/vlm: no such directory" in r.output and "Traceback" not in r.output
    assert no_hub == []
    r = CliRunner().invoke(app, [*args[:-3], "--init", "bundled:nope", "--no-progress"])
    assert r.exit_code == 2 and "expected one of bundled:xs" in r.output, r.output


def test_a_run_from_bundled_xs_has_the_run_key_of_one_from_the_pretrained_default(tmp_path):
    from rosa.experiments.harness.runner import ArmSpec, DemoSpec, PretrainSpec, Workspace

    ws, demos = Workspace(tmp_path / "work"), DemoSpec(("pick_place",), 5)
    key = {
        init: ws.run_dir(ArmSpec("rosa", demos, init=init), PretrainSpec()).name
        for init in ("pretrained", "bundled:xs")
    }
    assert key["pretrained"] == key["bundled:xs"]
    assert (
        ws.run_dir(ArmSpec("rosa", demos, init=str(BUNDLED_DIR / "xs" / "final")), PretrainSpec()).name
        == key["pretrained"]
    )


def test_rosa_train_from_bundled_xs_outside_the_repository(elsewhere, no_hub):
    from rosa.cli import app
    from rosa.data.store import write_dataset
    from tests.train.test_loop import _samples

    write_dataset(_samples(16, "action", 0), elsewhere / "actions")
    args = ["train", "--data", "actions", "--out", "runs/rosa", "--init", "bundled:xs", "--max-steps", "1"]
    r = CliRunner().invoke(app, [*args, "--batch-size", "4", "--val-fraction", "0.25", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert (elsewhere / "runs" / "rosa" / "final" / "config.json").is_file() and no_hub == []
