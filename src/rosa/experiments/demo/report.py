"""The demo's report: the set-up, success on the training (and held-out) tasks with its noise, offline errors,
failures by reason, learning curves, rollouts, timing and the command that reproduces it."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

from rosa.cycles import LOOP_STEPS, MAX_LOOP_PERIOD
from rosa.experiments.demo.config import DemoConfig, reproduce_command
from rosa.experiments.harness.report import Report, bar_chart, fmt_sr, sample_std
from rosa.plot import FewPointsWarning, plot_run


def write_report(
    cfg: DemoConfig,
    out: Path,
    runs: dict,
    results: dict,
    timings: dict,
    demos_dir: Path,
    states_dir: Path,
    command: str | None = None,
    unseen: dict | None = None,
) -> None:
    """The demo's report in ``out``: the set-up, success (on held-out tasks too when ``unseen`` has their
    evaluations), offline errors and failures, curves, rollouts, timing."""
    b, r = results["baseline"], results["rosa"]
    on = " on Meta-World" if cfg.benchmark == "metaworld" else ""
    rep = Report(f"ROSA demo{on}: baseline vs ROSA, preset {cfg.preset}")
    _setup_section(rep, cfg, runs, demos_dir, states_dir)
    _success_section(rep, cfg, b, r, out)
    if unseen:
        _success_section(rep, cfg, unseen["baseline"], unseen["rosa"], out, held_out=True)
    _offline_and_failures_section(rep, runs, b, r)
    _curves_and_rollouts_section(rep, cfg, runs, b, r, out)
    rep.heading("Timing (seconds, this run; 0 = reused from an earlier run)")
    if any("overlap" in k for k in timings):
        rep.text(
            "The two arms trained at once (half the cores each) and each was evaluated once trained, so the train "
            "and evaluate stages overlap: their wall-clock total is its own row."
        )
    rep.table(["stage", "seconds"], [[k, f"{v:.0f}"] for k, v in timings.items()])
    rep.heading("Reproduce")
    rep.code(command or reproduce_command(cfg))
    rep.write(out)


def _setup_section(rep: Report, cfg: DemoConfig, runs: dict, demos_dir: Path, states_dir: Path) -> None:
    # Here, not at the top: rosa.data.store loads datasets and pyarrow, which `rosa --help` must not.
    from rosa.data.store import read_meta

    tasks = list(cfg.tasks)
    nd = read_meta(demos_dir).get("counts", {})
    ns = read_meta(states_dir).get("counts", {})
    kind = "of Meta-World's kept ML10 training tasks" if cfg.benchmark == "metaworld" else "tasks"
    where = f"{len(tasks)} {kind}"
    rep.text(
        f"Preset `{cfg.preset}` ({cfg.image_size} px), {cfg.demos_per_task} expert demos per task on "
        f"{where}, fine-tuned from {_start(cfg.init)} "
        f"for {cfg.epochs} epochs with seed {cfg.seed}. ROSA adds robot-state samples from {cfg.state_scenes} relevant "
        f"scenes at state:action = {cfg.ratio:g}, drawn "
        + (
            "around the demos' expert keyframes (the feasible action space)"
            if cfg.workspace == "feasible"
            else "in the wide default workspace"
        )
        + f"; both arms tokenize with the same bounds (the demos' range plus a margin). Closed-loop: {cfg.eval_episodes} episodes per task x "
        f"{cfg.eval_repeats} repeat(s) on fixed evaluation seeds (± is the sample std over repeats), at most 25 "
        "keyframe steps. The vision tower is "
        f"{'frozen' if cfg.freeze_vision else 'trained'}; the keyframes are Algorithm 1's"
        + (", with each gripper-only keyframe folded into the move before it." if cfg.fold_gripper else ".")
        + _objective(runs["baseline"])
    )
    rep.text(
        f"Data: {nd.get('num_samples', '?')} action samples ({_by_task(nd)}) and a pool of "
        f"{ns.get('num_samples', '?')} robot-state samples."
    )


def _success_section(
    rep: Report, cfg: DemoConfig, b: dict, r: dict, out: Path, held_out: bool = False
) -> None:
    """The success table, verdict and chart of one evaluation: the training tasks, or ``held_out`` ones."""
    tasks = list(cfg.held_out_tasks if held_out else cfg.tasks)
    if held_out:
        rep.heading("Success rate on held-out tasks (%)")
        rep.text(
            "The same protocol on tasks no arm trained on (Meta-World's ML10 test tasks, split `unseen`): the "
            "paper's claim is that robot-state data helps most here."
        )
    else:
        rep.heading("Success rate (%)")
    headers = ["method", *tasks, "average"]
    rows = []
    for name, res in (("baseline", b), ("ROSA", r)):
        rows.append(
            [name]
            + [fmt_sr(res["tasks"][t]["success_rate_mean"], repeat_std(res, t)) for t in tasks]
            + [fmt_sr(res["average"]["success_rate_mean"], repeat_std(res))]
        )
    rep.table(headers, rows)
    delta = r["average"]["success_rate_mean"] - b["average"]["success_rate_mean"]
    verdict = (
        f"ROSA {'beats' if delta > 0 else 'does not beat'} the baseline in this run "
        f"({delta:+.1f} points on average)."
    )
    verdict += noise_note(
        b["average"]["success_rate_mean"],
        r["average"]["success_rate_mean"],
        cfg.eval_episodes * cfg.eval_repeats * len(tasks),
    )
    rep.text(verdict + " Both arms share data, seed and epochs; ROSA's extra samples are robot states only.")
    chart = bar_chart(
        [*tasks, "average"],
        {
            "baseline": (
                [b["tasks"][t]["success_rate_mean"] for t in tasks] + [b["average"]["success_rate_mean"]],
                [repeat_std(b, t) for t in tasks] + [repeat_std(b)],
            ),
            "ROSA": (
                [r["tasks"][t]["success_rate_mean"] for t in tasks] + [r["average"]["success_rate_mean"]],
                [repeat_std(r, t) for t in tasks] + [repeat_std(r)],
            ),
        },
        out / ("success_unseen.png" if held_out else "success.png"),
        title="closed-loop success" + (", held-out tasks" if held_out else ""),
    )
    rep.image(chart, "Success rate per task, baseline vs ROSA" + (", held-out tasks" if held_out else ""))


def _offline_and_failures_section(rep: Report, runs: dict, b: dict, r: dict) -> None:
    from rosa.sim.robot import INVALID_REASONS  # here, not at the top: rosa.sim.robot loads mujoco

    rep.text(
        "Offline, on the held-out validation keyframes of each run (free-running constrained decoding): a policy "
        "that cannot localise objects sits near the predict-the-mean error, and then 0 % says nothing about ROSA."
    )
    rep.table(
        ["method", "action pos err (cm)", "action gripper acc", "state pos err (cm)"],
        [[name, *_val_row(runs[key])] for name, key in (("baseline", "baseline"), ("ROSA", "rosa"))],
    )
    # One column per label in a fixed order: the three of an episode that ran out its steps (rosa.evaluate's
    # cycle_label) always, then the env's refusals of a move and any other label where an episode ended so; all
    # seven known labels at once would not fit the page.
    found = {k for res in (b, r) for k in res["failure_reasons"]}
    labels = ["stalled", "looping", "max_steps", *(k for k in INVALID_REASONS if k in found)]
    labels += sorted(found - set(labels))
    rep.text(
        f"Failed episodes by reason: one that ran out its steps is `stalled` (the same action for the last "
        f"{LOOP_STEPS}), `looping` (2 to {MAX_LOOP_PERIOD} actions in turn) or `max_steps` (still moving); the "
        "others are moves the env refused, which end the episode."
    )
    rep.table(
        ["method", *labels, "failed"],
        [
            [name, *(res["failure_reasons"].get(k, 0) for k in labels), sum(res["failure_reasons"].values())]
            for name, res in (("baseline", b), ("ROSA", r))
        ],
    )


def _curves_and_rollouts_section(
    rep: Report, cfg: DemoConfig, runs: dict, b: dict, r: dict, out: Path
) -> None:
    tasks = list(cfg.tasks)
    rep.heading("Learning curves")
    for name, run in runs.items():
        with warnings.catch_warnings(record=True) as few:  # a tiny run: said in the caption, not as a warning
            warnings.simplefilter("always", FewPointsWarning)
            png = plot_run(run, out / f"curves_{name}.png", title=name)
        short = " (a very short run: some curves have too few points to draw)" if few else ""
        rep.image(png, f"training and validation curves: {name}{short}")
    rep.heading("Rollouts")
    gifs = []
    for name, res in (("baseline", b), ("rosa", r)):
        for t in tasks:
            vids = res["tasks"][t]["videos"]
            if vids:
                dst = out / "rollouts" / f"{name}_{t}.gif"
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(vids[0], dst)
                gifs.append((dst, f"{name}: first evaluation episode of {t}"))
    # One row per arm and one column per task while every cell is there and they stay wide enough to watch.
    rep.gallery(gifs, columns=len(tasks) if len(gifs) == 2 * len(tasks) and len(tasks) <= 4 else None)


def repeat_std(res: dict, task: str | None = None) -> float | None:
    """Sample std (ddof=1) over an evaluation's repeats of one task's success rate, or of the average over tasks;
    None for one repeat. eval.json's ``success_rate_std`` is the population std, so it is recomputed here."""
    per_task = res["tasks"]
    tasks = [task] if task else list(per_task)
    if not all(
        "per_repeat" in per_task[t] for t in tasks
    ):  # an eval.json without per-repeat rates: as recorded
        return (per_task[task] if task else res["average"])["success_rate_std"]
    rates = [sum(col) / len(col) for col in zip(*(per_task[t]["per_repeat"] for t in tasks), strict=True)]
    return sample_std(rates)


