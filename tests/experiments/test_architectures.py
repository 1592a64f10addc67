"""The architecture hypothesis: the held-out keyframe error split by what sets each keyframe, and its test across
the keypoint tower and patch tokens, paired by seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rosa.experiments.architectures import (
    compare_architectures,
    comparison_report,
    keyframe_analysis,
    keyframe_split,
    write_comparison,
)

SEEDS = [str(s) for s in range(8)]


def _kf(obj_cm: float, other_cm: float) -> dict[str, dict[str, float]]:
    """A per-keyframe record with every object-driven cell at ``obj_cm`` and every other cell at ``other_cm``."""
    o, r = obj_cm / 100, other_cm / 100
    return {"pick_place": {"0": o, "1": r, "2": r}, "slide_block": {"0": o, "1": r, "2": r, "3": o},
            "open_drawer": {"0": o, "1": r}}  # fmt: skip


def test_the_split_weights_each_cell_once_and_names_a_record_without_object_keyframes():
    split = keyframe_split(
        {"pick_place": {"0": 0.10, "1": 0.02}, "slide_block": {"0": 0.20, "3": 0.30, "1": 0.04}}
    )
    assert split["object"] == pytest.approx(20.0)  # (10 + 20 + 30) / 3, not weighted by task
    assert split["other"] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="no object-driven keyframe"):
        keyframe_split({"stack": {"1": 0.1}})


def _per_arm(gain_obj: dict[str, float], gain_other: float = 0.0, noise: float = 0.3, seed: int = 0) -> dict:
    """Records of three arms over eight seeds: ROSA's object error lowered by ``gain_obj[comparator]`` cm."""
    rng = np.random.default_rng(seed)
    out: dict = {a: {"seeds": {}} for a in ("baseline", "rosa", "rosa-shuffled")}
    for s in SEEDS:
        base_obj, base_other = 12 + rng.normal(0, 1), 6 + rng.normal(0, 1)
        rosa_obj = base_obj - gain_obj["baseline"] + rng.normal(0, noise)
        shuf_obj = rosa_obj + gain_obj["rosa-shuffled"] + rng.normal(0, noise)
        other = {"baseline": base_other, "rosa": base_other - gain_other, "rosa-shuffled": base_other}
        for a, obj in (("baseline", base_obj), ("rosa", rosa_obj), ("rosa-shuffled", shuf_obj)):
            out[a]["seeds"][s] = {"keyframes": {"per_keyframe_m": _kf(obj, other[a])}}
    return out


def test_rosa_lowering_the_object_keyframes_shows_as_a_gain_on_them_alone():
    k = keyframe_analysis(
        _per_arm({"baseline": 2.0, "rosa-shuffled": 2.0}), ("baseline", "rosa", "rosa-shuffled"), SEEDS
    )
    g = k["gains"]["rosa_vs_baseline"]
    assert g["object"]["mean"] == pytest.approx(2.0, abs=0.3) and g["object"]["p"] < 0.01
    assert g["other"]["mean"] == pytest.approx(0.0) and g["other"]["p"] > 0.05
    assert k["gains"]["rosa_vs_rosa-shuffled"]["object"]["p"] < 0.01
    assert k["per_keyframe_cm"]["baseline"]["slide_block"]["3"] == pytest.approx(
        np.mean([k["split_cm"]["baseline"][s]["object"] for s in SEEDS])
    )


def _study(per_arm: dict, verdict: str = "no effect of the paper's size") -> dict:
    arms = ("baseline", "rosa", "rosa-shuffled")
    return {"analysis": {"seeds_complete": SEEDS, "verdict": verdict,
                         "arms": {a: {"sr_per_seed": [30.0] * len(SEEDS)} for a in arms},
                         "keyframes": keyframe_analysis(per_arm, arms, SEEDS)}}  # fmt: skip


def test_the_hypothesis_needs_the_gain_on_patch_tokens_its_labels_and_the_interaction():
    none = _study(_per_arm({"baseline": 0.0, "rosa-shuffled": 0.0}, seed=1))
    labelled = _study(_per_arm({"baseline": 2.0, "rosa-shuffled": 2.0}, seed=2))
    c = compare_architectures({"xs": none, "xs-vit": labelled})
    assert c["hypothesis"].startswith("supported") and c["interaction"]["object"]["p"] < 0.05
    assert c["closed_loop_gain_points"]["xs-vit"]["0"] == 0.0
    # Both architectures gain alike: no interaction, so not supported.
    assert compare_architectures({"xs": labelled, "xs-vit": labelled})["hypothesis"].startswith(
        "not supported"
    )
    # The extra images, whatever their labels, do it: the shuffled control gains as much.
    images = _study(_per_arm({"baseline": 2.0, "rosa-shuffled": 0.0}, seed=3))
    assert compare_architectures({"xs": none, "xs-vit": images})["hypothesis"].startswith("not supported")


def test_a_reference_stopped_at_its_gate_leaves_the_patch_token_half_alone_tested():
    stopped = {"analysis": {"seeds_complete": [], "verdict": "incomplete"}}
    labelled = _study(_per_arm({"baseline": 2.0, "rosa-shuffled": 2.0}, seed=2))
    c = compare_architectures({"xs": stopped, "xs-vit": labelled})
    assert c["hypothesis"].startswith("xs-vit half supported") and "xs contrast not tested" in c["hypothesis"]
    assert "interaction" not in c and c["candidate_gains"]["rosa-shuffled"]["object"]["p"] < 0.05
    images = _study(_per_arm({"baseline": 2.0, "rosa-shuffled": 0.0}, seed=3))
    assert compare_architectures({"xs": stopped, "xs-vit": images})["hypothesis"].startswith(
        "not supported on xs-vit"
    )
    assert "xs-vit: rosa vs baseline" in comparison_report(c).to_markdown(Path("."))


def test_a_study_without_finished_seeds_is_named(tmp_path):
    done = _study(_per_arm({"baseline": 0.0, "rosa-shuffled": 0.0}))
    with pytest.raises(ValueError, match=r"\['xs-vit'\] have no finished seeds"):
        compare_architectures(
            {"xs": done, "xs-vit": {"analysis": {"seeds_complete": [], "verdict": "not run"}}}
        )
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    (a / "results.json").write_text(json.dumps(done))
    with pytest.raises(FileNotFoundError, match="xs-vit: no results.json"):
        write_comparison({"xs": a, "xs-vit": b}, tmp_path / "out")
    b.mkdir()
    (b / "results.json").write_text(json.dumps(done))
    out = write_comparison({"xs": a, "xs-vit": b}, tmp_path / "out")
    assert json.loads((out / "results.json").read_text())["hypothesis"].startswith("not supported")
    assert "interaction" in (out / "table.md").read_text()
