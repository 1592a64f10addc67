"""``rosa experiment one-shot``: its arms train on every demo."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_one_shot_arms_train_on_every_demo(tmp_path, monkeypatch):
    # One demo per task and validation by episode would hold out whole tasks' only demos.
    from rosa.experiments import one_shot as module
    from rosa.experiments.harness.study import Experiment, get_scale

    exp = Experiment("one-shot", get_scale("default"), results_root=tmp_path, progress=False)
    arms = []
    monkeypatch.setattr(exp, "over_seeds", lambda make_arm, ev=None: arms.append(make_arm(0)) or {})
    monkeypatch.setattr(exp, "write", lambda results, report: tmp_path)
    monkeypatch.setattr(module, "one_shot_report", lambda exp, res: None)
    module.one_shot(exp)
    assert [a.name for a in arms] == ["baseline", "rosa", "rosa-r1"]
    for arm in arms:
        assert arm.demos.demos_per_task == 1 and arm.epochs == 400
        assert exp.ws.train_config(arm, exp.pre, make=False).val_fraction == 0.0
    # The other tables' arms keep the default split (and so their recorded run names).
    assert exp.ws.train_config(exp.arm("baseline", exp.demos(50), 0), exp.pre, make=False).val_fraction == 0.1
