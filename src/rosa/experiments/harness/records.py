"""Run records: the measured outcomes of a study's finished runs, committed beside its results.

The workspace (``results/work``) holds the datasets and checkpoints: gigabytes, git-ignored, and gone on a
fresh machine. A study at the default scale takes longer than one machine stays available (the data-scale study's four
rungs took about 5 hours on 2 cores), so each finished run's evaluation summary, step count and offline error
also go into a small JSON file (``results/run-records.json``) that is committed with the results. A rerun
on a machine without the workspace takes a run's outcome from there instead of retraining it.

A record is found only under the run's own name, a hash of its full training config, and the outcome's
own key (for an evaluation, a hash of the protocol). A changed recipe gives new names and is retrained.
A record keeps the provenance (commit, machine, library versions) of the evaluation that measured it.

The file is only ever replaced whole (:func:`rosa.atomic.atomic_write_json`, under a lock), so a reader sees the
old or the new version, never a torn one, whenever a writer is killed or its disk fills up. A file that is not
valid records all the same (cut short by another tool, a merge conflict) is refused, naming it, and never reset:
its runs would otherwise be retrained.
"""

from __future__ import annotations

import glob
import json
from pathlib import Path
from typing import Any

from rosa.atomic import atomic_write_json, held_lock, names_disk_full

# Word for word as every records file carries it (writers at older commits write it too): a new wording would
# flip the committed file's first line back and forth. The module is now rosa.experiments.harness.records.
_ABOUT = (
    "Measured outcomes of finished experiment runs, keyed by run name (a hash of the training config) "
    "and outcome (eval-<protocol hash>, steps, offline-<held-out set>). Written by `rosa experiment`; "
    "see rosa.experiments.records."
)


class RunRecords:
    """A JSON file of ``{run name: {outcome key: value}}``, rewritten atomically on every new outcome."""

    def __init__(self, path: str | Path) -> None:
        # Resolved: a records file linked into another checkout is then written, and locked, in one place.
        self.path = Path(path).resolve()
        self._runs: dict[str, dict[str, Any]] = self._read()

    def _read(self) -> dict[str, dict[str, Any]]:
        if not self.path.exists():
            return {}
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (ValueError, OSError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            why = "are not valid JSON" if isinstance(e, ValueError) else "cannot be read"
            raise ValueError(
                f"run records {self.path} {why} ({e}); restore the file from git "
                "or move it away (its runs are then retrained)"
            ) from e
        runs = data.get("runs") if isinstance(data, dict) else None
        if not isinstance(runs, dict) or not all(isinstance(v, dict) for v in runs.values()):
            raise ValueError(
                f"run records {self.path} must be an object with a 'runs' object of {{run name: {{outcome: value}}}}"
            )
        return runs

    def get(self, run: str, key: str) -> Any | None:
        """The recorded outcome ``key`` of run ``run``, or None."""
        return self._runs.get(run, {}).get(key)

    def put(self, run: str, key: str, value: Any) -> None:
        if self._runs.get(run, {}).get(key) == value:
            return
        with names_disk_full(self.path):
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._put(run, key, value)

    def _put(self, run: str, key: str, value: Any) -> None:
        # Several studies may fill one file at once: merge with what is on disk, under a lock, so none is lost.
        with held_lock(self.path.with_name(self.path.name + ".lock")):
            # Every write of the file holds this lock, so a temp copy found now is one a killed writer left.
            for tmp in self.path.parent.glob(f".{glob.escape(self.path.name)}.*.tmp"):
                tmp.unlink(missing_ok=True)
            merged = {r: dict(v) for r, v in self._runs.items()}
            for r, v in self._read().items():
                merged.setdefault(r, {}).update({k: x for k, x in v.items() if k not in merged.get(r, {})})
            merged.setdefault(run, {})[key] = value
            # Sorted, so the committed file's diffs show only the runs that changed.
            runs = {r: dict(sorted(v.items())) for r, v in sorted(merged.items())}
            atomic_write_json(self.path, {"about": _ABOUT, "runs": runs})
            # Only once written: after a failed write (a full disk) the same put must write again.
            self._runs = merged

    def __contains__(self, run: str) -> bool:
        return run in self._runs

    def __len__(self) -> int:
        return len(self._runs)
