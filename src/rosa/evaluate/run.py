"""Run (or resume) a whole evaluation: check the config against the record, run the missing episodes, and write
``eval.json`` and ``eval.md``."""

from __future__ import annotations

from pathlib import Path

from rosa.atomic import atomic_write_json, atomic_write_text
from rosa.evaluate.agents import policy_image_size
from rosa.evaluate.config import EvalConfig
from rosa.evaluate.episode import episode_specs, heldout_variants
from rosa.evaluate.record import append_record, check_resumable, read_record, rewrite_record
from rosa.evaluate.summary import summarize, to_markdown
from rosa.evaluate.workers import run_pending
from rosa.faults import fault_point
from rosa.progress import progress_bar


def evaluate(cfg: EvalConfig, progress: bool = True) -> dict:
    """Run (or resume) the evaluation and write ``eval.json`` and ``eval.md`` under ``cfg.out``."""
    from rosa.sim import list_tasks, metaworld  # the simulator (mujoco): not at `rosa --help`

    known = list_tasks()
    for t in cfg.tasks:
        if t not in known:
            raise ValueError(f"unknown task {t!r}; valid tasks: {sorted(known)}{metaworld.left_out([t])}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / "episodes.jsonl"
    config_path = out / "eval_config.json"
    check_resumable(config_path, cfg)
    atomic_write_json(config_path, cfg)

    image_size = cfg.image_size or policy_image_size(cfg.policy)
    specs = episode_specs(cfg, heldout_variants(cfg))
    done = read_record(record_path)
    if record_path.exists():
        rewrite_record(record_path, done.values())
    pending = [s for s in specs if s.key not in done]

    bar = progress_bar(
        total=len(specs), initial=len(specs) - len(pending), desc="eval episodes", disable=not progress
    )
    for result in run_pending(cfg, pending, image_size, out):
        append_record(record_path, result)
        done[result.key] = result
        fault_point(f"eval-episode:{Path(cfg.policy).name}:{len(done)}")  # a testing hook (rosa.faults)
        n_ok = sum(r.success for r in done.values())
        bar.set_postfix(success=f"{n_ok}/{len(done)}")
        bar.update(1)
    bar.close()

    results = [done[s.key] for s in specs]
    summary = summarize(results, cfg)
    atomic_write_json(out / "eval.json", summary)
    atomic_write_text(out / "eval.md", to_markdown(summary))
    return summary
