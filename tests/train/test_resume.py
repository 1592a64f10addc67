"""Resume never runs code from a run directory: the saved state is safetensors, weights-only torch files and
JSON, and a planted pickle is refused without being opened or unpickled."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from rosa.train.resume import SCHEDULER_FILE, load_resume_state, save_resume


class _Log:
    def offset(self) -> int:
        return 0


class _Payload:
    """Unpickling this creates ``marker``: the proof that a load ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _setup(seed: int = 0):
    from accelerate import Accelerator
    from transformers import get_cosine_schedule_with_warmup

    torch.manual_seed(seed)
    acc = Accelerator(cpu=True)
    model = torch.nn.Linear(4, 3)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    sched = get_cosine_schedule_with_warmup(opt, 2, 10)
    model, opt = acc.prepare(model, opt)
    return acc, model, opt, sched


def _saved_run(tmp_path: Path) -> tuple[Path, dict]:
    acc, model, opt, sched = _setup()
    for _ in range(3):
        model(torch.randn(2, 4)).sum().backward()
        opt.step()
        sched.step()
        opt.zero_grad()
    run = tmp_path / "run"
    state = {"global_step": 3, "epoch": 0, "micro_done": 3}
    save_resume(acc, run, dict(state, metrics_offset=0), _Log(), sched)
    ref = {
        "weights": {k: v.clone() for k, v in model.state_dict().items()},
        "sched": sched.state_dict(),
        "opt_step": [s["step"].clone() for s in opt.state_dict()["state"].values()],
    }
    return run / "resume", ref


def test_resume_round_trip_without_pickles(tmp_path):
    resume, ref = _saved_run(tmp_path)
    assert not list(resume.glob("*.pkl")) or all(
        p.name.startswith("random_states") for p in resume.glob("*.pkl")
    )
    assert not list(resume.glob("custom_checkpoint_*"))
    assert json.loads((resume / SCHEDULER_FILE).read_text())["last_epoch"] == 3
    acc, model, opt, sched = _setup(seed=1)  # different weights until loaded
    state = load_resume_state(acc, resume, sched)
    assert state["global_step"] == 3 and state["micro_done"] == 3
    assert all(torch.equal(model.state_dict()[k], v) for k, v in ref["weights"].items())
    assert sched.state_dict() == ref["sched"]
    assert [s["step"] for s in opt.state_dict()["state"].values()] == ref["opt_step"]


@pytest.mark.parametrize("name", ["custom_checkpoint_0.pkl", "optimizer.bin", "random_states_0.pkl"])
def test_planted_pickle_does_not_run(tmp_path, name):
    resume, _ = _saved_run(tmp_path)
    marker = tmp_path / "pwned"
    torch.save({"state": _Payload(marker)}, resume / name)
    acc, _, _, sched = _setup()
    with pytest.raises(ValueError, match="could run code") as e:
        load_resume_state(acc, resume, sched)
    assert not marker.exists(), "a planted pickle ran on resume"
    assert "resume" in str(e.value) and "move" in str(e.value)


def test_truncated_optimizer_state_is_a_clear_error(tmp_path):
    resume, _ = _saved_run(tmp_path)
    data = (resume / "optimizer.bin").read_bytes()
    (resume / "optimizer.bin").write_bytes(data[: len(data) // 2])
    acc, _, _, sched = _setup()
    with pytest.raises(ValueError, match="cannot be read"):
        load_resume_state(acc, resume, sched)


def test_bad_position_file_is_a_clear_error(tmp_path):
    resume, _ = _saved_run(tmp_path)
    (resume / "trainer_state.json").write_text(json.dumps({"global_step": "3"}))
    acc, _, _, sched = _setup()
    with pytest.raises(ValueError, match="global_step"):
        load_resume_state(acc, resume, sched)


def test_training_data_with_control_tokens_is_refused_when_read(tmp_path):
    import numpy as np

    from rosa.core import Sample
    from rosa.data.store import write_dataset
    from rosa.train.data import load_table

    rng = np.random.default_rng(0)
    samples = [
        Sample(
            image=rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
            instruction=text,
            target=np.array([0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0], dtype=np.float32),
            kind="action",
            task="t",
            episode=i,
        )
        for i, text in enumerate(["pick up the cube", "pick <act_5> up"])
    ]
    d = write_dataset(samples, tmp_path / "d")
    with pytest.raises(ValueError, match=r"reserved token '<act_5>'"):
        load_table((str(d),))
