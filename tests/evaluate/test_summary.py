"""What an evaluation reports (rosa.evaluate.summary): success rates over repeats, per-variant counts, eval.md."""

from __future__ import annotations

from functools import partial

from rosa.evaluate.config import EpisodeResult, EvalConfig
from rosa.evaluate.summary import summarize, to_markdown

TASK = "pick_place"


# summarize reads no files: the config only says which tasks and how many repeats.
_cfg = partial(EvalConfig, policy="oracle", tasks=(TASK,), out="unused", episodes=4, repeats=1)


def test_held_out_variants_are_counted_per_variant():
    cfg = _cfg(split="unseen")
    rs = [
        EpisodeResult(TASK, 0, i, i, v, ok, 3, "success" if ok else "max_steps", "x")
        for i, (v, ok) in enumerate([("a", True), ("b", False), ("a", False), ("b", False)])
    ]
    out = summarize(rs, cfg)["tasks"][TASK]
    assert out["variants"] == {"a": {"episodes": 2, "successes": 1}, "b": {"episodes": 2, "successes": 0}}
    # The training split has no variants to count.
    train = [EpisodeResult(TASK, 0, i, i, None, True, 3, "success", "x") for i in range(4)]
    assert "variants" not in summarize(train, _cfg())["tasks"][TASK]


def test_the_markdown_gives_a_spread_only_over_several_repeats():
    rs = [
        EpisodeResult(TASK, k, i, i, None, i <= k, 3, "success" if i <= k else "max_steps", "x")
        for k in range(2)
        for i in range(4)
    ]
    two = to_markdown(summarize(rs, _cfg(repeats=2)))
    assert "| pick_place | 37.5 +- 12.5 | max_steps: 5 |" in two and "mean +- std over repeats" in two
    one = to_markdown(summarize(rs[:4], _cfg()))
    assert "| pick_place | 25.0 | max_steps: 3 |" in one and "no spread (n=1)" in one
