"""Datasets on disk: Hugging Face ``datasets`` Arrow (schema :data:`rosa.data.schema.FEATURES`) plus ``meta.json``.

Layout of a finished dataset directory::

    DIR/meta.json      counts, Bounds, seeds, config, provenance, camera -- written last, so its presence
                       means "complete"
    DIR/data/          ``datasets.Dataset.save_to_disk`` output

Collection writes through :class:`ShardedWriter`: the work is split into *units* (an episode, a scene), and
each finished unit becomes its own shard ``DIR/shards/unit-000042/`` (``unit.json`` + ``data/``), renamed
into place in one step by :func:`rosa.atomic.atomic_dir`, so a half-written shard is never visible. A collection
killed and restarted with the same command finds the finished shards, skips those units and does the rest;
each unit's randomness comes from its own seed, so the result does not depend on which units ran in which
process or in which invocation. :meth:`ShardedWriter.finalize` concatenates the shards in unit order into ``DIR/data``
and writes ``meta.json`` -- kill + resume therefore gives exactly the dataset an uninterrupted run gives.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import datasets
import numpy as np

from rosa.atomic import atomic_dir, atomic_write_json, restore_interrupted, to_jsonable
from rosa.core import POSE_DIM, Bounds, Sample
from rosa.data.schema import COLUMNS, FEATURES, FORMAT_NAME, SCHEMA_VERSION
from rosa.progress import progress_bar
from rosa.provenance import provenance

META_FILE = "meta.json"
DATA_DIR = "data"
SHARDS_DIR = "shards"
PLAN_FILE = "collection.json"
UNIT_FILE = "unit.json"
COLLECTION_FORMAT = "rosa-collection"
_CHUNK = 512  # samples per in-memory Arrow table while building a dataset


class DatasetError(ValueError):
    """A directory that is not a (complete, compatible) rosa dataset, or a collection that cannot resume."""


# --------------------------------------------------------------------------- samples <-> datasets
def _columns(samples: Sequence[Sample]) -> dict[str, list]:
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    for s in samples:
        if not isinstance(s, Sample):
            raise TypeError(f"expected rosa.core.Sample, got {type(s).__name__}")
        cols["image"].append(s.image)
        cols["instruction"].append(s.instruction)
        cols["target"].append(np.asarray(s.target, dtype=np.float32))
        cols["kind"].append(s.kind)
        cols["task"].append(s.task)
        cols["variation"].append(s.variation)
        cols["episode"].append(int(s.episode))
        cols["step"].append(int(s.step))
        cols["scene"].append(s.scene)
    return cols


def dataset_from_samples(samples: Iterable[Sample]) -> datasets.Dataset:
    """Build an in-memory ``datasets.Dataset`` (images PNG-encoded) from samples, in chunks."""
    parts: list[datasets.Dataset] = []
    chunk: list[Sample] = []
    for s in samples:
        chunk.append(s)
        if len(chunk) >= _CHUNK:
            parts.append(datasets.Dataset.from_dict(_columns(chunk), features=FEATURES))
            chunk = []
    if chunk or not parts:
        parts.append(datasets.Dataset.from_dict(_columns(chunk), features=FEATURES))
    return parts[0] if len(parts) == 1 else datasets.concatenate_datasets(parts)


def sample_from_row(row: dict) -> Sample:
    """A dataset row (as ``ds[i]``) back to a :class:`Sample`."""
    img = row["image"]
    return Sample(
        image=np.asarray(img.convert("RGB") if hasattr(img, "convert") else img, dtype=np.uint8),
        instruction=row["instruction"],
        target=np.asarray(row["target"], dtype=np.float32),
        kind=row["kind"],
        task=row["task"],
        variation=row["variation"],
        episode=int(row["episode"]),
        step=int(row["step"]),
        scene=row["scene"],
    )


def target_array(ds: datasets.Dataset) -> np.ndarray:
    """All targets as float32 ``(N, 7)`` without decoding images."""
    if len(ds) == 0:
        return np.zeros((0, POSE_DIM), dtype=np.float32)
    col = ds.select_columns(["target"]).with_format("numpy")["target"]
    return np.asarray(col, dtype=np.float32).reshape(-1, POSE_DIM)


def summarize(ds: datasets.Dataset) -> dict[str, Any]:
    """Counts by kind, by task and by (kind, task)."""
    kinds = list(ds["kind"]) if len(ds) else []
    tasks = list(ds["task"]) if len(ds) else []
    by_kind_task: dict[str, dict[str, int]] = {}
    for (k, t), c in sorted(Counter(zip(kinds, tasks, strict=True)).items()):
        by_kind_task.setdefault(k, {})[t or "-"] = c
    return {
        "num_samples": len(ds),
        "by_kind": dict(sorted(Counter(kinds).items())),
        "by_task": dict(sorted(Counter(t or "-" for t in tasks).items())),
        "by_kind_task": by_kind_task,
    }


def dataset_bounds(ds: datasets.Dataset, source: str = "") -> dict[str, Any]:
    """Bounds fitted on the targets: min/max and q01/q99 (``None`` for an empty dataset)."""
    t = target_array(ds)
    if len(t) == 0:
        return {"bounds": None, "bounds_q01_q99": None}
    return {
        "bounds": Bounds.fit(t, source=source).to_dict(),
        "bounds_q01_q99": Bounds.fit(t, quantiles=(0.01, 0.99), source=source).to_dict(),
    }


# --------------------------------------------------------------------------- whole datasets
def save_dataset(ds: datasets.Dataset, out_dir: str | os.PathLike, meta: dict | None = None) -> Path:
    """Write ``ds`` to ``out_dir`` atomically with a ``meta.json`` (counts, Bounds, provenance, ``meta``)."""
    out = Path(out_dir)
    missing = set(COLUMNS) - set(ds.column_names)
    if missing:
        raise DatasetError(f"save_dataset: dataset lacks columns {sorted(missing)}; expected {list(COLUMNS)}")
    ds = ds.select_columns(list(COLUMNS)).cast(FEATURES) if ds.features != FEATURES else ds
    full = {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        **(meta or {}),
        "counts": summarize(ds),
        **dataset_bounds(ds, source=out.name),
        "provenance": provenance(),
        "created_unix": time.time(),
    }
    with atomic_dir(out) as tmp, _quiet_datasets():
        ds.save_to_disk(str(tmp / DATA_DIR))
        atomic_write_json(tmp / META_FILE, full)
    return out


def write_dataset(samples: Iterable[Sample], out_dir: str | os.PathLike, meta: dict | None = None) -> Path:
    """Write samples as a rosa dataset at ``out_dir`` (replacing it atomically); see the module docstring."""
    return save_dataset(dataset_from_samples(samples), out_dir, meta)


def read_meta(path: str | os.PathLike) -> dict:
    """``meta.json`` of a rosa dataset directory, validated."""
    d = Path(path)
    if not d.is_dir():
        raise DatasetError(f"not a rosa dataset: {d} is not a directory")
    meta_path = d / META_FILE
    if not meta_path.is_file():
        hint = (
            " (an unfinished collection: rerun the same command to resume)"
            if (d / PLAN_FILE).exists()
            else ""
        )
        raise DatasetError(f"not a rosa dataset: missing {META_FILE} in {d}{hint}")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"not a rosa dataset: {meta_path} is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DatasetError(
            f"not a rosa dataset: {meta_path} has format {meta.get('format')!r}, expected {FORMAT_NAME!r}"
        )
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"{d}: schema version {meta.get('schema_version')!r}, this rosa reads version {SCHEMA_VERSION}"
        )
    return meta


def load_dataset(path: str | os.PathLike) -> datasets.Dataset:
    """Load a rosa dataset directory (memory-mapped), checking it against its ``meta.json`` and the schema."""
    d = Path(path)
    meta = read_meta(d)
    data = d / DATA_DIR
    if not data.is_dir():
        raise DatasetError(f"corrupt rosa dataset {d}: missing {DATA_DIR}/")
    try:
        ds = datasets.load_from_disk(str(data))
    except Exception as e:  # datasets raises several types for a damaged directory
        raise DatasetError(f"corrupt rosa dataset {d}: cannot load {DATA_DIR}/ ({e})") from e
    if not isinstance(ds, datasets.Dataset):
        raise DatasetError(f"corrupt rosa dataset {d}: {DATA_DIR}/ holds a DatasetDict, expected one Dataset")
    if ds.features != FEATURES:
        raise DatasetError(f"corrupt rosa dataset {d}: columns {ds.column_names} differ from the rosa schema")
    n = meta.get("counts", {}).get("num_samples")
    if n is not None and n != len(ds):
        raise DatasetError(f"corrupt rosa dataset {d}: meta.json says {n} samples, data/ holds {len(ds)}")
    return ds


def bounds_of(path_or_meta: str | os.PathLike | dict, quantile: bool = False) -> Bounds:
    """The dataset's Bounds (min/max, or q01/q99 with ``quantile=True``) from its ``meta.json``."""
    meta = path_or_meta if isinstance(path_or_meta, dict) else read_meta(path_or_meta)
    b = meta.get("bounds_q01_q99" if quantile else "bounds")
    if b is None:
        raise DatasetError("dataset has no bounds (it is empty)")
    return Bounds.from_dict(b)


