"""The main job: collect data, train a baseline and ROSA with the same seed and budget, evaluate, report.

``rosa demo`` (and ``make demo``) runs this on the embedded default (the ``xs`` preset, fine-tuned
from the tiny pretrained VLM of ``rosa pretrain``). Every number in the report is measured in the
run that writes it; a second run reuses the finished stages from ``OUT/work``.

``rosa demo --benchmark metaworld`` runs the same job on Meta-World's kept ML10 training tasks
(:mod:`rosa.sim.metaworld`), with the defaults of :func:`~rosa.experiments.demo.config.metaworld_defaults`, and
also evaluates both arms on ML10's held-out tasks (``split="unseen"``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

from rich.console import Console

from rosa.atomic import atomic_write_json
from rosa.experiments.demo.config import DemoConfig, reproduce_command
from rosa.experiments.demo.report import write_report
from rosa.experiments.harness.concurrent import epochs_done, train_and_evaluate, use_concurrent_arms
from rosa.experiments.harness.runner import ArmSpec, DemoSpec, EvalSpec, PretrainSpec, StateSpec, Workspace
from rosa.experiments.harness.study import MIN_SAMPLES_PER_SCENE, samples_per_scene_for
from rosa.progress import Heartbeat
from rosa.provenance import provenance


def _resolve_samples_per_scene(ws: Workspace, cfg: DemoConfig, pre: PretrainSpec) -> DemoConfig:
    """``cfg`` with ``samples_per_scene`` set, from the collected demos' training split, when it was left None."""
    if cfg.samples_per_scene is not None:
        return cfg
    # Here, not at the top: rosa.train.data loads torch, which `rosa --help` must not.
    from rosa.train.data import prepare_data

    tc = ws.train_config(arms(replace(cfg, samples_per_scene=MIN_SAMPLES_PER_SCENE))[0], pre, make=False)
    plan = prepare_data(tc.data, (), tc.ratio, tc.redraw_states, tc.val_fraction, tc.seed)
    n = samples_per_scene_for(len(plan.train_actions), cfg.ratio, cfg.state_scenes, tc.val_fraction)
    return replace(cfg, samples_per_scene=n)


def demo_spec(cfg: DemoConfig) -> DemoSpec:
    """The expert demos both arms train on."""
    return DemoSpec(
        cfg.tasks,
        cfg.demos_per_task,
        seed=cfg.seed,
        image_size=cfg.image_size,
        fold_gripper=cfg.fold_gripper,
        augment_every=cfg.augment_every,
        augment_span=cfg.augment_span,
    )


def arms(cfg: DemoConfig) -> tuple[ArmSpec, ArmSpec]:
    """The baseline and ROSA arms: the same demos, model, start and recipe; ROSA adds the state pool at ratio."""
    if cfg.samples_per_scene is None:
        raise ValueError("arms: resolve DemoConfig.samples_per_scene first (_resolve_samples_per_scene)")
    demos = demo_spec(cfg)
    states = StateSpec(
        "relevant",
        cfg.state_scenes,
        cfg.samples_per_scene,
        tasks=cfg.tasks,
        seed=cfg.seed,
        image_size=cfg.image_size,
        workspace_from=demos if cfg.workspace == "feasible" else None,
    )
    common = dict(
        demos=demos,
        preset=cfg.preset,
        init=cfg.init,
        epochs=cfg.epochs,
        seed=cfg.seed,
        freeze_vision=cfg.freeze_vision,
        bin_sigma=cfg.bin_sigma,
        token_noise=cfg.token_noise,
        vision_dropout=cfg.vision_dropout,
    )
    return ArmSpec("baseline", **common), ArmSpec("rosa", states=states, ratio=cfg.ratio, **common)