def _objective(run: Path) -> str:
    """The training objective the run resolved (its train_config.json), as a sentence for the report."""
    f = Path(run) / "train_config.json"
    resolved = json.loads(f.read_text()).get("resolved", {}) if f.is_file() else {}
    sigma, noise = resolved.get("bin_sigma"), resolved.get("token_noise") or 0.0
    if sigma is None:
        return ""
    if not sigma:
        text = " The action tokens are learnt with one-hot cross-entropy (the paper's objective)."
    else:
        text = (
            f" The pose tokens are learnt with soft bin targets (a Gaussian of {sigma:g} bins, rosa.train.loss); "
            "the gripper token with one-hot cross-entropy."
        )
    if noise:
        text += f" The pose tokens the LM reads in training carry Gaussian noise of {noise:g} bins."
    dropout = resolved.get("vision_dropout") or 0.0
    if dropout:
        text += f" In training, dropout of {dropout:g} acts on the projected image tokens."
    return text


def _val_row(run: Path) -> list[str]:
    """The last validation record of a run: action position error, gripper accuracy, state position error."""
    rows = [json.loads(x) for x in (Path(run) / "metrics.jsonl").read_text().splitlines() if x.strip()]
    val = next((x for x in reversed(rows) if x.get("event") == "val"), {})

    def cm(key: str) -> str:
        return f"{100 * val[key]:.1f}" if key in val else "-"

    grip = f"{val['action/gripper_acc']:.2f}" if "action/gripper_acc" in val else "-"
    return [cm("action/pos_err_m"), grip, cm("state/pos_err_m")]


def _by_task(counts: dict) -> str:
    return ", ".join(f"{t}: {n}" for t, n in sorted(counts.get("by_task", {}).items()))


def noise_note(sr_a: float, sr_b: float, episodes: int) -> str:
    """A sentence when two success rates (%) over ``episodes`` each differ by less than two standard errors of
    their difference (one seed, a few dozen episodes: a winner must not be declared on noise), else ``""``."""
    p = (sr_a + sr_b) / 200
    se = 100 * (2 * p * (1 - p) / episodes) ** 0.5 if episodes > 0 else 0.0
    if se == 0 or abs(sr_b - sr_a) >= 2 * se:
        return ""
    return (
        f" That is within sampling noise: the standard error of the difference over {episodes} episodes per arm"
        f" is {se:.1f} points."
    )


def _start(init: str) -> str:
    """What the arms were fine-tuned from, in words (``init``: "pretrained", "random" or a checkpoint)."""
    return {"pretrained": "the tiny pretrained VLM", "random": "random init"}.get(
        init, f"the checkpoint `{init}`"
    )
