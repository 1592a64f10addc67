"""The trainer on the real xs VLA (and Image-BC) with small synthetic datasets: learning, exact resume after a
kill, 2-process gloo DDP, the exact state:action ratio, checkpoints that load as policies, metrics and plots."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rosa.core import FEASIBLE_MARGIN, STATE_INSTRUCTION, Sample
from rosa.data.mix import mix_dirs, n_state_samples
from rosa.data.store import write_dataset
from rosa.train import FINAL_DIR, METRICS_FILE, RESUME_DIR, TrainConfig, epoch_dir, train
from rosa.train.data import prepare_data
from rosa.train.resume import CRASH_ENV

REPO = Path(__file__).resolve().parents[2]
SIZE = 32  # the processor resizes to the preset's 96 px; small frames keep the datasets tiny


def _samples(n: int, kind: str, seed: int, per_episode: int = 4) -> list[Sample]:
    """Frames with a coloured square whose position encodes the target's x and y (so there is signal)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = np.concatenate([rng.uniform(0.2, 0.6, 3), rng.uniform(-0.5, 0.5, 3), [float(rng.integers(0, 2))]])
        img = np.full((SIZE, SIZE, 3), 40, np.uint8)
        u, v = (int((t[k] - 0.2) / 0.4 * (SIZE - 6)) for k in (0, 1))
        img[v : v + 6, u : u + 6] = (230, 30, 30) if kind == "action" else (30, 230, 30)
        out.append(
            Sample(
                image=img,
                instruction=STATE_INSTRUCTION if kind == "state" else "pick up the red cube",
                target=t,
                kind=kind,
                task="pick_cube" if kind == "action" else "",
                episode=i // per_episode,
                step=i % per_episode,
            )
        )
    return out


@pytest.fixture(scope="module")
def datasets_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("train_data")
    write_dataset(_samples(64, "action", 0), root / "actions")  # 16 episodes
    write_dataset(_samples(48, "state", 1), root / "states")  # 12 state episodes
    mix_dirs(root / "actions", root / "states", root / "mixed", ratio=0.25, seed=3)
    return root


def _cfg(d: Path, out: Path, **kw) -> TrainConfig:
    base = dict(
        data=(str(d / "actions"),),
        states=(str(d / "states"),),
        out=str(out),
        epochs=2,
        batch_size=8,
        val_fraction=0.125,
        save_every_steps=4,
        log_every_steps=2,
        progress=False,
        seed=0,
    )
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def trained_run(datasets_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "run"
    return train(_cfg(datasets_dir, out, epochs=3))


def _weights(ckpt: Path) -> dict[str, torch.Tensor]:
    return load_file(str(ckpt / "model.safetensors"))


def _metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]


# --------------------------------------------------------------------------- learning, files, policy, plot
def test_short_training_lowers_the_loss(trained_run):
    losses = [r["loss"] for r in _metrics(trained_run) if "loss" in r and "event" not in r]
    assert len(losses) >= 4
    assert np.mean(losses[-2:]) < np.mean(losses[:2]) - 0.2


def test_metrics_jsonl_has_train_val_and_ratio_records(trained_run):
    recs = _metrics(trained_run)
    train_recs = [r for r in recs if "event" not in r]
    assert {"step", "epoch", "loss", "lr", "samples_per_s"} <= set(train_recs[0])
    val = [r for r in recs if r.get("event") == "val"]
    assert len(val) == 3  # one per epoch
    for kind in ("action", "state"):
        for key in (
            "token_acc",
            "mae_x_m",
            "mae_yaw_deg",
            "pos_err_m",
            "gripper_acc",
            "loss",
            "tf_pos_err_m",
        ):
            assert np.isfinite(val[-1][f"{kind}/{key}"])
    epochs = [r for r in recs if r.get("event") == "epoch_data"]
    assert [r["epoch"] for r in epochs] == [0, 1, 2]
    assert all(r["train_states"] == n_state_samples(r["train_actions"], 0.25) for r in epochs)
    steps = [r["step"] for r in train_recs]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)


