"""Child processes that never outlive the process that started them: no worker keeps writing after a kill."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys


def die_with_parent(parent: int | None = None) -> None:
    """Make this (child) process die when its parent does: Linux's ``PR_SET_PDEATHSIG`` with SIGKILL.

    Why: a killed ``rosa demo`` must not leave its stage processes (rosa.experiments.harness.concurrent) behind, training or
    evaluating into the workspace beside the rerun that resumes those stages. A ``multiprocessing`` Process does not
    die with its parent by itself (a Pool's workers do). ``parent``: the pid expected as parent (default: the
    current one); if it is already gone, this process exits at once. Elsewhere than Linux only that check is done.
    """
    parent = os.getppid() if parent is None else parent
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
