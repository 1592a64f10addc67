"""``rosa demo``: baseline vs ROSA with the same seed and budget, collected, trained, evaluated and reported.

* ``config``: :class:`DemoConfig`, each benchmark's defaults and the command line that gives a config;
* ``report``: the report's sections, from the runs and evaluations;
* ``run``: the stages, from the demos to the report (:func:`run_demo`).

``config`` is the bottom: ``report`` and ``run`` import it, it imports neither.
"""

from __future__ import annotations

from rosa.experiments.demo.config import (
    BENCHMARKS,
    DEFAULT_TASKS,
    DemoConfig,
    benchmark_defaults,
    demo_config,
    metaworld_defaults,
    reproduce_command,
)
from rosa.experiments.demo.report import noise_note, repeat_std, write_report
from rosa.experiments.demo.run import arms, demo_spec, run_demo

__all__ = [
    "BENCHMARKS",
    "DEFAULT_TASKS",
    "DemoConfig",
    "arms",
    "benchmark_defaults",
    "demo_config",
    "demo_spec",
    "metaworld_defaults",
    "noise_note",
    "repeat_std",
    "reproduce_command",
    "run_demo",
    "write_report",
]
