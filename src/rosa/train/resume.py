"""Exact resume: ``RUN/resume/`` holds the optimizer, model and RNG states, the scheduler and the position, saved
every ``save_every_steps`` optimizer steps and at every epoch end, and loaded without running code from it."""

from __future__ import annotations

import contextlib
import json
import logging
import pickle
from pathlib import Path
from typing import Any

from accelerate import Accelerator
from accelerate.utils import broadcast_object_list
from accelerate.utils.other import load as weights_only_load

from rosa.atomic import atomic_dir, atomic_write_json
from rosa.train.log import MetricsLog
from rosa.train.run_dir import RESUME_DIR

CRASH_ENV = "ROSA_TRAIN_CRASH_AFTER_STEP"
"""Debug hook for the resume test: SIGKILL this process right after that optimizer step (and its saves)."""
SCHEDULER_FILE = "scheduler.json"


class _TiedWeightsNotice(logging.Filter):
    """Drop accelerate's "Removed shared tensor {'lm_head.weight'}" line, printed at every save_state.

    The LM head is tied to the input embeddings, so the copy is dropped on save and re-tied on load (the
    kill-and-resume test checks the resumed weights bit for bit); the line only buried the progress output.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        return "Removed shared tensor" not in record.getMessage()


logging.getLogger("accelerate.utils.other").addFilter(_TiedWeightsNotice())


def save_resume(acc: Accelerator, run: Path, state: dict[str, Any], log: MetricsLog, scheduler: Any) -> None:
    """Optimizer, model, RNG states (accelerate save_state: safetensors and weights-only torch files), the
    scheduler and the position as JSON, as one atomic directory."""
    with contextlib.ExitStack() as stack:
        tmp = [None]
        if acc.is_main_process:
            tmp = [str(stack.enter_context(atomic_dir(run / RESUME_DIR)))]
        if acc.num_processes > 1:
            tmp = broadcast_object_list(tmp)
        acc.save_state(tmp[0])  # every rank writes its own RNG state into the same directory
        if acc.is_main_process:
            atomic_write_json(Path(tmp[0]) / SCHEDULER_FILE, scheduler.state_dict())
            atomic_write_json(Path(tmp[0]) / "trainer_state.json", dict(state, metrics_offset=log.offset()))
        acc.wait_for_everyone()
    acc.wait_for_everyone()


def load_resume_state(acc: Accelerator, directory: Path, scheduler: Any) -> dict[str, Any]:
    """Load what :func:`save_resume` wrote and return the position, never running code from the directory.

    accelerate loads the model from safetensors and the optimizer and RNG states with ``weights_only=True``
    (tensors, numbers and numpy arrays only); no object is registered with it, so it unpickles nothing else,
    and a ``custom_checkpoint_*.pkl`` is refused unopened. The scheduler comes from JSON. Anything that would
    need more than plain data is refused with a ValueError naming the file.
    """
    directory = Path(directory)
    aside = (
        f"if this run directory is yours and the file was damaged, move {directory} aside and rerun: the "
        "run restarts from its first step (its epoch checkpoints stay)"
    )
    legacy = sorted(p.name for p in directory.glob("custom_checkpoint_*.pkl"))
    if legacy:
        # Saved by an older rosa (scheduler registered with accelerate, which unpickles it with
        # weights_only=False), or planted: either way it is never opened.
        raise ValueError(
            f"{directory / legacy[0]}: a pickled object, which is never loaded (unpickling it could run code); "
            f"the scheduler's state is now kept in {SCHEDULER_FILE}. {aside}"
        )
    try:
        # accelerate swallows any failure to load the RNG states (the run would silently stop being
        # reproducible): load this rank's file first, the same weights-only way, so a failure is seen.
        rng = directory / f"random_states_{acc.process_index}.pkl"
        if rng.is_file():
            weights_only_load(rng)
        acc.load_state(str(directory))
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, KeyError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if isinstance(e, pickle.UnpicklingError) or "weights_only" in str(e).lower():
            raise ValueError(
                f"{directory}: holds a pickled object that is not plain tensors or numbers ({first}); refusing to "
                f"load it, since unpickling it could run code. {aside}"
            ) from None
        raise ValueError(f"{directory}: the saved training state cannot be read ({first}); {aside}") from None
    try:
        scheduler.load_state_dict(json.loads((directory / SCHEDULER_FILE).read_text()))
        state = json.loads((directory / "trainer_state.json").read_text())
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as e:
        raise ValueError(
            f"{directory}: the saved scheduler or position cannot be read ({e}); {aside}"
        ) from None
    for k in ("global_step", "epoch", "micro_done", "metrics_offset"):
        if not isinstance(state.get(k), int) or state[k] < 0:
            raise ValueError(f"{directory / 'trainer_state.json'}: {k}: expected an integer >= 0; {aside}")
    return state
