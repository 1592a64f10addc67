"""The experiment workspace's run keys: the same study gets the same run names wherever it lives."""

from __future__ import annotations

import json
from pathlib import Path

from rosa.experiments.harness.runner import ArmSpec, DemoSpec, StateSpec, Workspace


def test_run_names_do_not_depend_on_the_results_location(tmp_path, monkeypatch):
    import rosa.data.episodes as episodes
    import rosa.data.states as states_mod

    # Collection itself is not under test: record the planned directory instead of simulating.
    def fake_collect(cfg, progress=True):
        Path(cfg.out).mkdir(parents=True)
        (Path(cfg.out) / "meta.json").write_text("{}")

    monkeypatch.setattr(episodes, "collect_demos", fake_collect)
    monkeypatch.setattr(states_mod, "collect_states", fake_collect)
    demos = DemoSpec(("pick_place",), 2)
    st = StateSpec("relevant", 2, 2, tasks=("pick_place",))
    names = []
    for where in ("a/results", "b/elsewhere/results"):
        ws = Workspace(tmp_path / where, workers=1, progress=False)
        for arm in (
            ArmSpec("baseline", demos, None, 0.0, epochs=1, seed=0),
            ArmSpec("rosa", demos, st, 0.25, epochs=1, seed=0),
        ):
            run = ws.run_dir(arm)
            assert run.parent == ws.root / "runs"
            names.append(run.name)
    assert names[:2] == names[2:]
    # ...while the key still follows the config.
    ws = Workspace(tmp_path / "a/results", workers=1, progress=False)
    assert ws.run_dir(ArmSpec("baseline", demos, None, 0.0, epochs=2, seed=0)).name != names[0]


def test_a_new_bundled_vlm_gets_new_run_names(tmp_path, monkeypatch):
    """The bundled VLM lives at one path whatever recipe made it; runs started from it are keyed by that recipe,
    so records measured from an earlier bundled VLM are never reused for a new one."""
    import json

    import rosa

    pkg = tmp_path / "pkg"
    ckpt = pkg / "model" / "bundled" / "xs" / "final"
    ckpt.mkdir(parents=True)
    monkeypatch.setattr(rosa, "__file__", str(pkg / "__init__.py"))
    ws = Workspace(tmp_path / "results", workers=1, progress=False)
    recipe = ckpt.parent / "recipe.json"
    keys = []
    for r in ({"epochs": 8}, {"epochs": 8, "arm_fraction": 0.5}):
        recipe.write_text(json.dumps({"recipe": r}))
        keys.append(ws._init_key(str(ckpt)))
    assert keys[0].startswith("rosa:model/bundled/xs/final@") and keys[0] != keys[1]
    # A checkpoint of the workspace is already keyed by its recipe through its directory name.
    own = ws.root / "pretrain" / "xs-abc" / "final"
    assert ws._init_key(str(own)) == "workspace:pretrain/xs-abc/final"


def test_recorded_run_names_stay_when_training_fields_are_added(tmp_path, monkeypatch):
    """Run names are config hashes, and measured outcomes are stored under them. The demo's 15-epoch arms
    (gripper folded, bundled VLM, the README's *Results of the main job*) were recorded as these two names; a
    new TrainConfig field at its old behaviour (``bin_sigma=0``) must not rename them. They were recorded with the
    experts of ``EXPERT_VERSION`` 1 (before the field existed)."""
    import rosa.data.episodes as episodes
    import rosa.data.states as states_mod
    import rosa.sim.tasks.base as base
    from rosa.experiments.demo import DEFAULT_TASKS

    def fake_collect(cfg, progress=True):
        Path(cfg.out).mkdir(parents=True)
        (Path(cfg.out) / "meta.json").write_text("{}")

    monkeypatch.setattr(episodes, "collect_demos", fake_collect)
    monkeypatch.setattr(states_mod, "collect_states", fake_collect)
    monkeypatch.setattr(base, "EXPERT_VERSION", 1)
    demos = DemoSpec(DEFAULT_TASKS, 60, seed=0, image_size=96, fold_gripper=True)
    st = StateSpec("relevant", 50, 8, tasks=DEFAULT_TASKS, seed=0, image_size=96)
    # The VLM bundled then (fruit-and-container scenes only), at the package path the run key names.
    import rosa

    pkg = tmp_path / "pkg"
    vlm = pkg / "model" / "bundled" / "xs" / "final"
    vlm.mkdir(parents=True)
    monkeypatch.setattr(rosa, "__file__", str(pkg / "__init__.py"))
    recipe = {
        "preset": "xs",
        "scenes": 1000,
        "epochs": 8,
        "max_steps": 0,
        "lr": 0.0003,
        "batch_size": 32,
        "seed": 300000000,
        "val_fraction": 0.05,
        "tower_steps": 1500,
        "tower_lr": 0.001,
        "tower_batch_size": 32,
        "arm_fraction": 0.5,
    }
    (vlm.parent / "recipe.json").write_text(json.dumps({"recipe": recipe}))
    common = dict(
        demos=demos, preset="xs", init=str(vlm), epochs=15, seed=0, freeze_vision=True, bounds="all"
    )
    ws = Workspace(tmp_path / "work", workers=1, progress=False)
    assert ws.run_dir(ArmSpec("baseline", **common)).name == "baseline-5bb70294ad"
    assert ws.run_dir(ArmSpec("rosa", states=st, ratio=0.25, **common)).name == "rosa-fff387fa9c"


def _call_into(ask, got: list[Path]) -> None:
    got.append(ask())


def test_two_collectors_of_one_set_collect_it_once(tmp_path, monkeypatch):
    import threading

    import rosa.data.episodes as episodes
    import rosa.data.states as states_mod

    # Two studies sharing a workspace (one process per --runs) ask for the same demos and state pool at once: the
    # second waits for the first and reuses its set instead of collecting beside it.
    calls: list[str] = []
    first_inside, second_inside, go_on = threading.Event(), threading.Event(), threading.Event()

    def slow_collect(cfg, progress=True):
        calls.append(cfg.out)
        (second_inside if len(calls) > 1 else first_inside).set()
        go_on.wait(30)
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        (Path(cfg.out) / "meta.json").write_text("{}")

    monkeypatch.setattr(episodes, "collect_demos", slow_collect)
    monkeypatch.setattr(states_mod, "collect_states", slow_collect)
    ws = Workspace(tmp_path / "results", workers=1, progress=False)
    for ask in (
        lambda: ws.demos(DemoSpec(("pick_place",), 2)),
        lambda: ws.states(StateSpec("relevant", 2, 2, tasks=("pick_place",))),
    ):
        calls.clear()
        for e in (first_inside, second_inside, go_on):
            e.clear()
        got: list[Path] = []
        threads = [threading.Thread(target=_call_into, args=(ask, got)) for _ in range(2)]
        threads[0].start()
        assert first_inside.wait(30)
        threads[1].start()
        # Unlocked, the second caller would find no finished set and start collecting within this wait.
        assert not second_inside.wait(2)
        go_on.set()
        for t in threads:
            t.join(60)
        assert len(calls) == 1 and len(got) == 2 and got[0] == got[1]
        assert (got[0] / "meta.json").exists()
