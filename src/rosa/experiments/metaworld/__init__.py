"""``rosa experiment metaworld``: ROSA's gain on Meta-World's held-out tasks against its gain on the training tasks.

``config`` holds the design (tasks, arms, scales), ``analysis`` the protocol's tests, rule, power and report, and
``run`` trains and evaluates every arm and seed."""

from rosa.experiments.metaworld.config import SCALES, MetaWorldStudyConfig, arms
from rosa.experiments.metaworld.run import run_metaworld_study

__all__ = ["SCALES", "MetaWorldStudyConfig", "arms", "run_metaworld_study"]
