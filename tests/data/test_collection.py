"""What both collectors share: the plan, derived seeds, the output checks, and the per-process envs."""

from __future__ import annotations

import pytest

from rosa.core import EVAL_SEED_START
from rosa.data.collection import check_out_and_size, collection_plan, derive_seed, process_env
from rosa.data.episodes import DemoCollectionConfig


def test_the_plan_is_every_field_but_where_and_how_fast() -> None:
    a = collection_plan(DemoCollectionConfig(tasks=("pick_place",), out="a", workers=1), "demos")
    b = collection_plan(DemoCollectionConfig(tasks=("pick_place",), out="b", workers=4), "demos")
    assert a == b and a["kind"] == "demos" and "out" not in a and "workers" not in a
    assert a["tasks"] == ["pick_place"]
    # Fields added later stay out at their old behaviour, so earlier datasets keep their plan.
    assert "fold_gripper" in a and "augment_span" not in a
    off = collection_plan(DemoCollectionConfig(tasks=("pick_place",), fold_gripper=False), "demos")
    assert "fold_gripper" not in off


def test_derived_seeds_are_stable_distinct_and_training_side() -> None:
    assert derive_seed(0, "pick_place", 1, 0) == derive_seed(0, "pick_place", 1, 0)
    seeds = {derive_seed(base, task, k) for base in (0, 1) for task in ("a", "b") for k in range(20)}
    assert len(seeds) == 80 and max(seeds) < EVAL_SEED_START


def test_an_env_is_built_once_per_key() -> None:
    built: list[str] = []

    def build(name: str):
        built.append(name)
        return object()

    first = process_env(("test", "one"), lambda: build("one"))
    assert process_env(("test", "one"), lambda: build("again")) is first
    assert process_env(("test", "two"), lambda: build("two")) is not first
    assert built == ["one", "two"]


def test_output_and_size_are_checked_before_anything_is_written(tmp_path) -> None:
    check_out_and_size(str(tmp_path / "new" / "set"), 96, "collect demos")
    assert not (tmp_path / "new").exists()
    with pytest.raises(ValueError, match=r"collect states: --image-size: expected an integer in \[96, 336\]"):
        check_out_and_size(str(tmp_path / "x"), 64, "collect states")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is a file; expected a directory"):
        check_out_and_size(str(tmp_path / "file"), 96, "collect demos")
