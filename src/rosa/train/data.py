"""Training data in memory: decoded once, split by episode, mixed at an exact state:action ratio.

* **Cache.** Every image is decoded once into one uint8 tensor ``(N, H, W, 3)``; a batch is a gather from it
  followed by the processor, so an epoch on CPU costs no PNG decoding.
* **Validation split by episode.** Action samples are grouped by ``(dataset, task, variation, episode)``;
  a seeded shuffle of those groups puts ``val_fraction`` of them into validation, so keyframes of one demo
  never sit on both sides. State samples are split the same way over *their* episodes (random-motion runs).
* **Ratio.** On the fly (``states`` given), each epoch takes exactly the number of states the data stage's
  :func:`rosa.data.mix.select_state_indices` selects for ``(n_train_actions, ratio)`` from the training state
  pool, re-drawn per epoch (``redraw_states=True``, a fresh seed per epoch) or drawn once. A dataset mixed
  beforehand is used as it is, except that the validation split must not change its ratio: the training side
  keeps exactly as many states as the mix selects for the training actions at the mix's ratio (the states are
  assigned to train in a seeded episode order, so at most one state episode straddles the split) and the
  rest of the states go to validation.
* **Order.** Each epoch is a permutation drawn from ``(seed, epoch)`` alone, so a resumed run rebuilds the
  very same batches and skips the ones it already trained on.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from rosa.core import FEASIBLE_MARGIN, STATE_INSTRUCTION
from rosa.data.bounds import BOUNDS_MODES, training_bounds
from rosa.data.mix import n_state_samples
from rosa.data.store import load_dataset, read_meta
from rosa.data.table import SampleTable, TrainingData, mix_seed, split_episodes
from rosa.model.text import find_reserved
from rosa.progress import progress_bar
from rosa.train.loss import tcp_pixels


def load_table(dirs: tuple[str, ...], progress: bool = False) -> SampleTable:
    """Load and decode every sample of ``dirs`` (rosa.data.store datasets) into one :class:`SampleTable`."""
    images: list[np.ndarray] = []
    instructions: list[str] = []
    targets: list[np.ndarray] = []
    kinds: list[bool] = []
    keys: list[tuple] = []
    for si, d in enumerate(dirs):
        ds = load_dataset(d)
        cols = ds.remove_columns(["image"])[:]
        n = len(ds)
        if n == 0:
            raise ValueError(f"dataset {d}: holds no samples")
        kinds_d = np.asarray(cols["kind"])
        bad = sorted(set(kinds_d.tolist()) - {"action", "state"})
        if bad:
            raise ValueError(f"dataset {d}: unknown sample kind(s) {bad}; expected 'action' or 'state'")
        images.extend(_decode_images(ds, f"dataset {d}", progress))
        instructions.extend(str(s) for s in cols["instruction"])
        targets.append(np.asarray(cols["target"], dtype=np.float32).reshape(n, 7))
        kinds.extend(k == "state" for k in kinds_d)
        keys.extend(
            (si, k, t, v, int(e))
            for k, t, v, e in zip(kinds_d, cols["task"], cols["variation"], cols["episode"], strict=True)
        )
    shapes = {im.shape for im in images}
    if len(shapes) != 1:
        raise ValueError(
            f"datasets {list(dirs)}: images must share one size to be batched, got {sorted(shapes)}"
        )
    is_state = np.asarray(kinds, dtype=bool)
    instr = np.asarray(instructions, dtype=object)
    wrong = np.flatnonzero(is_state & (instr != STATE_INSTRUCTION))
    if len(wrong):
        raise ValueError(
            f"state sample {int(wrong[0])} has instruction {instr[wrong[0]]!r}; expected {STATE_INSTRUCTION!r}"
        )
    # Refused when the data is read, not at the first batch that holds it: text must never become control tokens
    # (the prompt builder checks the model's own special tokens too).
    for text in sorted(set(instructions)):
        if (found := find_reserved(text)) is not None:
            i = instructions.index(text)
            raise ValueError(
                f"datasets {list(dirs)}: sample {i} has instruction {text[:80]!r}, which contains the reserved "
                f"token {found!r} (the image placeholder, action and special tokens); expected plain text"
            )
    return SampleTable(
        images=torch.from_numpy(np.stack(images)),
        instructions=instructions,
        targets=np.concatenate(targets),
        is_state=is_state,
        episode_keys=keys,
        sources=[str(d) for d in dirs],
    )


def _decode_images(ds, what: str, progress: bool) -> list[np.ndarray]:
    out = []
    for row in progress_bar(
        ds.select_columns(["image"]), desc=f"decode {what}", disable=not progress, leave=False
    ):
        a = np.asarray(row["image"].convert("RGB") if hasattr(row["image"], "convert") else row["image"])
        if a.ndim == 2:
            a = np.repeat(a[..., None], 3, axis=-1)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] < 3:
            raise ValueError(f"{what}: expected RGB uint8 images, got {a.dtype} {a.shape}")
        out.append(np.ascontiguousarray(a[..., :3]))
    return out


def prepare_data(
    data: tuple[str, ...],
    states: tuple[str, ...],
    ratio: float,
    redraw_states: bool,
    val_fraction: float,
    seed: int,
    progress: bool = False,
    bounds: str = "actions",
    bounds_margin: tuple[float, float] = FEASIBLE_MARGIN,
    shuffle_state_labels: bool = False,
    bounds_from: tuple[str, ...] = (),
) -> TrainingData:
    """Load ``data`` (+ the ``states`` pool), split by episode and fix the mixing plan (see module doc).

    ``bounds``, ``bounds_margin`` and ``bounds_from``: :attr:`rosa.train.TrainConfig.bounds`, applied by
    :func:`rosa.data.bounds.training_bounds`. ``shuffle_state_labels``: the training states' targets are permuted among themselves
    (a control; validation states keep theirs)."""
    if bounds not in BOUNDS_MODES:
        raise ValueError(f"bounds: expected one of {BOUNDS_MODES}, got {bounds!r}")
    metas = {d: read_meta(d) for d in (*data, *states)}
    table = load_table((*data, *states), progress=progress)
    n_data = sum(1 for k in table.episode_keys if k[0] < len(data))
    in_data = np.arange(len(table)) < n_data
    rng = np.random.default_rng(mix_seed(seed, 0x5B17))

    actions = np.flatnonzero(in_data & ~table.is_state)
    data_states = np.flatnonzero(in_data & table.is_state)
    if len(actions) == 0 and (states or len(data_states) == 0):
        raise ValueError(f"--data {list(data)}: holds no action samples; expected expert keyframes")
    train_a, val_a, _, _ = split_episodes(table.episode_keys, actions, val_fraction, rng)
    untrained = sorted(
        {table.episode_keys[i][2] for i in val_a} - {table.episode_keys[i][2] for i in train_a}
    )
    if untrained:  # e.g. one demo per task: the policy would never see these tasks
        warnings.warn(
            f"val_fraction {val_fraction}: every demo of task(s) {', '.join(map(str, untrained))} is held out for "
            "validation, so none of them trains; pass val_fraction 0 (--val-fraction 0) or collect more demos",
            stacklevel=2,
        )
    on_the_fly = bool(states)
    train_s, val_s, used_ratio = _split_states(
        table, data, states, metas, in_data, ratio, len(actions), len(train_a), val_fraction, rng
    )

    # The one rule `rosa data export-llava` applies too, so that its tokens decode with this run's Bounds.
    b = training_bounds(data, states, bounds=bounds, bounds_margin=bounds_margin, bounds_from=bounds_from)
    shuffled = _shuffle_state_labels(table, train_s, seed) if shuffle_state_labels else None
    prov = {
        "data": [{"dir": str(Path(d).resolve()), "meta": metas[d]} for d in data],
        "states": [{"dir": str(Path(d).resolve()), "meta": metas[d]} for d in states],
    }
    return TrainingData(
        table=table,
        train_actions=train_a,
        train_states_pool=train_s,
        val_actions=val_a,
        val_states=val_s,
        on_the_fly=on_the_fly,
        ratio=used_ratio,
        redraw_states=redraw_states,
        seed=seed,
        bounds=b,
        provenance={**prov, "shuffled_state_labels": shuffled},
    )


def _split_states(
    table: SampleTable,
    data: tuple[str, ...],
    states: tuple[str, ...],
    metas: dict[str, dict],
    in_data: np.ndarray,
    ratio: float,
    n_actions: int,
    n_train_actions: int,
    val_fraction: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The state samples' (train, validation) split and the ratio the run uses: states alone, a pool mixed on the
    fly (``states`` given), the states of a dataset mixed beforehand, or none. Draws from ``rng`` after the
    actions' split, in the order every run has drawn."""
    data_states = np.flatnonzero(in_data & table.is_state)
    used_ratio: float | None
    if n_actions == 0:
        # Robot-state samples alone (state estimation as its own task): every state trains, split by episode.
        used_ratio = None
        train_s, val_s, _, _ = split_episodes(table.episode_keys, data_states, val_fraction, rng)
    elif states:
        if len(data_states):
            raise ValueError(
                f"--data {list(data)} already holds {len(data_states)} state samples (a mixed dataset) and "
                f"--states was given too; pass an actions-only dataset or drop --states"
            )
        pool = np.flatnonzero(~in_data)
        if not table.is_state[pool].all():
            raise ValueError(
                f"--states {list(states)}: holds action samples; expected robot-state samples only"
            )
        train_pool, val_s, _, _ = split_episodes(table.episode_keys, pool, val_fraction, rng)
        used_ratio = float(ratio)
        train_s = train_pool
        need = n_state_samples(n_train_actions, used_ratio)
        if need > len(train_s):  # found now, not at the first epoch's draw after the model is built
            raise ValueError(
                f"--states {list(states)}: ratio {ratio} of {n_train_actions} training action samples needs {need} "
                f"state samples each epoch, but the pool's training split holds only {len(train_s)} (of "
                f"{len(pool)}; the rest validate); collect more states or lower the ratio"
            )
    elif len(data_states):
        used_ratio = _premixed_ratio(metas, data, n_actions, len(data_states))
        k = n_state_samples(n_train_actions, used_ratio)
        _, _, order, groups = split_episodes(table.episode_keys, data_states, 0.0, rng)
        ordered = np.asarray([i for key in order for i in groups[key]], dtype=np.int64)
        train_s, val_s = np.sort(ordered[:k]), np.sort(ordered[k:])
    else:
        used_ratio = None
        train_s = val_s = np.zeros(0, dtype=np.int64)
    return train_s, val_s, used_ratio


