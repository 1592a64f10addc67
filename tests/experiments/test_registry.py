"""Every paper experiment at --scale tiny runs end to end and writes its outputs (structure, not numbers)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.experiments.harness.study import PAPER, get_scale
from rosa.experiments.registry import EXPERIMENTS

# What `rosa experiment all` runs: the paper's tables.
TABLES = tuple(e.name for e in EXPERIMENTS if e.in_all)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    r = CliRunner().invoke(
        app,
        ["experiment", "all", "--scale", "tiny", "--results", str(root), "--workers", "1", "--no-progress"],
    )
    assert r.exit_code == 0, r.output
    (root / "cli-output.txt").write_text(r.output)
    return root


# The module's fixture runs every experiment at the tiny scale; on a loaded 2-core machine that outlasts the
# suite's default hang guard.
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_each_arm_is_announced_with_its_run_and_cache_status(results):
    out = (results / "cli-output.txt").read_text()
    assert "data-scale arm 1: baseline, 2 demos/task, ratio 0, seed 0 -> baseline-" in out
    # The scene study's default-count arm is the ratio study's own 1:4 run: announced as reused, not retrained.
    assert "ratio arm 3: rosa, 3 demos/task, ratio 0.25, seed 0 -> rosa-" in out
    lines = [x for x in out.splitlines() if "scenes arm 3: rosa, 3 demos/task" in x]
    assert lines and lines[0].endswith("(cached)")
    assert "(training)" in out


@pytest.mark.parametrize("name", TABLES)
def test_experiment_writes_results_table_and_paper_columns(results, name):
    out = results / f"{name}-tiny"
    data = json.loads((out / "results.json").read_text())
    assert data["experiment"] == name and data["scale"]["name"] == "tiny"
    assert data["paper"] == json.loads(json.dumps(PAPER[name]))
    md = (out / "table.md").read_text()
    assert md.startswith("# ") and "paper" in md.lower() and md.count("|") > 10
    assert (out / "table.html").stat().st_size > 0
    if name != "probe":  # closed-loop tables say at which commit and on which CPU their evaluations ran
        assert sum(x["evaluations"] for x in data["sources"]) >= 1
        assert f"at commit {data['sources'][0]['git_commit']} on {data['sources'][0]['cpu']}" in md
    # Every experiment draws a plot, and its table shows it.
    pngs = re.findall(r"!\[[^]]*\]\(([^)]+\.png)\)", md)
    assert pngs and all((out / p).stat().st_size > 0 for p in pngs)


def test_data_scale_reports_every_rung_with_prior_and_plot(results):
    data = json.loads((results / "data-scale-tiny" / "results.json").read_text())
    ladder = get_scale("tiny").ladder
    assert [r["demos_per_task"] for r in data["rungs"]] == list(ladder)
    for rung in data["rungs"]:
        assert {"baseline", "rosa", "rosa_compute_matched", "imagebc", "per_task_keyframe_prior"} <= set(rung)
        assert rung["per_task_keyframe_prior"]["mean_m"] > 0
        assert len(rung["rosa"]["per_seed"]) == len(get_scale("tiny").seeds)
        # Episode counts pooled over seeds, consistent with the per-seed rates (they feed the p column).
        sc = get_scale("tiny")
        base = rung["baseline"]
        assert base["episodes"] == len(sc.seeds) * len(sc.tasks) * sc.eval_episodes * sc.eval_repeats
        assert base["successes"] == pytest.approx(
            sum(base["per_seed"]) / 100 * base["episodes"] / len(sc.seeds)
        )
    assert (results / "data-scale-tiny" / "sr_vs_demos.png").stat().st_size > 0
    assert data["complete"] is True
    # Random-init rows only at the scale's chosen rungs; other rungs show "-" in the table.
    with_rand = [
        r["demos_per_task"] for r in data["rungs"] if "baseline_random_init" in r and "rosa_random_init" in r
    ]
    assert with_rand == list(get_scale("tiny").random_init_rungs) != list(ladder)
    md = (results / "data-scale-tiny" / "table.md").read_text()
    assert "| - |" in md
    r0 = data["rungs"][0]
    assert "p ROSA > baseline" in md and "Fisher exact test" in md
    assert f"({r0['rosa']['successes']}/{r0['rosa']['episodes']} vs {r0['baseline']['successes']}/" in md


def test_a_partial_data_scale_table_says_so(results, tmp_path):
    from rosa.experiments.data_scale import _write_data_scale
    from rosa.experiments.harness.study import Experiment

    rungs = json.loads((results / "data-scale-tiny" / "results.json").read_text())["rungs"]
    out = _write_data_scale(Experiment("data-scale", get_scale("tiny"), tmp_path, progress=False), rungs[:1])
    assert json.loads((out / "results.json").read_text())["complete"] is False
    assert "**Partial**: rungs [2] of [2, 4]" in (out / "table.md").read_text()


def test_data_scale_rungs_extend_an_earlier_study_and_drop_stale_rungs(results):
    # Run keys hash the workspace's paths, so this reuses the fixture's results root (every arm is cached)
    # and puts its outputs back afterwards.
    out = results / "data-scale-tiny"
    saved = {f: f.read_bytes() for f in out.iterdir() if f.is_file()}
    first = json.loads(saved[out / "results.json"])
    args = [
        "experiment",
        "data-scale",
        "--scale",
        "tiny",
        "--results",
        str(results),
        "--workers",
        "1",
        "--no-progress",
    ]
    try:
        # As a results.json from before rungs carried their sources: they are recovered from the run records.
        older = json.loads(saved[out / "results.json"])
        for rung in older["rungs"]:
            del rung["sources"]
        (out / "results.json").write_text(json.dumps(older))
        r = CliRunner().invoke(app, [*args, "--rungs", "4"])
        assert r.exit_code == 0, r.output
        data = json.loads((out / "results.json").read_text())
        assert [x["demos_per_task"] for x in data["rungs"]] == [2, 4] and data["complete"] is True
        assert data["rungs"][0]["rosa"] == first["rungs"][0]["rosa"]  # kept as measured, not retrained
        assert "(training)" not in r.output and "(cached)" in r.output  # rung 4's arms were cached
        md = (out / "table.md").read_text()
        assert "Rungs [2] come from an earlier invocation" in md
        # Each rung says where it was evaluated, and the footer counts the kept rung's evaluations too.
        assert data["rungs"][0]["sources"] == first["rungs"][0]["sources"]
        per_rung = [sum(x["evaluations"] for x in rung["sources"]) for rung in data["rungs"]]
        assert min(per_rung) >= 2 * len(get_scale("tiny").seeds)  # at least the baseline's and ROSA's
        assert sum(x["evaluations"] for x in data["sources"]) == sum(per_rung)
        src = data["rungs"][0]["sources"][0]
        assert f"2 demos/task: {src['evaluations']} at commit {src['git_commit']} on {src['cpu']}" in md

        # A rung whose runs are not this config's (here: renamed) is dropped, and the table says it is partial.
        stale = data["rungs"][0]["baseline"]
        stale["runs"] = [p.replace("baseline-", "baseline-old") for p in stale["runs"]]
        (out / "results.json").write_text(json.dumps(data))
        r = CliRunner().invoke(app, [*args, "--rungs", "4"])
        assert r.exit_code == 0, r.output
        assert "dropping rung 2" in r.output
        again = json.loads((out / "results.json").read_text())
        assert [x["demos_per_task"] for x in again["rungs"]] == [4] and again["complete"] is False
        assert "--rungs 2" in (out / "table.md").read_text()

        bad = CliRunner().invoke(app, [*args, "--rungs", "4,x"])
        assert bad.exit_code != 0 and "--rungs must be comma-separated integers" in bad.output
    finally:
        for f, b in saved.items():
            f.write_bytes(b)


def test_a_study_continues_from_its_run_records_without_the_workspace(results, tmp_path, monkeypatch):
    import shutil

    import rosa.evaluate
    import rosa.experiments.harness.offline
    import rosa.train
    import rosa.train.pretrain

    records = json.loads((results / "run-records-tiny.json").read_text())["runs"]
    runs = sorted(p.name for p in (results / "work-tiny" / "runs").iterdir())
    assert runs and set(runs) <= set(records)
    assert all(any(k.startswith(("eval-", "probe-")) for k in records[r]) for r in runs)

    # A fresh machine: the committed records, no workspace. Nothing may be trained or evaluated again.
    fresh = tmp_path / "results"
    fresh.mkdir()
    shutil.copy(results / "run-records-tiny.json", fresh)

    def refuse(*args, **kwargs):
        raise AssertionError("recomputed a recorded outcome")

    for mod, fn in (
        (rosa.train, "train"),
        (rosa.evaluate, "evaluate"),
        (rosa.experiments.harness.offline, "keyframe_error"),
        (rosa.train.pretrain, "pretrain"),
    ):
        monkeypatch.setattr(mod, fn, refuse)
    r = CliRunner().invoke(
        app,
        [
            "experiment",
            "data-scale",
            "--scale",
            "tiny",
            "--results",
            str(fresh),
            "--workers",
            "1",
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "(recorded)" in r.output and "(training)" not in r.output and "(cached)" not in r.output
    assert not (fresh / "work-tiny" / "runs").exists()

    def measured(rung):
        arms = {
            k: {f: v for f, v in a.items() if f != "runs"} | {"runs": [Path(x).name for x in a["runs"]]}
            for k, a in rung.items()
            if isinstance(a, dict) and "runs" in a
        }
        return arms, rung["offline_error"], rung["per_task_keyframe_prior"]

    then = json.loads((results / "data-scale-tiny" / "results.json").read_text())["rungs"]
    now = json.loads((fresh / "data-scale-tiny" / "results.json").read_text())["rungs"]
    assert [measured(x) for x in now] == [measured(x) for x in then]


def test_every_arm_on_the_same_demos_tokenizes_with_the_same_bounds(results):
    # One set of bounds per comparison: every run of every experiment on one demos dataset (baseline, ROSA at any
    # ratio or scene kind, compute-matched, random init) has the same bins.
    by_demos: dict[str, set] = {}
    for data in (results / "work-tiny" / "runs").glob("*/data.json"):
        rec = json.loads(data.read_text())
        b = rec["bounds"]
        by_demos.setdefault(rec["data"][0]["dir"], set()).add((tuple(b["low"]), tuple(b["high"])))
    assert len(by_demos) >= 2  # the ladder's rungs at least
    assert all(len(v) == 1 for v in by_demos.values()), by_demos
    cfgs = [
        json.loads(p.read_text())["config"]
        for p in (results / "work-tiny" / "runs").glob("*/train_config.json")
    ]
    vla = [c for c in cfgs if c["model"] == "rosa"]
    assert vla and not any(c["extra"].get("freeze_vision") for c in vla)  # the tower is trained in every arm


def test_experiment_runs_keep_only_their_final_checkpoint(results):
    runs = sorted((results / "work-tiny" / "runs").iterdir())
    assert runs and all((r / "final").is_dir() for r in runs)
    assert not list((results / "work-tiny" / "runs").glob("*/checkpoint-epoch-*"))


def test_compute_matched_rosa_takes_the_baselines_steps(results):
    runs = results / "work-tiny" / "runs"

    def steps(run):
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
        return max(r.get("step", 0) for r in rows)

    def config(run):
        return json.loads((run / "train_config.json").read_text())["config"]

    baselines = {
        (tuple(config(r)["data"]), config(r)["seed"]): r
        for r in runs.glob("baseline-*")
        if config(r)["init"] is not None
    }
    matched = sorted(runs.glob("rosa-matched-*"))
    assert len(matched) == len(get_scale("tiny").ladder)
    for m in matched:
        cfg = config(m)
        base = baselines[(tuple(cfg["data"]), cfg["seed"])]
        assert cfg["states"] and cfg["max_steps"] == steps(base) == steps(m)


def test_probe_compares_every_model_with_both_feature_sets_and_per_component_errors(results):
    data = json.loads((results / "probe-tiny" / "results.json").read_text())
    assert set(data["probe"]) == {
        "global-mean prior",
        "untrained",
        "VLM (pretrained)",
        "baseline",
        "ROSA",
        "ROSA, shuffled labels",
    }
    for name, r in data["probe"].items():
        assert 0.0 <= r["acc"][0] <= 1.0 and r["mse"][0] >= 0.0
        assert 0.0 <= r["yaw_err_deg"][0] <= 90.0 and 0.0 <= r["gripper_acc"][0] <= 1.0
        if name != "global-mean prior":
            assert set(r["by_features"]) == {"answer", "image"}
            assert set(r["kept"]) <= {"answer", "image"}
    # The feature set kept is the one with the lower cross-validated error on the training scenes.
    for outs in data["per_seed"].values():
        for o in outs:
            cv = {f: o["features"][f]["cv_error"] for f in ("answer", "image")}
            assert (
                o["kept"] == min(cv, key=cv.get) and o["pos_err_m"] == o["features"][o["kept"]]["pos_err_m"]
            )
    md = (results / "probe-tiny" / "table.md").read_text()
    assert "yaw err" in md and "gripper acc" in md and "Both feature sets" in md


def test_unseen_reports_every_held_out_variant_beside_the_seen_ones(results):
    from rosa.sim import list_variants

    data = json.loads((results / "unseen-tiny" / "results.json").read_text())
    sc = get_scale("tiny")
    assert data["variants"] == {t: list_variants()[t] for t in sc.tasks if t in list_variants()}
    assert set(data["arms"]) == {"baseline", "rosa", "rosa-irrelevant"} and data["complete"] is True
    for arm in data["arms"].values():
        summ = arm["summary"]
        for t, vs in data["variants"].items():
            for v in vs:
                assert summ[f"{t}/{v}"]["episodes"] == sc.unseen_episodes_per_variant * len(sc.seeds)
        n_variants = sum(len(v) for v in data["variants"].values())
        assert summ["unseen"]["episodes"] == n_variants * sc.unseen_episodes_per_variant * len(sc.seeds)
        assert summ["seen"]["episodes"] == sc.eval_episodes * len(sc.seeds) * len(data["variants"])
    # The arms are the other tables' runs: ROSA is the ratio table's 1:4 run, the irrelevant arm the scene table's.
    scenes = json.loads((results / "scenes-tiny" / "results.json").read_text())["configs"]
    irr = [Path(r).name for r in scenes[f"irrelevant-{sc.state_scenes}"]["runs"]]
    assert [s["run"] for s in data["arms"]["rosa-irrelevant"]["seeds"].values()] == irr
    ratio = json.loads((results / "ratio-tiny" / "results.json").read_text())["ratios"]
    assert [s["run"] for s in data["arms"]["rosa"]["seeds"].values()] == [
        Path(r).name for r in ratio["0.25"]["runs"]
    ]
    md = (results / "unseen-tiny" / "table.md").read_text()
    assert "pick_place/unseen_both" in md and "p unseen gain > seen gain" in md and "Cube in Box" in md


def test_probe_ridge_is_cross_validated_and_the_prior_is_the_mean():
    import numpy as np

    from rosa.experiments.probe import RIDGE_GRID, fit_probe, prior_metrics

    rng = np.random.default_rng(0)
    # 200 samples, 256 features of which 3 carry the position: an unregularised fit would chase the noise.
    y = np.zeros((260, 7))
    y[:, :3] = rng.uniform(-0.2, 0.2, (260, 3))
    x = rng.normal(size=(260, 256))
    x[:, :3] = y[:, :3] * 10 + 0.05 * rng.normal(size=(260, 3))
    groups = np.repeat(np.arange(20), 10)
    out = fit_probe(x[:200], y[:200], x[200:], y[200:], groups=groups)
    prior = prior_metrics(y[:200], y[200:])
    assert out["ridge"] in RIDGE_GRID
    assert out["pos_err_m"] < 0.5 * prior["pos_err_m"]
    expected = np.linalg.norm(y[200:, :3] - y[:200, :3].mean(0), axis=1).mean()
    assert prior["pos_err_m"] == pytest.approx(expected)
    # Pure noise features: the chosen ridge keeps the probe near the prior instead of far above it.
    noise = fit_probe(x[:200, 3:], y[:200], x[200:, 3:], y[200:], groups=groups)
    assert noise["pos_err_m"] < 1.2 * prior["pos_err_m"]


def test_scenes_writes_a_partial_table_after_each_configuration(tmp_path, monkeypatch):
    from rosa.experiments import scenes
    from rosa.experiments.harness.study import Experiment

    exp = Experiment("scenes", get_scale("tiny"), tmp_path, progress=False)
    seen: list[str] = []

    def fake_over_seeds(make_arm, ev=None):
        # Read the table written after the previous configuration before "training" this one.
        md = exp.out / "table.md"
        seen.append(md.read_text() if md.exists() else "")
        if len(seen) == 4:
            raise KeyboardInterrupt  # killed during the third configuration (the first call is the baseline)
        n = len(seen)
        return {"sr_mean": 10.0 * n, "sr_std": None, "per_seed": [10.0 * n], "per_task": {}, "runs": []} | {
            "successes": n,
            "episodes": 10,
        }

    monkeypatch.setattr(exp, "over_seeds", fake_over_seeds)
    monkeypatch.setattr(exp, "states", lambda *a, **k: None)
    monkeypatch.setattr(exp.ws, "states", lambda spec: None)
    monkeypatch.setattr(exp, "samples_per_scene", lambda: 7)
    with pytest.raises(KeyboardInterrupt):
        scenes.scenes(exp)
    assert seen[:2] == ["", ""] and "**Partial**: 1 of 3 configurations" in seen[2]
    # One seed: the spread is undefined and the table says so, never a silent 0.0.
    assert "| none (baseline) | 0 | 10.0 (n=1) |" in seen[2] and "7 state samples per scene" in seen[2]
    assert "(2/10 vs 1/10)" in seen[2]  # the configuration's p against the baseline, from pooled counts
    data = json.loads((exp.out / "results.json").read_text())
    assert data["complete"] is False and list(data["configs"]) == ["relevant-2", "relevant-4"]
    assert data["baseline"]["sr_mean"] == 10.0 and data["samples_per_scene"] == 7


def test_redraw_rewrites_tables_and_plots_from_results_alone(results, tmp_path, monkeypatch):
    import rosa.evaluate
    import rosa.experiments.harness.offline
    import rosa.train
    import rosa.train.pretrain

    def refuse(*args, **kwargs):
        raise AssertionError("redraw trained or evaluated something")

    for mod, fn in (
        (rosa.train, "train"),
        (rosa.evaluate, "evaluate"),
        (rosa.experiments.harness.offline, "keyframe_error"),
        (rosa.train.pretrain, "pretrain"),
    ):
        monkeypatch.setattr(mod, fn, refuse)
    for name in TABLES:  # only results.json travels: no workspace, no tables, no plots
        (tmp_path / f"{name}-tiny").mkdir()
        shutil.copy(results / f"{name}-tiny" / "results.json", tmp_path / f"{name}-tiny")
    for name in TABLES:
        r = CliRunner().invoke(
            app, ["experiment", name, "--scale", "tiny", "--results", str(tmp_path), "--redraw"]
        )
        assert r.exit_code == 0, r.output
        new, old = tmp_path / f"{name}-tiny", results / f"{name}-tiny"
        assert (new / "table.md").read_text() == (old / "table.md").read_text()
        assert (new / "results.json").read_bytes() == (old / "results.json").read_bytes()  # left as measured
        assert sorted(p.name for p in new.glob("*.png")) == sorted(p.name for p in old.glob("*.png"))

    missing = CliRunner().invoke(
        app, ["experiment", "ratio", "--scale", "tiny", "--results", str(tmp_path / "none"), "--redraw"]
    )
    assert missing.exit_code == 2 and "ratio-tiny/results.json does not exist" in missing.output
    shutil.copy(tmp_path / "probe-tiny" / "results.json", tmp_path / "ratio-tiny" / "results.json")
    wrong = CliRunner().invoke(
        app, ["experiment", "ratio", "--scale", "tiny", "--results", str(tmp_path), "--redraw"]
    )
    assert wrong.exit_code == 2 and "is not a results.json of the 'ratio' experiment" in wrong.output
    (tmp_path / "ratio-tiny" / "results.json").write_text(json.dumps({"experiment": "ratio", "scale": {}}))
    short = CliRunner().invoke(
        app, ["experiment", "ratio", "--scale", "tiny", "--results", str(tmp_path), "--redraw"]
    )
    assert short.exit_code == 2 and "lacks what the ratio table needs" in short.output


def test_p_values_of_older_records_come_from_whole_per_seed_counts():
    from rosa.experiments.harness.study import p_cell as _p
    from rosa.experiments.harness.study import pooled_counts as _pooled

    old = {"per_seed": [4.0, 4 / 3, 8 / 3]}  # of 75 episodes each: 3, 1 and 2 successes
    assert _pooled(old, 75) == (6, 225)
    assert _pooled({"successes": 5, "episodes": 9, "per_seed": [1.0]}, 75) == (5, 9)  # recorded counts win
    assert _pooled({"per_seed": [1.0]}, 75) is None  # 0.75 of an episode: another protocol, nothing inferred
    assert _pooled(old, None) is None
    assert _p(old, {"per_seed": [0.0, 0.0, 0.0]}, 75).startswith("0.0")
    assert "(6/225 vs 0/225); paired " in _p(old, {"per_seed": [0.0, 0.0, 0.0]}, 75)
    assert _p(old, {"per_seed": [0.0]}) == "-"


def test_the_p_column_pairs_seeds_when_both_arms_have_the_same_seeds():
    from rosa.experiments.harness.stats import paired_t_greater
    from rosa.experiments.harness.study import p_cell

    a = {"successes": 9, "episodes": 30, "per_seed": [30.0, 40.0, 20.0]}
    b = {"successes": 6, "episodes": 30, "per_seed": [20.0, 30.0, 10.0]}
    assert p_cell(a, b).endswith(f"; paired {paired_t_greater(a['per_seed'], b['per_seed']):.3f}")
    # One seed each, or seeds that do not pair up: the pooled test only.
    assert "paired" not in p_cell({**a, "per_seed": [30.0]}, {**b, "per_seed": [20.0]})
    assert "paired" not in p_cell(a, {**b, "per_seed": [20.0, 30.0]})


def test_mechanism_runs_every_arm_with_one_set_of_bounds(results):
    # Shares the tiny workspace (pretrained VLM, demos) with the other experiments, so only its arms train here.
    r = CliRunner().invoke(
        app,
        [
            "experiment",
            "mechanism",
            "--scale",
            "tiny",
            "--results",
            str(results),
            "--workers",
            "1",
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    out = results / "mechanism-tiny"
    res = json.loads((out / "results.json").read_text())
    assert res["identical_bounds"] is True
    for name in ("baseline", "rosa", "rosa-1to1", "rosa-shuffled", "rosa-matched"):
        seeds = res["arms"][name]["seeds"]
        assert set(seeds) == {"0", "1"}
        for rec in seeds.values():
            assert rec["offline"]["n"] > 0 and rec["state"]["n"] > 0 and rec["offline"]["per_keyframe_m"]
    # Compute-matched: the baseline's steps; closed loop for the configured arms only.
    for s in ("0", "1"):
        assert (
            res["arms"]["rosa-matched"]["seeds"][s]["steps"] == res["arms"]["baseline"]["seeds"][s]["steps"]
        )
    assert (
        "closed_loop" in res["arms"]["rosa"]["seeds"]["0"]
        and "closed_loop" not in res["arms"]["rosa-1to1"]["seeds"]["0"]
    )
    md = (out / "table.md").read_text()
    for needle in (
        "rosa vs baseline",
        "rosa vs rosa-shuffled",
        "| 18.6 |",
        "per keyframe index",
        "errors.png",
    ):
        assert needle in md
    assert (out / "errors.png").stat().st_size > 0


def test_data_scale_table_shows_dash_where_a_rung_has_no_compute_matched_row(tmp_path):
    from rosa.experiments.data_scale import data_scale_report
    from rosa.experiments.harness.study import Experiment

    assert get_scale("default").matched_rungs == (get_scale("default").base_demos,)
    exp = Experiment("data-scale", get_scale("tiny"), results_root=tmp_path, progress=False)
    exp.out.mkdir(parents=True)
    arm = {"sr_mean": 10.0, "sr_std": 1.0, "per_seed": [10.0], "successes": 1, "episodes": 10}
    err = {"mean_m": 0.1}
    rungs = [
        {
            "demos_per_task": n,
            "baseline": arm,
            "rosa": arm,
            "per_task_keyframe_prior": err,
            "offline_error": {},
        }
        | ({"rosa_compute_matched": arm | {"sr_mean": 42.0}} if n == 4 else {})
        for n in get_scale("tiny").ladder
    ]
    md = data_scale_report(exp, {"rungs": rungs}).to_markdown(exp.out)
    row2, row4 = (line for line in md.splitlines() if line.startswith(("| 2 |", "| 4 |")))
    assert row2.split("|")[5].strip() == "-" and row4.split("|")[5].strip() == "42.0 ± 1.0"


def test_unseen_counts_come_from_the_failures_not_from_the_rate():
    from rosa.experiments.unseen import _count

    task = {"episodes": 6, "success_rate_mean": 50.0, "per_repeat": [33.3, 66.7]}
    assert _count(task | {"failure_reasons": {"max_steps": 2, "stalled": 1}}) == {
        "episodes": 6,
        "successes": 3,
    }
    assert _count(task | {"failure_reasons": {}}) == {"episodes": 6, "successes": 6}


def test_the_table_names_each_experiment_once_with_a_frozen_config_and_help():
    import dataclasses

    from rosa.experiments.registry import get_experiment

    names = [e.name for e in EXPERIMENTS]
    assert len(names) == len(set(names)) and {"mechanism", "confirmatory"} <= set(names)
    for e in EXPERIMENTS:
        assert dataclasses.is_dataclass(e.config) and e.config.__dataclass_params__.frozen, e.name
        assert e.help.strip() and get_experiment(e.name) is e
    with pytest.raises(ValueError, match="unknown experiment 'nope'; valid: "):
        get_experiment("nope")


def test_the_docs_list_the_tables_experiments():
    from rosa.experiments.registry import commands_table

    page = (Path(__file__).resolve().parents[2] / "docs" / "experiments.md").read_text()
    assert commands_table() in page, (
        "paste rosa.experiments.registry.commands_table() into docs/experiments.md"
    )


def test_the_committed_mechanism_table_is_redrawn_from_its_results_alone(tmp_path):
    from rosa.experiments.registry import redraw

    committed = Path(__file__).resolve().parents[2] / "results" / "mechanism"
    (tmp_path / "mechanism").mkdir()
    shutil.copy(committed / "results.json", tmp_path / "mechanism")
    out = redraw("mechanism", tmp_path)
    assert (out / "table.md").read_text() == (committed / "table.md").read_text()
    assert (out / "results.json").read_bytes() == (committed / "results.json").read_bytes()
    with pytest.raises(ValueError, match="'confirmatory' cannot be redrawn"):
        redraw("confirmatory", tmp_path)