def test_runs_of_many_epochs_validate_less_often_and_train_the_same_weights(
    datasets_dir, tmp_path, trained_run, monkeypatch
):
    import rosa.train.validation as validation

    # As a 400-epoch one-shot run against the cap of 50: here 3 epochs against a cap of 2 validate every
    # second epoch and after the last, and validation draws nothing from the training's random streams.
    monkeypatch.setattr(validation, "MAX_VALIDATIONS", 2)
    run = train(_cfg(datasets_dir, tmp_path / "run", epochs=3))
    assert [r["epoch"] for r in _metrics(run) if r.get("event") == "val"] == [2, 3]
    got, want = _weights(run / FINAL_DIR), _weights(trained_run / FINAL_DIR)
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)


def test_checkpoints_are_complete_and_load_as_policies(trained_run):
    from rosa.policy import load_policy

    for name in (FINAL_DIR, epoch_dir(1), epoch_dir(2), epoch_dir(3)):
        ckpt = trained_run / name
        for f in (
            "model.safetensors",
            "config.json",
            "tokenizer.json",
            "bounds.json",
            "rosa_processor.json",
            "train_config.json",
            "data.json",
        ):
            assert (ckpt / f).is_file(), f"{ckpt} lacks {f}"
    assert not (trained_run / RESUME_DIR).exists()
    tc = json.loads((trained_run / FINAL_DIR / "train_config.json").read_text())
    assert tc["config"]["lr"] is None and tc["resolved"]["lr"] > 0
    data = json.loads((trained_run / FINAL_DIR / "data.json").read_text())
    assert data["data"][0]["meta"]["counts"]["num_samples"] == 64
    assert len(data["counts_per_epoch"]) == 3
    # The epoch-3 checkpoint is the final model.
    a, b = _weights(trained_run / FINAL_DIR), _weights(trained_run / epoch_dir(3))
    assert all(torch.equal(a[k], b[k]) for k in a)
    pol = load_policy(trained_run)
    img = _samples(1, "action", 9)[0].image
    act = pol.predict(img, "pick up the red cube")
    assert act.shape == (7,) and np.all(np.isfinite(act))
    assert pol.predict([img, img], ["pick up the red cube", STATE_INSTRUCTION]).shape == (2, 7)


def test_plot_writes_a_png(trained_run):
    from rosa.plot import plot_run

    png = plot_run(trained_run)
    assert png == trained_run / "curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_finished_run_is_not_retrained_and_other_config_is_refused(trained_run, datasets_dir):
    before = (trained_run / METRICS_FILE).read_text()
    train(_cfg(datasets_dir, trained_run, epochs=3))  # same config: nothing to do
    assert (trained_run / METRICS_FILE).read_text() == before
    with pytest.raises(ValueError, match="different config"):
        train(_cfg(datasets_dir, trained_run, epochs=4))


