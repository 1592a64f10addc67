"""Does ROSA's lesson reach the objects? The confirmatory study's held-out keyframe error split by what sets each
keyframe, and the split compared across architectures (the keypoint tower against patch tokens).

The hypothesis (``docs/research/2026-12-24-patch-token-protocol.md``, fixed before any result): patch tokens share
one positional code between the arm and every object, so if state labels teach "this image location is that robot
coordinate", the lesson lowers the error of the keyframes that the objects set, on patch tokens and not on keypoints.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from rosa.experiments.harness.report import Report
from rosa.experiments.harness.stats import seed_differences_test

# Keyframes set by the objects, not the arm: where the arm goes first from its fixed home pose, and slide_block's
# push end (set by the block and the target). Fixed from the mechanism study, before either study's results.
OBJECT_KEYFRAMES: dict[str, tuple[int, ...]] = {
    "pick_place": (0,),
    "slide_block": (0, 3),
    "open_drawer": (0,),
}
PARTS = ("object", "other")
COMPARATORS = ("baseline", "rosa-shuffled")
ALPHA = 0.05


def keyframe_split(per_keyframe_m: dict[str, dict[str, float]]) -> dict[str, float]:
    """A run's held-out keyframe error (cm) averaged over the object-driven (task, keyframe) cells and over the
    others, each cell weighted equally."""
    parts: dict[str, list[float]] = {p: [] for p in PARTS}
    for task, cells in per_keyframe_m.items():
        for k, err in cells.items():
            parts["object" if int(k) in OBJECT_KEYFRAMES.get(task, ()) else "other"].append(100 * err)
    if not parts["object"]:
        raise ValueError(
            f"keyframe split: no object-driven keyframe among {sorted(per_keyframe_m)} (expected one of "
            f"{sorted(OBJECT_KEYFRAMES)})"
        )
    return {p: float(np.mean(v)) if v else float("nan") for p, v in parts.items()}


def keyframe_analysis(per_arm: dict[str, Any], arms: tuple[str, ...], seeds: list[str]) -> dict[str, Any]:
    """Per arm: the per-keyframe error table (cm, mean over ``seeds``) and each seed's split; per comparator: ROSA's
    per-seed gain on each part (comparator's error minus ROSA's, cm) with its one-sided sign-flip test."""
    table: dict[str, dict[str, dict[str, float]]] = {}
    split: dict[str, dict[str, dict[str, float]]] = {}
    for a in arms:
        recs = [per_arm[a]["seeds"][s]["keyframes"]["per_keyframe_m"] for s in seeds]
        table[a] = {
            t: {k: float(np.mean([100 * r[t][k] for r in recs if k in r.get(t, {})])) for k in cells}
            for t, cells in recs[0].items()
        }
        split[a] = {s: keyframe_split(r) for s, r in zip(seeds, recs, strict=True)}
    gains: dict[str, Any] = {}
    for other in [c for c in COMPARATORS if c in arms]:
        gains[f"rosa_vs_{other}"] = {
            p: _gain_test([split[other][s][p] - split["rosa"][s][p] for s in seeds], seeds) for p in PARTS
        }
    return {"object_keyframes": {t: list(k) for t, k in OBJECT_KEYFRAMES.items()}, "per_keyframe_cm": table,
            "split_cm": split, "gains": gains}  # fmt: skip


def _gain_test(d: list[float], seeds: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {"per_seed": dict(zip(seeds, d, strict=True))}
    if len(d) >= 2:
        out.update(seed_differences_test(d))
    return out


def keyframe_tables(rep: Report, k: dict[str, Any]) -> Report:
    """The per-keyframe table and the split's tests, for one study's report."""
    arms = list(k["per_keyframe_cm"])
    first = k["per_keyframe_cm"][arms[0]]
    rows = []
    for task in first:
        for kf in first[task]:
            mark = " (object)" if int(kf) in OBJECT_KEYFRAMES.get(task, ()) else ""
            rows.append(
                [
                    task,
                    kf + mark,
                    *[f"{k['per_keyframe_cm'][a][task].get(kf, float('nan')):.2f}" for a in arms],
                ]
            )
    rep.heading("Held-out keyframe error per keyframe (cm, mean over seeds)")
    rep.table(["task", "keyframe", *arms], rows)
    rep.text(
        "Object-driven keyframes: keyframe 0 of every task and slide_block's keyframe 3. Gain: the comparator's error "
        "minus ROSA's, per seed (positive: ROSA lower); one-sided exact sign-flip over seeds."
    )
    trows = []
    for comp, parts in k["gains"].items():
        for p, g in parts.items():
            if "p" in g:
                trows.append([comp.replace("_", " "), p, f"{g['mean']:+.2f} ± {g['sd']:.2f}", f"{g['p']:.3f}",
                              f"[{g['low']:+.2f}, {g['high']:+.2f}]"])  # fmt: skip
    if trows:
        rep.table(["comparison", "keyframes", "gain (cm, mean ± sample std)", "p", "95 % interval"], trows)
    return rep


# --------------------------------------------------------------------------- across architectures
def compare_architectures(studies: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The hypothesis from two finished confirmatory studies' ``results.json`` (``{preset: results}``): the first
    preset is the reference (keypoints), the second the candidate (patch tokens). Pairs by seed, since both train on
    each seed's same demos and pool."""
    if len(studies) != 2:
        raise ValueError(f"compare_architectures: expected two studies, got {sorted(studies)}")
    (ref, r_ref), (cand, r_cand) = studies.items()
    kf = {p: r["analysis"].get("keyframes") for p, r in studies.items()}
    if not kf[cand]:
        raise ValueError(f"compare_architectures: {[cand]} have no finished seeds with keyframe records")
    # A reference stopped at its own gate leaves only the candidate's two tests (the protocol's second amendment).
    alone = not kf[ref]
    seeds = list(r_cand["analysis"]["seeds_complete"])
    if not alone:
        seeds = [s for s in r_ref["analysis"]["seeds_complete"] if s in seeds]
    out: dict[str, Any] = {"reference": ref, "candidate": cand, "seeds": seeds,
                           "verdicts": {p: r["analysis"]["verdict"] for p, r in studies.items()}}  # fmt: skip
    untested = f"; the {ref} contrast not tested ({ref} has no finished seed)" if alone else ""
    if len(seeds) < 2:
        where = cand if alone else "both architectures"
        out["hypothesis"] = f"not tested: {len(seeds)} seed(s) finished on {where}{untested}"
        return out
    cand_tests = {
        comp: {part: seed_differences_test(_gains(kf[cand], seeds, part, comp)) for part in PARTS}
        for comp in COMPARATORS
        if comp in kf[cand]["split_cm"]
    }
    out["candidate_gains"] = cand_tests
    both = all(comp in cand_tests and cand_tests[comp]["object"]["p"] < ALPHA for comp in COMPARATORS)
    if alone:
        out["hypothesis"] = (
            f"{cand} half supported: ROSA lowers the object-driven keyframes' error against the baseline and the "
            f"shuffled control (each p < {ALPHA:g}){untested}"
            if both
            else f"not supported on {cand}: a test has p >= {ALPHA:g} (intervals below){untested}"
        )
        return out
    out["interaction"] = {
        part: seed_differences_test(
            np.subtract(_gains(kf[cand], seeds, part, "baseline"), _gains(kf[ref], seeds, part, "baseline"))
        )
        for part in PARTS
    }
    out["closed_loop_gain_points"] = {
        p: {s: _sr(r, "rosa", s) - _sr(r, "baseline", s) for s in seeds} for p, r in studies.items()
    }
    out["hypothesis"] = (
        f"supported: on {cand}, ROSA lowers the object-driven keyframes' error against the baseline and the shuffled "
        f"control, by more than on {ref} (each p < {ALPHA:g})"
        if both and out["interaction"]["object"]["p"] < ALPHA
        else "not supported: at least one of the three tests has p >= 0.05 (intervals below)"
    )
    return out


