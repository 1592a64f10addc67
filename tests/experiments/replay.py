"""What a report from the run records alone may not do: collect, pretrain, train, play or measure again."""

from __future__ import annotations

import pytest


def forbid_recompute(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every stage that produces a recorded outcome raise, so a replay that recomputes one fails."""
    import rosa.data.episodes
    import rosa.data.states
    import rosa.evaluate
    import rosa.train
    import rosa.train.pretrain
    from rosa.experiments.harness import offline

    def refuse(*args, **kwargs):
        raise AssertionError("recomputed a recorded outcome")

    for mod, fn in (
        (rosa.train, "train"),
        (rosa.evaluate, "evaluate"),
        (rosa.train.pretrain, "pretrain"),
        (rosa.data.states, "collect_states"),
        (rosa.data.episodes, "collect_demos"),
        (offline, "keyframe_error"),
        (offline, "state_error"),
        (offline, "prior_state_error"),
    ):
        monkeypatch.setattr(mod, fn, refuse)
