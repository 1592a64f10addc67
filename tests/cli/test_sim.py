"""rosa.cli.sim on both benchmarks: `rosa sim render` draws each env's own camera by default and names the valid
ones for a wrong name; `rosa sim expert` runs Meta-World's dense scripted experts as well as the tabletop's."""

from __future__ import annotations

from typer.testing import CliRunner

from rosa.cli import app
from tests.optional import needs_metaworld

runner = CliRunner()


@needs_metaworld
def test_render_uses_the_envs_own_camera_and_names_the_valid_ones(tmp_path) -> None:
    out = tmp_path / "scene.png"
    r = runner.invoke(app, ["sim", "render", "--task", "mw_reach", "--image-size", "96", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 0
    r = runner.invoke(app, ["sim", "render", "--task", "mw_reach", "--camera", "front", "--out", str(out)])
    assert r.exit_code != 0 and "Traceback" not in r.output
    assert "'front'" in r.output and "corner2" in r.output


def test_render_of_the_tabletop_defaults_to_its_front_camera(tmp_path) -> None:
    out = tmp_path / "scene.png"
    r = runner.invoke(
        app, ["sim", "render", "--task", "open_drawer", "--image-size", "96", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 0
    r = runner.invoke(app, ["sim", "render", "--task", "open_drawer", "--camera", "nope", "--out", str(out)])
    assert r.exit_code != 0 and "Traceback" not in r.output and "overhead" in r.output


@needs_metaworld
def test_expert_runs_meta_worlds_dense_expert(tmp_path) -> None:
    video = tmp_path / "reach.mp4"
    r = runner.invoke(
        app,
        [
            "sim",
            "expert",
            "--task",
            "mw_reach",
            "--episodes",
            "1",
            "--image-size",
            "96",
            "--video",
            str(video),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "mw_reach: expert success 1/1" in r.output
    assert video.stat().st_size > 0