def run_demo(cfg: DemoConfig) -> Path:
    console = Console()
    out = Path(cfg.out)
    ws = Workspace(
        out / "work", workers=cfg.workers, progress=cfg.progress, prune_checkpoints=not cfg.keep_checkpoints
    )
    pre = PretrainSpec(
        cfg.preset, cfg.pretrain_scenes, cfg.pretrain_epochs, cfg.seed, cfg.pretrain_tower_steps
    )
    ev = EvalSpec(cfg.tasks, cfg.eval_episodes, cfg.eval_repeats, workers=cfg.workers)
    timings: dict[str, float] = {}

    def stage(name: str, fn, status: Callable[[], str] | None = None):
        console.rule(f"[bold]{name}")
        t0 = time.perf_counter()
        with Heartbeat(name, status) if cfg.progress else contextlib.nullcontext():
            r = fn()
        timings[name] = time.perf_counter() - t0
        console.print(f"[green]done[/] {name} in {timings[name]:.0f} s")
        return r

    demos_dir = stage("collect expert demos", lambda: ws.demos(demo_spec(cfg)))
    command = reproduce_command(cfg)  # as asked: a resolved samples_per_scene is the same again
    cfg = _resolve_samples_per_scene(ws, cfg, pre)
    baseline, rosa = arms(cfg)
    states_dir = stage("collect robot-state data", lambda: ws.states(rosa.states))  # type: ignore[arg-type]
    _check_state_pool(ws, rosa, pre, cfg)
    if cfg.init == "pretrained":
        stage("pretrain the tiny VLM (captions + VQA, no states or actions)", lambda: ws.pretrained(pre))
    runs: dict = {}
    results: dict = {}
    if use_concurrent_arms(cfg.concurrent_arms, cfg.workers):
        console.rule("[bold]train both arms at once, each evaluated once trained")
        runs, results, overlapped = train_and_evaluate(ws, (baseline, rosa), pre, ev, console)
        timings.update(overlapped)
    else:
        for arm in (baseline, rosa):
            runs[arm.name] = stage(
                f"train {arm.name}",
                lambda a=arm: ws.train(a, pre),
                lambda a=arm: _train_status(ws.run_dir(a, pre)),
            )
        for arm in (baseline, rosa):
            results[arm.name] = stage(f"evaluate {arm.name}", lambda a=arm: ws.evaluate(a, ev, pre))
    unseen: dict = {}
    if cfg.held_out_tasks:
        # The same protocol on tasks neither arm saw in training (Meta-World: ML10's held-out test tasks).
        ev_unseen = replace(ev, tasks=cfg.held_out_tasks, split="unseen")
        for arm in (baseline, rosa):
            unseen[arm.name] = stage(
                f"evaluate {arm.name} on held-out tasks", lambda a=arm: ws.evaluate(a, ev_unseen, pre)
            )

    record = {
        "config": asdict(cfg),
        "data": {"demos": str(demos_dir), "states": str(states_dir)},
        "runs": {k: str(v) for k, v in runs.items()},
        "results": results,
        **({"results_unseen": unseen} if unseen else {}),
        "timings_s": timings,
        "provenance": provenance(),
    }
    atomic_write_json(out / "demo.json", record)
    write_report(cfg, out, runs, results, timings, demos_dir, states_dir, command, unseen)
    console.print(f"report: {out / 'report.md'} and {out / 'report.html'}")
    return out / "report.md"


def _train_status(run: Path) -> str:
    """A training run's position read off its files, for the log-file heartbeat."""
    epoch, epochs = epochs_done(run)
    return f"epoch {epoch:.1f}/{epochs}" if epoch is not None and epochs is not None else "starting"


def _check_state_pool(ws: Workspace, arm: ArmSpec, pre: PretrainSpec, cfg: DemoConfig) -> None:
    """Before anything trains: the ROSA arm's state pool must cover its exact ratio (more action samples, e.g. with
    demo augmentation, need more states), else the run would stop after the baseline's training."""
    from rosa.train.data import prepare_data  # here, not at the top: it loads torch

    tc = ws.train_config(arm, pre, make=False)
    try:
        prepare_data(tc.data, tc.states, tc.ratio, tc.redraw_states, tc.val_fraction, tc.seed)
    except ValueError as e:
        raise ValueError(
            f"rosa demo: {e}. The pool is --state-scenes {cfg.state_scenes} x --samples-per-scene "
            f"{cfg.samples_per_scene}; raise one of them"
        ) from e
