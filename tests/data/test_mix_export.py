"""Mixing at a ratio, LLaVA export and the contact sheet, on synthetic datasets; plus the CLI wrappers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from rosa.cli import app
from rosa.data.bounds import training_bounds
from rosa.data.mix import mix, mix_dirs, n_state_samples, select_state_indices
from rosa.data.store import load_dataset, read_meta, write_dataset
from rosa.tokenizer import ActionTokenizer
from tests.data.helpers import make_samples


@pytest.fixture()
def two_datasets(tmp_path):
    a = write_dataset(make_samples(20, "action"), tmp_path / "actions")
    s = write_dataset(make_samples(12, "state", seed=3), tmp_path / "states")
    return a, s


def test_ratio_is_exact_and_without_replacement() -> None:
    assert n_state_samples(20, 0.25) == 5
    assert n_state_samples(10, 0.25) == 3  # 2.5 rounds half up
    assert n_state_samples(7, 0.0) == 0 and n_state_samples(7, 1.0) == 7
    idx = select_state_indices(400, 150, 0.25, seed=3)
    assert len(idx) == 100 and len(set(idx.tolist())) == 100 and idx.max() < 150
    assert np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(idx, select_state_indices(400, 150, 0.25, seed=3))
    assert not np.array_equal(idx, select_state_indices(400, 150, 0.25, seed=4))


def test_too_few_states_and_bad_ratio() -> None:
    with pytest.raises(ValueError, match="needs 25 state samples, but the state dataset holds only 24"):
        select_state_indices(100, 24, 0.25)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"ratio must be a number in \[0, 1\]"):
            n_state_samples(10, bad)


def test_mix_datasets(two_datasets, tmp_path) -> None:
    a, s = two_datasets
    mixed, idx = mix(load_dataset(a), load_dataset(s), ratio=0.25, seed=1)
    assert len(mixed) == 25 and len(idx) == 5
    assert list(mixed["kind"]).count("state") == 5
    out = mix_dirs(a, s, tmp_path / "mixed", ratio=0.5, seed=2)
    meta = read_meta(out)
    assert meta["counts"]["by_kind"] == {"action": 20, "state": 10}
    assert meta["mix"]["state_indices"] == select_state_indices(20, 12, 0.5, seed=2).tolist()
    assert meta["sources"]["states"]["path"].endswith("states")
    with pytest.raises(ValueError, match="needs 20 state samples"):
        mix_dirs(a, s, tmp_path / "m2", ratio=1.0)
    with pytest.raises(ValueError, match="only 'action' samples"):
        mix(load_dataset(s), load_dataset(s), ratio=0.1)


def test_export_llava(two_datasets, tmp_path) -> None:
    a, _ = two_datasets
    out = tmp_path / "llava"
    result = CliRunner().invoke(app, ["data", "export-llava", str(a), "--out", str(out)])
    assert result.exit_code == 0, result.output
    records = json.loads((out / "llava.json").read_text())
    assert len(records) == 20
    r = records[3]
    assert r["conversations"][0] == {"from": "human", "value": "<image>\ndo pick_cube"}
    tok = ActionTokenizer(training_bounds((str(a),)))  # the Bounds `rosa train` on this data uses
    ds = load_dataset(a)
    assert r["conversations"][1]["value"] == tok.to_text(tok.encode(np.asarray(ds[3]["target"])))
    assert len(r["conversations"][1]["value"].split()) == 7
    img = np.asarray(Image.open(out / r["image"]).convert("RGB"))
    np.testing.assert_array_equal(img, np.asarray(ds[3]["image"].convert("RGB")))
    assert json.loads((out / "meta.json").read_text())["tokenizer"]["bins"] == 256


def test_show_and_mix_cli(two_datasets, tmp_path) -> None:
    a, s = two_datasets
    runner = CliRunner()
    result = runner.invoke(app, ["data", "show", str(a), "--out", str(tmp_path / "sheet.png"), "-n", "6"])
    assert result.exit_code == 0, result.output
    assert "pick_cube" in result.output and "Bounds" in result.output
    sheet = Image.open(tmp_path / "sheet.png")
    assert sheet.size[0] == 4 * 256
    result = runner.invoke(
        app,
        [
            "data",
            "mix",
            "--actions",
            str(a),
            "--states",
            str(s),
            "--ratio",
            "0.25",
            "--out",
            str(tmp_path / "m"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "20 action + 5 state" in result.output
    result = runner.invoke(
        app,
        [
            "data",
            "mix",
            "--actions",
            str(a),
            "--states",
            str(s),
            "--ratio",
            "2",
            "--out",
            str(tmp_path / "m3"),
        ],
    )
    assert result.exit_code == 2 and "ratio must be" in result.output
    result = runner.invoke(app, ["data", "show", str(tmp_path / "missing")])
    assert result.exit_code == 2 and "not a rosa dataset" in result.output
