"""WidowX safety: the safety box must lie inside the arm's reach envelope, the speed caps have a hardware
ceiling, and `rosa run --dry-run` plans without moving anything."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from rosa.cli import app
from rosa.robots import SafetyBox
from rosa.robots.widowx import (
    MAX_TOOL_SPEED,
    REACH_M,
    WidowXConfig,
    check_reach,
    default_safety_box,
)

runner = CliRunner()


def test_default_box_is_inside_the_envelope():
    assert check_reach(default_safety_box()) == default_safety_box()


@pytest.mark.parametrize(
    ("low", "high", "needle"),
    [
        ((-2, -2, -1), (2, 2, 2), "below the table"),
        ((0.1, -0.2, 0.0), (0.92, 0.2, 0.3), "beyond the WX250s reach"),
        ((0.1, -0.6, 0.05), (0.3, 0.6, 0.3), "beyond"),
        ((0.1, -0.1, 0.05), (0.3, 0.1, 0.7), "beyond"),
    ],
)
def test_boxes_outside_the_reach_are_refused(low, high, needle):
    with pytest.raises(ValueError, match=needle):
        check_reach(SafetyBox(low=low, high=high))
    with pytest.raises(ValueError, match="safety_box"):
        WidowXConfig(
            safety_box=SafetyBox(low=low, high=high), home_pose=(*low[:2], max(low[2], 0.0), 0, 0, 0, 1)
        )


def test_a_box_touching_the_reach_sphere_is_accepted():
    r = REACH_M / np.sqrt(3) - 1e-6
    check_reach(SafetyBox(low=(0.0, 0.0, 0.0), high=(r, r, r)))


def test_speed_ceiling():
    WidowXConfig(max_speed=MAX_TOOL_SPEED)
    for bad in (MAX_TOOL_SPEED * 1.01, 50.0, 0.0, -1.0):
        with pytest.raises(ValueError, match="max_speed"):
            WidowXConfig(max_speed=bad)
    with pytest.raises(ValueError, match="max_angular_speed"):
        WidowXConfig(max_angular_speed=10.0)


def test_non_finite_box_is_refused():
    with pytest.raises(ValueError, match="finite"):
        SafetyBox(low=(0.1, 0.1, 0.1), high=(np.inf, np.inf, np.inf))


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--box-low", "-2,-2,-1", "--box-high", "2,2,2"], "--box-low/--box-high"),
        (["--box-high", "0.92,0.2,0.3"], "reach"),
        (["--box-high", "inf,inf,inf"], "--box-high"),
        (["--box-low", "nan,0,0"], "--box-low"),
        (["--max-speed", "50"], "--max-speed"),
        (["--max-speed", "0"], "--max-speed"),
    ],
)
def test_cli_refuses_unsafe_widowx_settings(args, needle):
    for cmd in (
        ["collect", "robot-states", "--robot", "widowx", "--num-samples", "2", "--dry-run"],
        ["run", "--robot", "widowx", "--policy", "nowhere", "--instruction", "pick", "--dry-run"],
    ):
        r = runner.invoke(app, [*cmd, *args])
        assert r.exit_code == 2, r.output
        assert needle in r.output and "Traceback" not in r.output


def test_run_dry_run_on_sim_plans_one_step_and_moves_nothing():
    from rosa.pretrain import BUNDLED_DIR

    ckpt = BUNDLED_DIR / "xs" / "final"
    r = runner.invoke(
        app, ["run", "--robot", "sim", "--policy", str(ckpt), "--dry-run", "--image-size", "96"]
    )
    assert r.exit_code == 0, r.output
    assert "nothing moves" in r.output and "planned step 0" in r.output
    assert "step  1" not in r.output


def test_run_dry_run_on_widowx_needs_no_arm():
    from rosa.pretrain import BUNDLED_DIR

    ckpt = BUNDLED_DIR / "xs" / "final"
    r = runner.invoke(
        app, ["run", "--robot", "widowx", "--policy", str(ckpt), "--instruction", "pick", "--dry-run"]
    )
    assert r.exit_code == 0, r.output
    assert "nothing moves" in r.output and "tool speed cap 0.1 m/s" in r.output
