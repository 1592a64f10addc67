"""The experiment workspace's run keys: the same study gets the same run names wherever it lives."""

from __future__ import annotations

from pathlib import Path

from rosa.experiments.runner import ArmSpec, DemoSpec, StateSpec, Workspace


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
        for arm in (ArmSpec("baseline", demos, None, 0.0, epochs=1, seed=0),
                    ArmSpec("rosa", demos, st, 0.25, epochs=1, seed=0)):
            run = ws.run_dir(arm)
            assert run.parent == ws.root / "runs"
            names.append(run.name)
    assert names[:2] == names[2:]
    # ...while the key still follows the config.
    ws = Workspace(tmp_path / "a/results", workers=1, progress=False)
    assert ws.run_dir(ArmSpec("baseline", demos, None, 0.0, epochs=2, seed=0)).name != names[0]
