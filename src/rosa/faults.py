"""A testing hook: ``ROSA_FAULT_AT=<point>`` makes the process SIGKILL itself when it reaches that named point.

The fault tests (``tests/faults``) use it to kill a run at a chosen moment, deterministically, and check that a
rerun completes with the result of a run that was never interrupted. The named points:

* ``write:<dir>/<name>``: an atomic write (:mod:`rosa.atomic`) of the file or directory ``<name>`` in a directory
  called ``<dir>`` has its temp copy complete, and the target is not replaced yet;
* ``swap:<dir>/<name>``: an atomic replace of the existing directory ``<name>`` has moved the old one aside and
  not yet moved the new one in;
* ``train-step:<run>:<step>``: the training run in directory ``<run>`` finished optimizer step ``<step>`` and
  whatever it saves after that step;
* ``eval-episode:<policy>:<n>``: an evaluation of the policy in directory ``<policy>`` recorded ``<n>`` episodes.

The value is an :func:`fnmatch.fnmatchcase` pattern, e.g. ``train-step:rosa-*:1``, optionally with ``@<n>``: the
``n``-th time this process reaches a matching point (``write:*/run-records.json@2``: while it writes its second
outcome). Unset (always, outside tests), a point costs one environment lookup.
"""

from __future__ import annotations

import fnmatch
import os
import signal

FAULT_ENV = "ROSA_FAULT_AT"
_hits = 0


def fault_point(name: str) -> None:
    """SIGKILL this process if ``ROSA_FAULT_AT`` matches ``name`` (a testing hook; see the module docstring)."""
    global _hits
    value = os.environ.get(FAULT_ENV)
    if not value:
        return
    pattern, _, nth = value.rpartition("@") if "@" in value else (value, "", "1")
    if fnmatch.fnmatchcase(name, pattern):
        _hits += 1
        if _hits == int(nth):
            os.kill(os.getpid(), getattr(signal, "SIGKILL", signal.SIGTERM))
