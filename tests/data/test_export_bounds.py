"""`rosa data export-llava` tokenises with the Bounds `rosa train` uses: one function computes them for both."""

from __future__ import annotations

import inspect
import json
from dataclasses import replace

import click
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import rosa.data.export as data_export
import rosa.train.data as train_data
from rosa.cli import app
from rosa.core import ANGLE_DIMS, FEASIBLE_MARGIN, Bounds
from rosa.data.bounds import training_bounds
from rosa.data.export import BOUNDS_FILE, export_llava
from rosa.data.mix import mix_dirs
from rosa.data.store import bounds_of, load_dataset, target_array, write_dataset
from rosa.tokenizer import ActionTokenizer
from rosa.train import FINAL_DIR, TrainConfig
from rosa.train.data import prepare_data
from tests.data.helpers import make_samples


@pytest.fixture(scope="module")
def dirs(tmp_path_factory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("export_bounds")
    a = write_dataset(make_samples(24, "action", seed=0), root / "actions")  # 6 episodes
    s = write_dataset(make_samples(16, "state", seed=3), root / "states")
    m = mix_dirs(a, s, root / "mixed", ratio=0.25, seed=1)
    return {"actions": str(a), "states": str(s), "mixed": str(m)}


def _export(args: list[str]) -> None:
    result = CliRunner().invoke(app, ["data", "export-llava", *args])
    assert result.exit_code == 0, result.output


def _exported_bins(out) -> np.ndarray:
    records = json.loads((out / "llava.json").read_text())
    return np.asarray([[int(x) for x in r["conversations"][1]["value"].split()] for r in records])


def test_export_defaults_decode_with_a_default_training_runs_tokenizer(dirs, tmp_path):
    from rosa.model.processor import RosaProcessor

    out, run = tmp_path / "llava", tmp_path / "run"
    _export([dirs["actions"], "--out", str(out)])
    args = ["train", "--data", dirs["actions"], "--out", str(run), "--max-steps", "1", "--batch-size", "8"]
    result = CliRunner().invoke(app, [*args, "--save-every-steps", "1000", "--no-progress"])
    assert result.exit_code == 0, result.output
    processor = RosaProcessor.from_pretrained(run / FINAL_DIR)
    # The very same file as the checkpoint's, source included.
    assert (out / BOUNDS_FILE).read_text() == (run / FINAL_DIR / BOUNDS_FILE).read_text()
    exported = Bounds.load(out / BOUNDS_FILE)
    assert exported == processor.bounds
    assert Bounds.from_dict(json.loads((out / "meta.json").read_text())["tokenizer"]["bounds"]) == exported
    # The run's tokenizer turns the exported tokens back into the dataset's actions, to within one bin.
    targets = target_array(load_dataset(dirs["actions"])).astype(np.float64)
    decoded = processor.decode_bins(_exported_bins(out))
    err = np.abs(decoded - processor.bounds.unwrap(targets))
    err[:, list(ANGLE_DIMS)] = np.abs(np.angle(np.exp(1j * err[:, list(ANGLE_DIMS)])))
    assert np.all(err <= processor.action_tokenizer.bin_width + 1e-9)
    # What the export used before: the dataset's own min/max; those bins would have decoded somewhere else.
    assert bounds_of(dirs["actions"]).low != processor.bounds.low


@pytest.mark.parametrize(
    ("data", "options", "config"),
    [
        ("mixed", [], {}),
        ("actions", ["--states", "states"], {"states": ("states",)}),
        ("actions", ["--states", "states", "--bounds", "all"], {"states": ("states",), "bounds": "all"}),
        ("mixed", ["--bounds", "all"], {"bounds": "all"}),
        ("actions", ["--bounds-margin", "0.1,0.2"], {"bounds_margin": (0.1, 0.2)}),
        (
            "actions",
            ["--bounds-from", "actions", "--bounds-from", "mixed"],
            {"bounds_from": ("actions", "mixed")},
        ),
    ],
)
def test_export_options_give_the_bounds_of_the_run_given_the_same(dirs, tmp_path, data, options, config):
    out = tmp_path / "llava"
    _export([dirs[data], "--out", str(out), *(dirs.get(o, o) for o in options)])
    cfg = TrainConfig(
        data=(dirs[data],),
        out="unused",
        **{k: tuple(dirs[d] for d in v) if k in ("states", "bounds_from") else v for k, v in config.items()},
    )
    run = prepare_data(
        cfg.data,
        cfg.states,
        cfg.ratio,
        cfg.redraw_states,
        cfg.val_fraction,
        cfg.seed,
        bounds=cfg.bounds,
        bounds_margin=cfg.bounds_margin,
        bounds_from=cfg.bounds_from,
    )
    assert Bounds.load(out / BOUNDS_FILE).to_dict() == run.bounds.to_dict()
    rule = json.loads((out / "meta.json").read_text())["bounds_rule"]
    assert rule == {
        "data": list(cfg.data),
        "states": list(cfg.states),
        "bounds": cfg.bounds,
        "bounds_margin": list(cfg.bounds_margin),
        "bounds_from": list(cfg.bounds_from),
    }


def test_train_bounds_are_the_formula_they_were(dirs):
    """The numbers training always used, written out: moving the rule into one function changed none of them."""
    a, s, m = dirs["actions"], dirs["states"], dirs["mixed"]
    t_a, t_s, t_m = (target_array(load_dataset(d)) for d in (a, s, m))
    kinds_m = np.asarray(load_dataset(m)["kind"])
    old_actions = Bounds.fit(t_a).widen(*FEASIBLE_MARGIN)
    cases = [
        (
            (a,),
            (),
            {},
            replace(old_actions, source=f'the action samples of ["{a}"] widened by [0.02, 0.05] (m, rad)'),
        ),
        (
            (a,),
            (s,),
            {},
            replace(old_actions, source=f'the action samples of ["{a}"] widened by [0.02, 0.05] (m, rad)'),
        ),
        (
            (m,),
            (),
            {},
            replace(
                Bounds.fit(t_m[kinds_m == "action"]).widen(*FEASIBLE_MARGIN),
                source=f'the action samples of ["{m}"] widened by [0.02, 0.05] (m, rad)',
            ),
        ),
        (
            (s,),
            (),
            {},
            replace(
                Bounds.fit(t_s).widen(*FEASIBLE_MARGIN),
                source=f'the state samples of ["{s}"] widened by [0.02, 0.05] (m, rad)',
            ),
        ),
        ((a,), (), {"bounds": "all"}, bounds_of(a)),
        (
            (a,),
            (s,),
            {"bounds": "all"},
            Bounds.fit(np.concatenate([t_a, t_s]), source=f'fitted by rosa.train on ["{a}", "{s}"]'),
        ),
        (
            (a,),
            (),
            {"bounds_from": (m,), "bounds_margin": (0.1, 0.3)},
            replace(
                Bounds.fit(t_m[kinds_m == "action"]).widen(0.1, 0.3),
                source=f'the action samples of ["{m}"] widened by [0.1, 0.3] (m, rad)',
            ),
        ),
    ]
    for data, states, kw, want in cases:
        ratio = 0.25 if states else 0.0
        got = prepare_data(data, states, ratio, True, 0.1, 0, **kw).bounds.to_dict()
        assert got == want.to_dict() == training_bounds(data, states, **kw).to_dict(), (data, states, kw)


def test_train_and_export_both_call_the_one_function(dirs, tmp_path, monkeypatch):
    calls = []
    marker = Bounds((0.0,) * 7, (1.0,) * 7, source="the shared function's answer")

    def spy(data, states=(), bounds="actions", bounds_margin=FEASIBLE_MARGIN, bounds_from=()):
        calls.append((tuple(data), tuple(states), bounds, tuple(bounds_margin), tuple(bounds_from)))
        return marker

    assert train_data.training_bounds is data_export.training_bounds is training_bounds  # one function
    monkeypatch.setattr(train_data, "training_bounds", spy)
    monkeypatch.setattr(data_export, "training_bounds", spy)
    a, s = dirs["actions"], dirs["states"]
    run = prepare_data((a,), (s,), 0.25, True, 0.1, 0, bounds_margin=(0.1, 0.2))
    out = export_llava(a, tmp_path / "llava", states=(s,), bounds_margin=(0.1, 0.2))
    assert calls == [((a,), (s,), "actions", (0.1, 0.2), ())] * 2
    assert run.bounds is marker
    assert Bounds.load(out / BOUNDS_FILE) == marker
    meta = json.loads((out / "meta.json").read_text())
    assert ActionTokenizer.from_dict(meta["tokenizer"]).bounds == marker


def test_export_llava_options_have_train_s_defaults():
    root = typer.main.get_command(app)
    ctx = click.Context(root)
    train = {p.name: p for p in root.get_command(ctx, "train").params}
    data_group = root.get_command(ctx, "data")
    export = {p.name: p for p in data_group.get_command(click.Context(data_group), "export-llava").params}
    for name in ("states", "bounds", "bounds_margin"):
        assert export[name].opts == train[name].opts and export[name].default == train[name].default, name
    assert export["bounds_from"].default in (None, []) and TrainConfig.bounds_from == ()


def test_export_refuses_what_train_refuses(dirs, tmp_path):
    runner = CliRunner()
    for args, message in [
        ([dirs["mixed"], "--states", dirs["states"]], "a mixed dataset"),
        ([dirs["actions"], "--bounds", "all", "--bounds-from", dirs["actions"]], "bounds_from"),
        ([dirs["actions"], "--bounds", "wide"], "bounds: expected one of"),
        ([dirs["actions"], "--bounds-margin", "0.1"], "--bounds-margin"),
    ]:
        result = runner.invoke(app, ["data", "export-llava", *args, "--out", str(tmp_path / "x")])
        assert result.exit_code == 2 and message in result.output, (args, result.output)
        assert not (tmp_path / "x").exists()


def test_export_llava_defaults_are_train_config_s():
    # The data layer cannot import TrainConfig, so export_llava spells the defaults out; they must stay equal.
    params = inspect.signature(export_llava).parameters
    for name in ("states", "bounds", "bounds_margin", "bounds_from"):
        assert params[name].default == getattr(TrainConfig, name), name
