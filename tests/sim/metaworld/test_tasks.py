"""rosa.sim.metaworld.tasks: ML10's tasks from the package, the excluded ones, the registered Gymnasium ids."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym

from rosa.sim import list_tasks, list_variants
from rosa.sim.metaworld.tasks import (
    EXCLUDED,
    HELD_OUT_VARIANT,
    INSTRUCTIONS,
    left_out,
    ml10_tasks,
    task_name,
    tasks,
)
from tests.optional import needs_metaworld

SIZE = 96


def test_task_names_drop_the_version_and_take_the_prefix() -> None:
    assert task_name("pick-place-v3") == "mw_pick_place"
    assert task_name("button-press-topdown-v3") == "mw_button_press_topdown"


def test_without_the_package_nothing_is_listed_or_registered() -> None:
    # None in sys.modules makes `import metaworld` fail, as on a machine without the optional package.
    code = (
        "import sys; sys.modules['metaworld'] = None\n"
        "import gymnasium as g, rosa.sim, rosa.sim.metaworld as m\n"
        "print(m.available(), m.tasks(), any(k.startswith('mw_') for k in rosa.sim.list_tasks()),"
        " any(i.startswith('rosa/Mw') for i in g.registry))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "{}", "False", "False"]


def test_an_error_names_a_left_out_task_and_why() -> None:
    assert left_out(["mw_reach", "nope"]) == ""
    assert "['mw_lever_pull'] left out" in left_out(["mw_lever_pull", "nope"]) and "95 %" in left_out(
        ["mw_lever_pull"]
    )


@needs_metaworld
def test_the_commands_refuse_a_left_out_task_saying_why() -> None:
    from typer.testing import CliRunner

    from rosa.cli import app

    for args in (["tasks", "mw_sweep_into"], ["collect", "demos", "--tasks", "mw_sweep_into", "--out", "-"]):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2 and "left out of the Meta-World tasks" in r.output, r.output
        assert 'error: "' not in r.output  # the message itself, not a KeyError's quoted repr


@needs_metaworld
def test_tasks_are_ml10s_train_and_test_classes() -> None:
    from metaworld.env_dict import ML10_V3

    ml10 = ml10_tasks()
    assert [t.env_name for t in ml10.values() if not t.held_out] == list(ML10_V3["train"])
    assert [t.env_name for t in ml10.values() if t.held_out] == list(ML10_V3["test"])
    assert all(len(set(t.instructions)) >= 3 for t in ml10.values())
    # Offered: all but the tasks whose keyframe replay falls short (results/metaworld/replay.md).
    offered = tasks()
    assert set(offered) == set(ml10) - EXCLUDED and set(ml10) > EXCLUDED
    bench = list_tasks()
    assert set(offered) <= set(bench) and "pick_place" in bench and not EXCLUDED & set(bench)
    assert not set(offered) & set(list_tasks("tabletop"))
    assert list_variants()["mw_drawer_open"] == [HELD_OUT_VARIANT] and "mw_reach" not in list_variants()


@needs_metaworld
def test_gym_ids_are_registered() -> None:
    assert gym.registry["rosa/MwPush-v0"].kwargs == {"task": "mw_push"}
    assert "rosa/MwLeverPull-v0" not in gym.registry  # left out: its keyframe replay falls short
    env = gym.make("rosa/MwReach-v0", image_size=SIZE)
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (SIZE, SIZE, 3) and info["instruction"] in INSTRUCTIONS["reach-v3"]
    env.close()