# --------------------------------------------------------------------------- sharded, resumable collection
def _unit_dir(out_dir: Path, index: int) -> Path:
    return out_dir / SHARDS_DIR / f"unit-{index:06d}"


def write_shard(out_dir: str | os.PathLike, index: int, samples: Sequence[Sample], info: dict) -> None:
    """Write one finished unit as ``shards/unit-XXXXXX`` in one atomic step (callable from worker processes)."""
    with atomic_dir(_unit_dir(Path(out_dir), index)) as tmp:
        if samples:
            with _quiet_datasets():  # one "Saving the dataset" bar per shard would drown the collection's bar
                dataset_from_samples(samples).save_to_disk(str(tmp / DATA_DIR))
        atomic_write_json(tmp / UNIT_FILE, {"unit": index, "num_samples": len(samples), "info": info})


@contextlib.contextmanager
def _quiet_datasets() -> Iterator[None]:
    was_disabled = datasets.are_progress_bars_disabled()
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        if not was_disabled:
            datasets.enable_progress_bars()


def _diff_keys(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


class ShardedWriter:
    """Resumable, sharded output of a collection of ``n_units`` units described by ``plan`` (its config).

    ``plan`` must contain everything that determines the output and nothing that does not (e.g. the number
    of worker processes), because a restart resumes only when its plan equals the stored one.
    """

    def __init__(self, out_dir: str | os.PathLike, plan: dict, n_units: int) -> None:
        self.out_dir = Path(out_dir)
        self.plan = to_jsonable(plan)
        self.n_units = int(n_units)
        self.complete = False
        od = self.out_dir
        # A kill between finalize's two renames left the collection (its shards) aside: put it back first.
        restore_interrupted(od)
        if (od / META_FILE).exists():
            meta = read_meta(od)
            if meta.get("config") != self.plan:
                raise DatasetError(
                    f"{od} already holds a finished dataset made with a different config "
                    f"(differs in {_diff_keys(meta.get('config') or {}, self.plan)}); choose another --out"
                )
            self.complete = True
            shutil.rmtree(od / SHARDS_DIR, ignore_errors=True)  # left over from a kill right after finalize
            return
        plan_path = od / PLAN_FILE
        if plan_path.exists():
            stored = json.loads(plan_path.read_text())
            if stored.get("format") != COLLECTION_FORMAT:
                raise DatasetError(f"{plan_path} is not a rosa collection plan")
            if stored.get("plan") != self.plan and not self._has_finished_units():
                # Nothing was collected under the old plan (it failed before its first unit), so a corrected
                # command takes the directory over instead of being told to repeat the failed one.
                atomic_write_json(
                    plan_path, {"format": COLLECTION_FORMAT, "n_units": self.n_units, "plan": self.plan}
                )
            elif stored.get("plan") != self.plan:
                raise DatasetError(
                    f"{od} holds an unfinished collection with a different config (differs in "
                    f"{_diff_keys(stored.get('plan') or {}, self.plan)}); rerun the original command to resume "
                    "it, or choose another --out"
                )
        elif od.exists() and any(p for p in od.iterdir() if not p.name.startswith(".")):
            raise DatasetError(
                f"{od} exists, is not empty and is not a rosa collection; choose another --out"
            )
        else:
            atomic_write_json(
                plan_path, {"format": COLLECTION_FORMAT, "n_units": self.n_units, "plan": self.plan}
            )
        shards = od / SHARDS_DIR
        shards.mkdir(parents=True, exist_ok=True)
        for p in shards.iterdir():  # temp dirs of shards whose writer was killed
            if p.name.startswith("."):
                shutil.rmtree(p, ignore_errors=True)

    def _has_finished_units(self) -> bool:
        return any((p / UNIT_FILE).is_file() for p in (self.out_dir / SHARDS_DIR).glob("unit-*"))

    def done(self) -> set[int]:
        """Indices of the units whose shard is complete."""
        if self.complete:
            return set(range(self.n_units))
        out = set()
        for p in (self.out_dir / SHARDS_DIR).glob("unit-*"):
            if (p / UNIT_FILE).is_file():
                out.add(int(p.name.split("-")[1]))
        return out

    def pending(self) -> list[int]:
        done = self.done()
        return [i for i in range(self.n_units) if i not in done]

    def write(self, index: int, samples: Sequence[Sample], info: dict) -> None:
        if not 0 <= index < self.n_units:
            raise IndexError(f"unit {index} outside 0..{self.n_units - 1}")
        write_shard(self.out_dir, index, samples, info)

    def unit_infos(self) -> list[dict]:
        """The ``info`` of every unit, in unit order (all units must be done)."""
        return [self._unit_record(i)["info"] for i in range(self.n_units)]

    def _unit_record(self, index: int) -> dict:
        p = _unit_dir(self.out_dir, index) / UNIT_FILE
        if not p.is_file():
            raise DatasetError(f"{self.out_dir}: unit {index} is not finished")
        return json.loads(p.read_text())

    def finalize(self, meta: dict) -> Path:
        """Concatenate the shards in unit order into the final dataset and write ``meta.json``."""
        if self.complete:
            return self.out_dir
        missing = self.pending()
        if missing:
            raise DatasetError(
                f"{self.out_dir}: cannot finalize, {len(missing)} units unfinished (first {missing[0]})"
            )
        parts = []
        for i in range(self.n_units):
            if self._unit_record(i)["num_samples"] > 0:
                parts.append(datasets.load_from_disk(str(_unit_dir(self.out_dir, i) / DATA_DIR)))
        if parts:
            ds = datasets.concatenate_datasets(parts) if len(parts) > 1 else parts[0]
        else:
            ds = dataset_from_samples([])
        # Replaces the whole directory (shards and plan included) by the finished dataset in one rename.
        save_dataset(ds, self.out_dir, {**meta, "config": self.plan})
        self.complete = True
        return self.out_dir


# --------------------------------------------------------------------------- running units
@dataclass(frozen=True)
class _Job:
    out_dir: str
    work: Callable[[Any], tuple[list[Sample], dict]]


def _run_one(job: _Job, unit: Any) -> tuple[int, int]:
    samples, info = job.work(unit)
    write_shard(job.out_dir, unit.index, samples, info)
    return unit.index, len(samples)


_WORKER_JOB: _Job | None = None


def _init_worker(job: _Job) -> None:
    global _WORKER_JOB
    _WORKER_JOB = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _worker_run(unit: Any) -> tuple[int, int]:
    assert _WORKER_JOB is not None
    return _run_one(_WORKER_JOB, unit)


def _gl_in_use() -> bool:
    """Whether this process has opened a MuJoCo GL context, even one closed since: a worker forked after EGL
    initialised hung at its first render (seen after `rosa sim expert` ran in the same process)."""
    render = sys.modules.get("rosa.sim.render")
    return bool(getattr(render, "_HOOKED", False))  # set at the process's first GL context, never reset


def _start_method() -> str:
    """``fork`` when safe, else ``spawn``.

    Spawned workers re-import rosa (torch, transformers: ~10 s each on a loaded 2-core machine), which ate the
    whole gain of a second worker in short collections; forked ones start at once. An EGL context must not
    be inherited through fork, so a process that has rendered already spawns.
    """
    return "spawn" if _gl_in_use() or "fork" not in mp.get_all_start_methods() else "fork"


def run_units(
    writer: ShardedWriter,
    units: Sequence[Any],
    work: Callable[[Any], tuple[list[Sample], dict]],
    workers: int = 1,
    desc: str = "units",
    progress: bool = True,
) -> int:
    """Run ``work(unit)`` for every unfinished unit (``unit.index`` = its position) and write its shard.

    ``workers > 1`` uses that many worker processes (forked, or spawned when this process holds GL contexts;
    ``work`` must then be picklable: a module-level function or a ``functools.partial`` of one). Returns the
    number of units run now.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    by_index = {u.index: u for u in units}
    todo = [by_index[i] for i in writer.pending()]
    if not todo:
        return 0
    job = _Job(str(writer.out_dir), work)
    bar = progress_bar(
        total=len(units), initial=len(units) - len(todo), desc=desc, unit="unit", disable=not progress
    )
    try:
        if workers == 1 or len(todo) == 1:
            for u in todo:
                _run_one(job, u)
                bar.update(1)
        else:
            ctx = mp.get_context(_start_method())
            with ctx.Pool(min(workers, len(todo)), initializer=_init_worker, initargs=(job,)) as pool:
                for _ in pool.imap_unordered(_worker_run, todo, chunksize=1):
                    bar.update(1)
                pool.close()  # workers exit by themselves (rosa.evaluate.workers.run_pending says why)
                pool.join()
    finally:
        bar.close()
    return len(todo)