def _shuffle_state_labels(table: SampleTable, train_s: np.ndarray, seed: int) -> int:
    """Permute the training states' targets among themselves (a control); returns how many moved."""
    if not len(train_s):
        raise ValueError("shuffle_state_labels: there are no training state samples to shuffle")
    # One fixed permutation, drawn from its own stream: the same images, each with another state's target.
    perm = np.random.default_rng(mix_seed(seed, 0x5AFF)).permutation(len(train_s))
    table.targets = table.targets.copy()
    table.targets[train_s] = table.targets[train_s[perm]]
    return int(np.sum(perm != np.arange(len(perm))))


def _premixed_ratio(metas: dict, data: tuple[str, ...], n_actions: int, n_states: int) -> float:
    """The ratio a mixed dataset was made at (``meta.json["mix"]["ratio"]``), else its realised states/actions."""
    ratios = {float(metas[d]["mix"]["ratio"]) for d in data if isinstance(metas[d].get("mix"), dict)}
    if len(ratios) == 1 and len(data) == 1:
        return ratios.pop()
    return n_states / n_actions


def tcp_pixel_labels(data: TrainingData) -> tuple[np.ndarray, np.ndarray]:
    """Per sample of ``data.table``: the pixel the TCP projects to (``(N, 2)`` in ``[-1, 1]``,
    :func:`rosa.train.loss.tcp_pixels`) and whether it is known: a state sample (its target is the current pose)
    from a dataset whose meta.json records the camera (``rosa.data.states.collect_states`` writes it)."""
    t = data.table
    uv = np.zeros((len(t), 2), dtype=np.float32)
    valid = np.zeros(len(t), dtype=bool)
    metas = [r["meta"] for r in (*data.provenance["data"], *data.provenance["states"])]
    source = np.asarray([k[0] for k in t.episode_keys])
    for si, meta in enumerate(metas):
        cam = meta.get("camera")
        rows = np.flatnonzero((source == si) & t.is_state)
        if not cam or not len(rows):
            continue
        uv[rows] = tcp_pixels(t.targets[rows], np.asarray(cam["matrix"]), int(cam["image_size"]))
        valid[rows] = True
    return uv, valid