# --------------------------------------------------------------------------- exact resume after a kill
def _cli(args: list[str], env_extra: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env_extra or {}))
    return subprocess.run(
        [sys.executable, "-m", "rosa.train", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_resume_after_kill_mid_epoch_is_bit_exact(datasets_dir, tmp_path):
    d = datasets_dir
    args = [
        "--data", str(d / "actions"), "--states", str(d / "states"),
        "--epochs", "2", "--batch-size", "8", "--val-fraction", "0.125", "--save-every-steps", "3", "--no-progress",
        "--seed", "0",
    ]  # fmt: skip
    # The same command, uninterrupted (in a subprocess too: the thread count must match for bit-equality).
    ref = tmp_path / "ref"
    r = _cli([*args, "--out", str(ref)])
    assert r.returncode == 0, r.stderr[-2000:]
    args += ["--out", str(tmp_path / "killed")]
    spe = json.loads((ref / "train_config.json").read_text())["resolved"]["steps_per_epoch"]
    # Killed mid epoch 1 (resumable state from a periodic save), then mid epoch 2 (after an epoch checkpoint and
    # the epoch-end save), then run to the end.
    for crash in (spe // 2 + 1, spe + spe // 2 + 1):
        r = _cli(args, {CRASH_ENV: str(crash)})
        assert r.returncode == -9, r.stderr[-2000:]
        assert (tmp_path / "killed" / RESUME_DIR / "trainer_state.json").is_file()
        assert not (tmp_path / "killed" / FINAL_DIR).exists()
    r = _cli(args)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resuming from step" in r.stderr + r.stdout
    assert (tmp_path / "killed" / epoch_dir(1)).is_dir()
    a, b = _weights(ref / FINAL_DIR), _weights(tmp_path / "killed" / FINAL_DIR)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # metrics.jsonl of the resumed run is the uninterrupted one (bar wall-clock throughput).
    clock = ("samples_per_s", "samples_per_cpu_s")
    strip = [{k: v for k, v in rec.items() if k not in clock} for rec in _metrics(ref)]
    again = [{k: v for k, v in rec.items() if k not in clock} for rec in _metrics(tmp_path / "killed")]
    assert strip == again


_KILLED_SCRIPT = """
import sys
from rosa.train import TrainConfig, train

train(TrainConfig(data=(sys.argv[1],), out=sys.argv[2], epochs=2, batch_size=8, val_fraction=0.125,
                  save_every_steps=2, progress=False))
"""


def test_a_run_resumes_without_epoch_checkpoints_and_leaves_only_final(datasets_dir, tmp_path):
    # Killed with epoch checkpoints on, resumed with them off (what `rosa demo` does unless --keep-checkpoints):
    # the resume state alone carries the run, and once it ends only final/ is left.
    script = tmp_path / "killed.py"
    script.write_text(textwrap.dedent(_KILLED_SCRIPT))
    run = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO / "src"), **{CRASH_ENV: "3"})
    r = subprocess.run(
        [sys.executable, str(script), str(datasets_dir / "actions"), str(run)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == -9, r.stderr[-2000:]
    assert (run / RESUME_DIR / "trainer_state.json").is_file()
    cfg = TrainConfig(
        data=(str(datasets_dir / "actions"),),
        out=str(run),
        epochs=2,
        batch_size=8,
        val_fraction=0.125,
        save_every_steps=2,
        save_epoch_checkpoints=False,
        progress=False,
    )
    train(cfg)
    assert (run / FINAL_DIR / "model.safetensors").is_file()
    assert not (run / RESUME_DIR).exists()
    assert not list(run.glob("checkpoint-epoch-*"))


# --------------------------------------------------------------------------- 2-process DDP (gloo, CPU)
_DDP_SCRIPT = """
import sys
import torch
from safetensors.torch import save_file
import rosa.train.loop as loop
from rosa.train import TrainConfig, train

out = sys.argv[1]
orig = loop.save_checkpoint

def save_and_dump(acc, path, adapter, model, processor, run):
    sd = {k: v.detach().clone().contiguous() for k, v in acc.unwrap_model(model).state_dict().items()}
    save_file(sd, f"{out}/rank{acc.process_index}.safetensors")
    return orig(acc, path, adapter, model, processor, run)

loop.save_checkpoint = save_and_dump
train(TrainConfig(data=(sys.argv[2],), states=(sys.argv[3],), out=out + "/run", max_steps=4, batch_size=4,
                  save_every_steps=2, log_every_steps=1, val_fraction=0.125, progress=False))
"""


def test_two_process_gloo_ddp_ranks_agree(datasets_dir, tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(_DDP_SCRIPT))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    r = subprocess.run(
        [*torchrun, str(script), str(tmp_path), str(datasets_dir / "actions"), str(datasets_dir / "states")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    w0, w1 = load_file(str(tmp_path / "rank0.safetensors")), load_file(str(tmp_path / "rank1.safetensors"))
    assert w0.keys() == w1.keys()
    assert all(torch.equal(w0[k], w1[k]) for k in w0)
    tc = json.loads((tmp_path / "run" / "train_config.json").read_text())
    assert tc["resolved"]["num_processes"] == 2 and tc["resolved"]["global_batch_size"] == 8
    from rosa.model import load_model

    final = load_model(tmp_path / "run" / FINAL_DIR)[0].state_dict()
    assert final.keys() == w0.keys()
    assert all(torch.equal(final[k], w0[k]) for k in final)


# --------------------------------------------------------------------------- the ratio, exactly
def test_on_the_fly_ratio_is_exact_and_redrawn_per_epoch(datasets_dir):
    d = datasets_dir
    td = prepare_data((str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=0)
    n_a = len(td.train_actions)
    k = n_state_samples(n_a, 0.25)
    draws = []
    for e in range(3):
        idx = td.epoch_indices(e)
        s = idx[td.table.is_state[idx]]
        assert len(s) == k and len(idx) == n_a + k
        assert len(set(s.tolist())) == k  # no repeats
        assert set(s.tolist()) <= set(td.train_states_pool.tolist())
        draws.append(sorted(s.tolist()))
    assert draws[0] != draws[1]  # re-drawn
    fixed = prepare_data((str(d / "actions"),), (str(d / "states"),), 0.25, False, 0.125, seed=0)
    assert sorted(fixed.epoch_states(0).tolist()) == sorted(fixed.epoch_states(2).tolist())
    # Deterministic from the seed.
    again = prepare_data((str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=0)
    assert np.array_equal(again.epoch_indices(1), td.epoch_indices(1))


def test_premixed_ratio_is_kept_exactly_and_split_by_episode(datasets_dir):
    d = datasets_dir
    td = prepare_data((str(d / "mixed"),), (), 0.25, True, 0.125, seed=0)
    assert not td.on_the_fly and td.ratio == 0.25
    n_a = len(td.train_actions)
    assert len(td.epoch_states(0)) == n_state_samples(n_a, 0.25)
    assert len(td.epoch_states(0)) + len(td.val_states) == n_state_samples(64, 0.25)
    keys = td.table.episode_keys
    train_eps = {keys[i] for i in td.train_actions}
    val_eps = {keys[i] for i in td.val_actions}
    assert val_eps and not (train_eps & val_eps)
    assert len(td.val_actions) == 8  # 2 of 16 episodes of 4 keyframes


def test_a_state_pool_too_small_for_the_ratio_is_refused_before_training(datasets_dir):
    d = datasets_dir
    # 1:1 of 56 training actions needs 56 states per epoch; the pool's training split has 40 of its 48 (whole episodes validate).
    with pytest.raises(
        ValueError, match=r"ratio 1.0 of 56 training action samples needs 56 .* holds only 40 \(of 48"
    ):
        prepare_data((str(d / "actions"),), (str(d / "states"),), 1.0, True, 0.125, seed=0)
    assert (
        len(
            prepare_data((str(d / "actions"),), (str(d / "states"),), 0.7, True, 0.125, seed=0).epoch_states(
                0
            )
        )
        == 39
    )


def test_states_with_a_mixed_dataset_is_refused(datasets_dir):
    d = datasets_dir
    with pytest.raises(ValueError, match="already holds"):
        prepare_data((str(d / "mixed"),), (str(d / "states"),), 0.25, True, 0.1, seed=0)


# --------------------------------------------------------------------------- Image-BC through the same loop
def test_imagebc_trains_through_the_same_trainer(datasets_dir, tmp_path):
    from rosa.policy import ImageBCPolicy, load_policy

    run = train(_cfg(datasets_dir, tmp_path / "bc", model="imagebc", preset="imagebc", epochs=1, states=()))
    val = [r for r in _metrics(run) if r.get("event") == "val"]
    assert "action/pos_err_m" in val[-1] and "action/token_acc" not in val[-1]
    pol = load_policy(run)
    assert isinstance(pol, ImageBCPolicy)
    assert pol.predict(_samples(1, "action", 5)[0].image, "pick up the red cube").shape == (7,)


# --------------------------------------------------------------------------- CLI and LoRA
def test_cli_reports_bad_input_without_a_traceback(tmp_path, trained_run):
    from typer.testing import CliRunner

    from rosa.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "run")])
    assert r.exit_code == 2 and "not a rosa dataset" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--ratio", "2"])
    assert r.exit_code == 2 and "ratio" in r.output
    r = runner.invoke(app, ["plot", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "metrics.jsonl" in r.output
    r = runner.invoke(app, ["plot", str(trained_run), "--out", str(tmp_path / "c.png")])
    assert r.exit_code == 0 and (tmp_path / "c.png").is_file()


def test_lora_run_saves_a_merged_policy(datasets_dir, tmp_path):
    from rosa.policy import load_policy

    run = train(_cfg(datasets_dir, tmp_path / "lora", lora=True, max_steps=2, states=()))
    tc = json.loads((run / "train_config.json").read_text())
    info = tc["resolved"]["model"]
    assert info["trainable_parameters"] < info["parameters"]
    assert load_policy(run).predict(_samples(1, "action", 4)[0].image, "pick up the red cube").shape == (7,)


def test_metric_sums_survive_the_cross_process_vector():
    from rosa.train.metrics import KindAccumulator

    a = KindAccumulator()
    a.add_predictions(
        np.array([[0.1, 0.2, 0.3, 0.0, 0.0, 3.1, 1.0]]), np.array([[0.1, 0.2, 0.4, 0.0, 0.0, -3.1, 0.0]])
    )
    a.tf_pos_err, a.n_tf, a.tok_correct, a.tok_total = 0.5, 1, 3, 8
    b = KindAccumulator.from_vector(a.as_vector())
    assert b.result() == a.result()
    r = a.result()
    assert r["pos_err_m"] == pytest.approx(0.1) and r["gripper_acc"] == 0.0
    assert r["mae_yaw_deg"] == pytest.approx(np.degrees(2 * np.pi - 6.2))  # circular difference


def test_vision_lr_scale_gives_the_tower_its_own_lr(tmp_path):
    from rosa.model import build_vla, get_preset
    from rosa.train.optim import build_optimizer
    from tests.model.helpers import bounds

    model, _ = build_vla(get_preset("xs"), bounds(), ["pick up the red cube"])
    cfg = TrainConfig(data=(str(tmp_path),), out=str(tmp_path / "r"), vision_lr_scale=0.1)
    opt = build_optimizer(model, 1e-3, cfg)
    tower = {id(p) for p in model.model.vision_tower.parameters()}
    lrs = {(id(p) in tower): g["lr"] for g in opt.param_groups for p in g["params"]}
    assert lrs == {True: pytest.approx(1e-4), False: pytest.approx(1e-3)}
    n_opt = sum(len(g["params"]) for g in opt.param_groups)
    assert n_opt == sum(1 for p in model.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="vision_lr_scale"):
        TrainConfig(data=(str(tmp_path),), out=str(tmp_path / "r"), vision_lr_scale=0.0)
    with pytest.raises(ValueError, match="freeze_vision for model 'imagebc'"):
        TrainConfig(data=(str(tmp_path),), out="r", model="imagebc", extra={"freeze_vision": True})


def test_vision_dropout_perturbs_the_image_tokens_only_while_training(tmp_path):
    from rosa.model import build_vla, get_preset
    from rosa.train.adapters import ModelAdapter
    from tests.model.helpers import bounds

    torch.manual_seed(0)
    model, _ = build_vla(get_preset("xs"), bounds(), ["pick up the red cube"])
    proj = model.model.multi_modal_projector
    x = torch.randn(2, 4, proj.linear_1.in_features)
    clean = proj(x)
    ModelAdapter.add_vision_dropout(model, 0.5)
    proj.train()
    a, b = proj(x), proj(x)
    assert not torch.equal(a, b)  # a fresh mask per forward pass
    zeroed = (a == 0) & (clean != 0)
    assert (
        0.3 < zeroed.float().mean() < 0.7
    )  # about half the features dropped, the rest scaled by 1 / (1 - p)
    torch.testing.assert_close(a[~zeroed], 2 * clean[~zeroed])
    proj.eval()
    torch.testing.assert_close(proj(x), clean)  # validation and the saved policy see the plain projector
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="vision_dropout"):
            TrainConfig(data=(str(tmp_path),), out="r", vision_dropout=bad)
    with pytest.raises(ValueError, match="vision_dropout"):
        TrainConfig(data=(str(tmp_path),), out="r", model="imagebc", preset="imagebc", vision_dropout=0.1)


def test_ratio_has_one_spelling_so_run_keys_match(tmp_path):
    import dataclasses

    a = TrainConfig(data=(str(tmp_path),), out="r", ratio=0)
    b = TrainConfig(data=(str(tmp_path),), out="r", ratio=0.0)
    assert json.dumps(dataclasses.asdict(a)) == json.dumps(dataclasses.asdict(b))


def test_arms_on_the_same_demos_share_bounds_whatever_states_they_add(datasets_dir):
    d = datasets_dir
    alone = prepare_data((str(d / "actions"),), (), 0.0, True, 0.125, seed=0)
    rosa = prepare_data((str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=1)
    shuffled = prepare_data(
        (str(d / "actions"),), (str(d / "states"),), 0.5, True, 0.125, seed=2, shuffle_state_labels=True
    )
    assert alone.bounds.low == rosa.bounds.low == shuffled.bounds.low
    assert alone.bounds.high == rosa.bounds.high == shuffled.bounds.high
    # The margin is the one states are drawn with: 2 cm beyond the actions' own range.
    targets = alone.table.targets[~alone.table.is_state]
    assert np.isclose(alone.bounds.low[0], targets[:, 0].min() - FEASIBLE_MARGIN[0], atol=1e-6)
    # The legacy mode refits on states too, and then ROSA's bins differ from the baseline's.
    legacy = prepare_data(
        (str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=1, bounds="all"
    )
    assert legacy.bounds.low != rosa.bounds.low or legacy.bounds.high != rosa.bounds.high
    with pytest.raises(ValueError, match="bounds: expected one of"):
        prepare_data((str(d / "actions"),), (), 0.0, True, 0.125, seed=0, bounds="wide")


def test_bounds_from_other_datasets_give_one_set_of_bins_across_demo_draws(datasets_dir, tmp_path):
    d = datasets_dir
    other = tmp_path / "wider"
    wide = _samples(16, "action", 7)
    for sm in wide:  # another seed's demos reach further along x
        sm.target[0] += 0.3
    write_dataset(wide, other)
    ref = (str(d / "actions"), str(other))
    own = prepare_data((str(d / "actions"),), (), 0.0, True, 0.125, seed=0, bounds_from=ref)
    theirs = prepare_data((str(other),), (str(d / "states"),), 0.25, True, 0.125, seed=1, bounds_from=ref)
    assert own.bounds.low == theirs.bounds.low and own.bounds.high == theirs.bounds.high
    plain = prepare_data((str(d / "actions"),), (), 0.0, True, 0.125, seed=0)
    assert own.bounds.high[0] > plain.bounds.high[0] + 0.25  # the wider draw widened x for both
    assert "widened by" in own.bounds.source and str(other) in own.bounds.source
    # Reference datasets that leave out this run's own demos cannot tokenize them: refused, not clipped.
    with pytest.raises(ValueError, match="outside the range"):
        prepare_data((str(other),), (), 0.0, True, 0.125, seed=0, bounds_from=(str(d / "actions"),))
    with pytest.raises(ValueError, match="bounds_from"):
        TrainConfig(data=(str(d / "actions"),), out="x", bounds="all", bounds_from=ref)


def test_shuffled_state_labels_permute_only_the_training_states(datasets_dir):
    d = datasets_dir
    plain = prepare_data((str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=0)
    shuf = prepare_data(
        (str(d / "actions"),), (str(d / "states"),), 0.25, True, 0.125, seed=0, shuffle_state_labels=True
    )
    tr = plain.train_states_pool
    assert np.array_equal(tr, shuf.train_states_pool)
    a, b = plain.table.targets[tr], shuf.table.targets[tr]
    assert not np.array_equal(a, b)  # the labels moved ...
    assert np.array_equal(np.sort(a, axis=0), np.sort(b, axis=0))  # ... among themselves
    for rows in (plain.val_states, plain.train_actions, plain.val_actions):  # everything else is untouched
        assert np.array_equal(plain.table.targets[rows], shuf.table.targets[rows])
    assert torch.equal(plain.table.images, shuf.table.images)
    assert shuf.provenance["shuffled_state_labels"] > 0.9 * len(tr)
    with pytest.raises(ValueError, match="shuffle_state_labels"):
        TrainConfig(data=(str(d / "actions"),), out="x", ratio=0.0, shuffle_state_labels=True)


# --------------------------------------------------------------------------- states only, the TCP-heatmap option
def _state_camera() -> dict:
    # x in [0.2, 0.6] spans the columns, y the rows (the squares of _samples sit about there), at depth 1.
    s = SIZE / 0.4
    return {"matrix": [[s, 0, 0, -0.2 * s], [0, s, 0, -0.2 * s], [0, 0, 0, 1.0]], "image_size": SIZE}


def test_states_alone_train_and_the_heatmap_label_needs_a_fovea_and_a_camera(tmp_path):
    from rosa.policy import load_policy
    from rosa.train.data import tcp_pixel_labels

    with_cam, no_cam = tmp_path / "states_cam", tmp_path / "states"
    write_dataset(_samples(32, "state", 4), with_cam, meta={"camera": _state_camera()})
    write_dataset(_samples(32, "state", 4), no_cam)
    data = prepare_data((str(with_cam),), (), 0.25, True, 0.0, 0)
    assert len(data.train_actions) == 0 and len(data.epoch_indices(0)) == 32
    uv, valid = tcp_pixel_labels(data)
    assert valid.all() and np.abs(uv).max() <= 1.0
    assert not tcp_pixel_labels(prepare_data((str(no_cam),), (), 0.25, True, 0.0, 0))[1].any()
    fovea = {"fovea": {"tokens": 2, "resolution": 8, "channels": [8, 8], "input_size": SIZE}}
    kw = dict(states=(), val_fraction=0.0, epochs=1, model="imagebc", preset="imagebc")
    run = train(
        _cfg(tmp_path, tmp_path / "bc", data=(str(with_cam),), tcp_heatmap_weight=1.0, extra=fovea, **kw)
    )
    pol = load_policy(run)
    assert pol.predict(_samples(1, "state", 9)[0].image, STATE_INSTRUCTION).shape == (7,)
    with pytest.raises(ValueError, match="no training sample has a TCP pixel"):
        train(
            _cfg(tmp_path, tmp_path / "nocam", data=(str(no_cam),), tcp_heatmap_weight=1.0, extra=fovea, **kw)
        )
    with pytest.raises(ValueError, match="one tower with a fovea"):
        train(_cfg(tmp_path, tmp_path / "nofovea", data=(str(with_cam),), tcp_heatmap_weight=1.0, **kw))


def test_init_with_a_fovea_option_adds_the_branch_to_the_checkpoints_tower(datasets_dir, tmp_path):
    from rosa.model import build_vla, get_preset, load_vla, save_vla
    from rosa.policy import load_policy
    from rosa.train.data import load_table

    t = load_table((str(datasets_dir / "actions"),))
    model, processor = build_vla(
        get_preset("xs"),
        prepare_data((str(datasets_dir / "actions"),), (), 0.25, True, 0.0, 0).bounds,
        t.instructions,
    )
    save_vla(model, processor, tmp_path / "init")
    fovea = {"fovea": {"tokens": 2, "resolution": 8, "channels": [8, 8], "input_size": 64}}
    run = train(
        _cfg(datasets_dir, tmp_path / "run", states=(), init=str(tmp_path / "init"), max_steps=2, extra=fovea)
    )
    tuned, proc = load_vla(run / FINAL_DIR)
    assert tuned.config.vision_config.fovea_tokens == 2 and proc.num_image_tokens == 34
    assert proc.image.size == 64 and proc.model_config["fovea"]["tokens"] == 2
    old = _weights(tmp_path / "init")
    new = _weights(run / FINAL_DIR)
    assert set(new) - set(old) and all(".fovea_" in k for k in set(new) - set(old))
    assert load_policy(run).predict(_samples(1, "action", 5)[0].image, "pick up the red cube").shape == (7,)


def test_a_split_that_holds_out_a_whole_task_warns(tmp_path):
    import warnings
    from dataclasses import replace

    # One demo per task, as in a one-shot study: the episode split can only hold out whole tasks.
    one_each = [replace(s, task=f"task{s.episode}") for s in _samples(12, "action", 0)]
    write_dataset(one_each, tmp_path / "one_each")
    with pytest.warns(UserWarning, match=r"every demo of task\(s\) task\d is held out"):
        td = prepare_data((str(tmp_path / "one_each"),), (), 0.0, True, 0.34, seed=0)
    assert len(td.train_actions) == 8
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert (
            len(prepare_data((str(tmp_path / "one_each"),), (), 0.0, True, 0.0, seed=0).train_actions) == 12
        )
