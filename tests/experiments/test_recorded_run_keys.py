"""The committed results stay valid: the current code gives every recorded run the name (a hash of its training
config) and every outcome the key under which ``results/run-records*.json`` holds it.

The records store no configs, so each committed study is replayed from its definition at its recorded scale: every
arm is named as a run would name it, nothing is collected, trained or evaluated, and every outcome must come from the
committed records. A changed recipe, a moved default or a new field in a run key makes a run unknown and fails here,
before a study retrains it (or, worse, a study running beside this checkout starts writing under new names).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import pytest

import rosa.experiments.harness.offline
from rosa.experiments import confirmatory, data_scale, mechanism, one_shot, probe, ratio, scenes, unseen
from rosa.experiments.harness.runner import EvalSpec, Workspace
from rosa.experiments.harness.study import Experiment, get_scale, recorded_fields

RESULTS = Path(__file__).resolve().parents[2] / "results"
# Committed studies that name their runs: (directory, experiment, scale).
CLOSED_LOOP_TABLES = [
    ("data-scale", "data-scale", "default"),
    ("one-shot", "one-shot", "default"),
    ("ratio", "ratio", "default"),
    ("scenes", "scenes", "default"),
    ("unseen", "unseen", "default"),
    ("unseen-wide-vlm", "unseen", "wide-vlm"),
]
STUDIES = {
    "data-scale": data_scale.data_scale,
    "one-shot": one_shot.one_shot,
    "ratio": ratio.ratio,
    "scenes": scenes.scenes,
    "unseen": unseen.unseen,
}


def _records(scale: str) -> dict[str, dict[str, Any]]:
    suffix = "" if scale == "default" else f"-{scale}"
    return json.loads((RESULTS / f"run-records{suffix}.json").read_text())["runs"]


def _named_runs(results: Any) -> set[str]:
    """Every run a results.json names: the items of ``runs`` lists and the values of ``run`` keys."""
    out: set[str] = set()
    if isinstance(results, dict):
        for k, v in results.items():
            if k == "runs" and isinstance(v, list):
                out |= {Path(p).name for p in v}
            elif k == "run" and isinstance(v, str):
                out.add(v)
            else:
                out |= _named_runs(v)
    elif isinstance(results, list):
        for v in results:
            out |= _named_runs(v)
    return out


def _naming_only(ws: Workspace) -> None:
    """Make ``ws`` name its stages without collecting, pretraining, training or evaluating anything."""

    def refuse(arm, spec=None, pretrain=None):
        raise AssertionError(
            f"{arm.name} seed {arm.seed}: no committed record under its current run key "
            f"{ws.run_dir(arm, pretrain).name} (or an outcome of it is missing)"
        )

    ws.demos = lambda spec, make=True: Workspace.demos(ws, spec, make=False)  # type: ignore[method-assign]
    ws.states = lambda spec, make=True: Workspace.states(ws, spec, make=False)  # type: ignore[method-assign]
    ws.train = refuse  # type: ignore[method-assign]
    ws.evaluate = refuse  # type: ignore[method-assign]


class _Replay(Experiment):
    """An Experiment whose every outcome comes from the committed records; it notes the runs it names."""

    def __init__(self, name: str, scale: str, root: Path, samples_per_scene: int | None) -> None:
        super().__init__(name, get_scale(scale), root, workers=1, progress=False)
        _naming_only(self.ws)
        # At the default scale the pool size follows from the collected demos; the studies record what it was.
        self._per_scene = samples_per_scene
        self.named: set[str] = set()

    def evaluate(self, arm, ev=None) -> dict:
        self.named.add(self.ws.run_dir(arm, self.pre).name)
        return super().evaluate(arm, ev)


def _fresh_root(tmp_path: Path, scale: str, parents: bool = False) -> Path:
    """A results root with the committed records only (copied: a replay must never write the committed file)."""
    root = tmp_path / "results"
    root.mkdir(parents=parents)
    suffix = "" if scale == "default" else f"-{scale}"
    shutil.copy(RESULTS / f"run-records{suffix}.json", root)
    return root


def _recorded_samples_per_scene() -> int:
    return int(json.loads((RESULTS / "scenes" / "results.json").read_text())["samples_per_scene"])


@pytest.mark.parametrize(("directory", "name", "scale"), CLOSED_LOOP_TABLES)
def test_a_committed_table_replays_from_its_records_under_the_current_run_keys(
    directory, name, scale, tmp_path, monkeypatch
):
    committed = json.loads((RESULTS / directory / "results.json").read_text())
    assert committed["experiment"] == name and committed["scale"]["name"] == scale
    # The per-task-keyframe prior is computed from the demos, which a fresh checkout lacks; it is no run key.
    monkeypatch.setattr(
        rosa.experiments.harness.offline, "per_task_keyframe_prior_error", lambda *a: {"mean_m": 0.0}
    )
    root = _fresh_root(tmp_path, scale)
    exp = _Replay(name, scale, root, _recorded_samples_per_scene())
    STUDIES[name](exp)
    assert exp.named == _named_runs(committed)
    assert exp.named <= set(_records(scale))
    # Nothing was missing, so nothing was written: the records are the committed ones, byte for byte.
    for copy in root.glob("run-records*.json"):
        assert copy.read_bytes() == (RESULTS / copy.name).read_bytes()


def test_the_committed_probe_rows_keep_their_run_keys(tmp_path):
    committed = json.loads((RESULTS / "probe" / "results.json").read_text())
    exp = _Replay("probe", "default", _fresh_root(tmp_path, "default"), _recorded_samples_per_scene())
    probe_set = exp.ws.states(probe.probe_set_spec(exp))
    assert probe_set.name == committed["data"]["probe_set"]
    records = _records("default")
    for row, make in probe.probe_arms(exp).items():
        runs = [exp.ws.run_dir(make(s), exp.pre).name for s in exp.scale.seeds]
        assert runs == committed["models"][row]
        assert all(f"probe-{probe_set.name}" in records[r] for r in runs)


def test_the_committed_mechanism_study_keeps_its_run_keys(tmp_path):
    committed = json.loads((RESULTS / "mechanism" / "results.json").read_text())
    cfg = mechanism.recorded_config(committed)
    # Every recorded field is still a field, with its recorded value.
    assert committed["config"] == json.loads(json.dumps(asdict(cfg)))
    exp = mechanism.experiment_for(cfg, "default", _fresh_root(tmp_path, "default"))
    _naming_only(exp.ws)
    records, per_scene = _records("default"), committed["samples_per_scene"]
    ev = exp.ws.eval_name(EvalSpec(cfg.tasks, cfg.eval_episodes, 1, cfg.eval_max_steps))
    for seed in cfg.seeds:
        base = exp.ws.run_dir(mechanism.arms(cfg, seed, per_scene)["baseline"], exp.pre).name
        arms = mechanism.arms(cfg, seed, per_scene, matched_steps=records[base]["steps"])
        for name in cfg.arms:
            run = exp.ws.run_dir(arms[name], exp.pre).name
            assert run == committed["arms"][name]["seeds"][str(seed)]["run"]
            assert f"states-{committed['data']['heldout_states']}" in records[run]
            if name in cfg.closed_loop:
                assert ev in records[run]


# Pilots run from an arm-text VLM pretrained in their workspace, before the same recipe was shipped
# (bundled:xs-arm-text): their runs are keyed by that workspace path, which takes precedence over the shipped one.
WORKSPACE_START = {
    "confirmatory-arm-text/pilot-500-scenes.json",
    "confirmatory-arm-text/first-start/pilot-2000-scenes.json",
}


# Every committed confirmatory folder that holds a pilot: a new architecture or ratio is covered without listing it.
PILOT_FOLDERS = sorted(
    d.name for d in RESULTS.glob("confirmatory*") if d.is_dir() and any(d.glob("**/pilot*.json"))
)


def test_the_pilot_replay_finds_the_committed_pilots():
    assert {"confirmatory", "confirmatory-arm-text", "confirmatory-arm-text-xs-vit-1to2"} <= set(
        PILOT_FOLDERS
    )


@pytest.mark.parametrize("start", PILOT_FOLDERS)
def test_the_committed_confirmatory_pilots_keep_their_run_keys_and_file_names(start, tmp_path):
    from rosa.experiments.harness.runner import config_hash
    from rosa.pretrain import recipe_of

    records = _records("default")
    pilots = sorted((RESULTS / start).glob("**/pilot*.json"))
    assert pilots
    for path in pilots:
        committed = json.loads(path.read_text())
        cfg = confirmatory.ConfirmatoryConfig(
            **recorded_fields(confirmatory.ConfirmatoryConfig, committed["config"])
        )
        assert confirmatory.pilot_stem(cfg) == path.stem
        exp = confirmatory.experiment_for(
            cfg,
            "default",
            _fresh_root(
                tmp_path / "-".join(path.relative_to(RESULTS).with_suffix("").parts), "default", parents=True
            ),
            1,
            False,
        )
        assert exp.out.name == start
        _naming_only(exp.ws)
        if path.relative_to(RESULTS).as_posix() in WORKSPACE_START:
            recipe = recipe_of(exp.ws.pretrain_config(exp.pre))
            (exp.ws.root / "pretrain" / f"{cfg.preset}-{config_hash(recipe)}" / "final").mkdir(parents=True)
        held = exp.ws.states(confirmatory.heldout_states_spec(cfg))
        for row in committed["lengths"]:
            arm = confirmatory.arms(replace(cfg, steps=row["steps"]), committed["seed"])["rosa"]
            run = exp.ws.run_dir(arm, exp.pre).name
            assert run == row["run"] and f"states-{held.name}" in records[run]


def test_the_replay_fails_when_a_run_key_changes(tmp_path):
    # The guard can fail: one more epoch for every arm gives run names the records do not know.
    exp = _Replay("ratio", "default", _fresh_root(tmp_path, "default"), _recorded_samples_per_scene())
    exp.scale = replace(exp.scale, epochs=exp.scale.epochs + 1)
    with pytest.raises(AssertionError, match="no committed record under its current run key"):
        ratio.ratio(exp)
