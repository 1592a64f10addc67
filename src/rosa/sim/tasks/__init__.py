"""Benchmark tasks: one module per task, discovered by file name.

Every module in this package except ``base`` is a task whose file name is its name; importing
:func:`load_all` imports them all, and each registers itself with ``@register``. Adding a task is
adding a file (listing it in ``TASK_MODULES`` below is optional and only fixes the order).
"""

from __future__ import annotations

import importlib
import pkgutil

from rosa.sim.tasks.base import TASKS, Expert, Task, register

# Preferred listing order; files not named here are discovered and appended alphabetically.
TASK_MODULES: list[str] = ["pick_place", "two_in_container", "close_jar"]
# Other task authors append their module names here, one line each:
TASK_MODULES += ["open_drawer", "put_item_in_drawer", "slide_block", "push_buttons", "turn_tap"]


def task_module_names() -> list[str]:
    """Names of task modules present in this package, without importing them."""
    found = {
        m.name for m in pkgutil.iter_modules(__path__) if m.name != "base" and not m.name.startswith("_")
    }
    return [n for n in TASK_MODULES if n in found] + sorted(found - set(TASK_MODULES))


def load_all() -> dict[str, type[Task]]:
    """Import every task module (registering its Task) and return the registry."""
    for name in task_module_names():
        importlib.import_module(f"{__name__}.{name}")
    return TASKS


__all__ = ["TASKS", "TASK_MODULES", "Expert", "Task", "load_all", "register", "task_module_names"]
