"""Wrong CLI invocations: each exits 2 with a message naming the flag, never a traceback, and leaves nothing
behind that would block the corrected command."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from rosa.cli import app

runner = CliRunner()

WIDOWX_DRY = ["collect", "robot-states", "--robot", "widowx", "--dry-run", "--num-samples", "2"]
DEMOS = ["collect", "demos", "--tasks", "pick_place"]
STATES = ["collect", "states"]
SERVE = ["serve", "--policy", "nowhere"]
RUN = ["run", "--robot", "sim", "--policy", "nowhere"]
TRAIN = ["train", "--data", "nowhere"]
EVAL = ["eval", "--policy", "nowhere", "--tasks", "pick_place"]

# (name, args, the flag the message must name); "{file}" is replaced by a path to an existing file.
CASES: list[tuple[str, list[str], str]] = [
    ("serve-port-high", [*SERVE, "--port", "99999"], "--port"),
    ("serve-port-zero", [*SERVE, "--port", "0"], "--port"),
    ("serve-port-text", [*SERVE, "--port", "http"], "--port"),
    ("serve-max-batch-zero", [*SERVE, "--max-batch", "0"], "--max-batch"),
    ("serve-max-request-negative", [*SERVE, "--max-request-mb", "-1"], "--max-request-mb"),
    ("serve-max-request-inf", [*SERVE, "--max-request-mb", "inf"], "--max-request-mb"),
    ("serve-batch-wait-nan", [*SERVE, "--batch-wait-ms", "nan"], "--batch-wait-ms"),
    ("serve-max-queue-zero", [*SERVE, "--max-queue", "0"], "--max-queue"),
    ("serve-pixels-tiny", [*SERVE, "--max-image-pixels", "1"], "--max-image-pixels"),
    ("run-max-steps-zero", [*RUN, "--max-steps", "0"], "--max-steps"),
    ("run-image-size", [*RUN, "--image-size", "64"], "--image-size"),
    ("run-seed-negative", [*RUN, "--seed", "-1"], "--seed"),
    ("run-max-tilt", [*RUN, "--max-tilt", "3"], "--max-tilt"),
    ("run-max-speed-high", [*RUN, "--max-speed", "50"], "--max-speed"),
    ("run-box-short", [*RUN, "--box-low", "1,2"], "--box-low"),
    ("robot-states-box-inf", [*WIDOWX_DRY, "--box-high", "inf,inf,inf"], "--box-high"),
    ("robot-states-box-reach", [*WIDOWX_DRY, "--box-low", "-2,-2,-1", "--box-high", "2,2,2"], "--box-low"),
    ("robot-states-p-open", [*WIDOWX_DRY, "--p-open", "1.5"], "--p-open"),
    ("robot-states-num-samples", [*WIDOWX_DRY, "--num-samples", "0"], "--num-samples"),
    ("robot-states-home-every", [*WIDOWX_DRY, "--home-every", "-3"], "--home-every"),
    ("robot-states-out-file", ["collect", "robot-states", "--robot", "sim", "--out", "{file}"], "--out"),
    ("demos-image-size", [*DEMOS, "--out", "{tmp}/d", "--image-size", "64"], "--image-size"),
    ("demos-episodes-zero", [*DEMOS, "--out", "{tmp}/d", "--episodes-per-task", "0"], "--episodes-per-task"),
    ("demos-workers-zero", [*DEMOS, "--out", "{tmp}/d", "--workers", "0"], "--workers"),
    ("demos-augment-span", [*DEMOS, "--out", "{tmp}/d", "--augment-span", "2"], "--augment-span"),
    ("demos-augment-every", [*DEMOS, "--out", "{tmp}/d", "--augment-every", "-1"], "--augment-every"),
    ("demos-out-file", [*DEMOS, "--out", "{file}"], "--out"),
    ("demos-out-under-file", [*DEMOS, "--out", "{file}/sub"], "--out"),
    ("states-image-size", [*STATES, "--out", "{tmp}/s", "--image-size", "1000"], "--image-size"),
    ("states-num-scenes", [*STATES, "--out", "{tmp}/s", "--num-scenes", "0"], "--num-scenes"),
    ("states-samples", [*STATES, "--out", "{tmp}/s", "--samples-per-scene", "-5"], "--samples-per-scene"),
    ("train-out-file", [*TRAIN, "--out", "{file}"], "--out"),
    ("train-epochs-zero", [*TRAIN, "--out", "{tmp}/r", "--epochs", "0"], "--epochs"),
    ("train-batch-zero", [*TRAIN, "--out", "{tmp}/r", "--batch-size", "0"], "--batch-size"),
    ("train-lr-negative", [*TRAIN, "--out", "{tmp}/r", "--lr", "-1"], "--lr"),
    ("train-lr-nan", [*TRAIN, "--out", "{tmp}/r", "--lr", "nan"], "--lr"),
    ("train-val-fraction", [*TRAIN, "--out", "{tmp}/r", "--val-fraction", "1.5"], "--val-fraction"),
    ("train-warmup", [*TRAIN, "--out", "{tmp}/r", "--warmup-ratio", "2"], "--warmup-ratio"),
    ("train-vision-dropout", [*TRAIN, "--out", "{tmp}/r", "--vision-dropout", "1"], "--vision-dropout"),
    ("train-ratio-inf", [*TRAIN, "--out", "{tmp}/r", "--ratio", "inf"], "--ratio"),
    (
        "train-save-every-steps-zero",
        [*TRAIN, "--out", "{tmp}/r", "--save-every-steps", "0"],
        "--save-every-steps",
    ),
    ("train-max-steps-negative", [*TRAIN, "--out", "{tmp}/r", "--max-steps", "-1"], "--max-steps"),
    # The older spellings, still accepted, are checked as their options are.
    ("train-save-every-alias-zero", [*TRAIN, "--out", "{tmp}/r", "--save-every", "0"], "--save-every"),
    ("train-steps-alias-negative", [*TRAIN, "--out", "{tmp}/r", "--steps", "-1"], "--steps"),
    ("train-grad-accum", [*TRAIN, "--out", "{tmp}/r", "--grad-accum", "0"], "--grad-accum"),
    ("eval-episodes-zero", [*EVAL, "--episodes", "0"], "--episodes"),
    ("eval-workers-zero", [*EVAL, "--workers", "0"], "--workers"),
    ("eval-repeats-zero", [*EVAL, "--repeats", "0"], "--repeats"),
    ("eval-out-file", [*EVAL, "--out", "{file}"], "--out"),
    (
        "mix-ratio-negative",
        ["data", "mix", "--actions", "a", "--states", "s", "--out", "{tmp}/m", "--ratio", "-1"],
        "--ratio",
    ),
    ("export-llava-bins", ["data", "export-llava", "x", "--out", "{tmp}/l", "--bins", "1"], "--bins"),
    ("export-lerobot-fps", ["data", "export-lerobot", "x", "--out", "{tmp}/e", "--fps", "0"], "--fps"),
    ("export-lerobot-crf", ["data", "export-lerobot", "x", "--out", "{tmp}/e", "--crf", "99"], "--crf"),
    ("sim-render-image-size", ["sim", "render", "--image-size", "10"], "--image-size"),
    ("sim-render-size-alias", ["sim", "render", "--size", "10"], "--size"),
    ("pretrain-scenes-zero", ["pretrain", "--out", "{tmp}/p", "--scenes", "0"], "--scenes"),
    ("pretrain-lr-nan", ["pretrain", "--out", "{tmp}/p", "--lr", "nan"], "--lr"),
    ("demo-image-size", ["demo", "--out", "{tmp}/o", "--image-size", "64"], "--image-size"),
    ("demo-ratio-inf", ["demo", "--out", "{tmp}/o", "--ratio", "inf"], "--ratio"),
]


def test_table_is_large_enough():
    assert len(CASES) >= 30


@pytest.mark.parametrize(("name", "args", "flag"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_naming_the_flag(tmp_path, name, args, flag):
    afile = tmp_path / "afile"
    afile.write_text("x")
    argv = [a.replace("{file}", str(afile)).replace("{tmp}", str(tmp_path)) for a in args]
    r = runner.invoke(app, argv)
    out = r.output
    assert r.exit_code == 2, out
    assert "Traceback" not in out and not isinstance(r.exception, (TypeError, AttributeError, RuntimeError))
    assert flag in out.replace("\n", " ").replace("│", " ") or flag.lstrip("-") in out, out
    # A refused command leaves nothing behind (only the file the case made itself).
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"], name


def test_refused_collection_does_not_block_the_corrected_command(tmp_path):
    """The rejected --image-size used to leave collection.json, and the corrected command was refused."""
    out = tmp_path / "demos"
    r = runner.invoke(app, [*DEMOS, "--out", str(out), "--image-size", "64"])
    assert r.exit_code == 2 and not out.exists()


def test_failed_plan_without_finished_units_is_replaced(tmp_path):
    from rosa.data.store import PLAN_FILE, ShardedWriter

    ShardedWriter(tmp_path / "c", {"a": 1}, 2)  # a collection that failed before its first unit
    assert (tmp_path / "c" / PLAN_FILE).is_file()
    w = ShardedWriter(tmp_path / "c", {"a": 2}, 3)  # the corrected command takes it over
    assert w.n_units == 3