def _gains(k: dict[str, Any], seeds: list[str], part: str, comp: str) -> list[float]:
    return [k["split_cm"][comp][s][part] - k["split_cm"]["rosa"][s][part] for s in seeds]


def _sr(results: dict[str, Any], arm: str, seed: str) -> float:
    seeds = results["analysis"]["seeds_complete"]
    return results["analysis"]["arms"][arm]["sr_per_seed"][seeds.index(seed)]


def comparison_report(c: dict[str, Any]) -> Report:
    rep = Report("ROSA decided, per architecture")
    rep.table(
        ["architecture", "verdict (closed loop, the primary test)"],
        [[p, v] for p, v in c["verdicts"].items()],
    )
    rep.text(
        f"**The architecture hypothesis: {c['hypothesis']}.** Seeds compared: {', '.join(c['seeds']) or 'none'}."
    )
    if "candidate_gains" not in c:
        return rep
    rows = []
    for comp, parts in c["candidate_gains"].items():
        for part, t in parts.items():
            rows.append([f"{c['candidate']}: rosa vs {comp}", part, *_cells(t)])
    for part, t in c.get("interaction", {}).items():
        rows.append(
            [f"interaction: {c['candidate']} gain - {c['reference']} gain (vs baseline)", part, *_cells(t)]
        )
    rep.table(["test (one-sided, sign-flip over seeds)", "keyframes", "gain (cm, mean ± sample std)", "p",
               "95 % interval"], rows)  # fmt: skip
    cl = c.get("closed_loop_gain_points", {})
    if cl:
        rep.text(
            "ROSA - baseline closed-loop success per seed (points): "
            + "; ".join(f"{p}: " + " / ".join(f"{v:+.1f}" for v in g.values()) for p, g in cl.items())
            + "."
        )
    return rep


def _cells(t: dict[str, float]) -> list[str]:
    return [f"{t['mean']:+.2f} ± {t['sd']:.2f}", f"{t['p']:.3f}", f"[{t['low']:+.2f}, {t['high']:+.2f}]"]


def write_comparison(studies: dict[str, Path], out: Path) -> Path:
    """Read each study's ``results.json``, compare, and write ``out/results.json`` and ``out/table.md`` (atomic);
    returns ``out``."""
    from rosa.atomic import atomic_write_json
    from rosa.provenance import provenance

    loaded = {}
    for preset, d in studies.items():
        f = d / "results.json"
        if not f.is_file():
            raise FileNotFoundError(
                f"{preset}: no results.json in {d}; run its study (or --finished-only) first"
            )
        loaded[preset] = json.loads(f.read_text())
    c = compare_architectures(loaded)
    c["sources"] = {p: d.name for p, d in studies.items()}
    c["provenance"] = provenance()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "results.json", c)
    comparison_report(c).write(out, stem="table")
    return out
