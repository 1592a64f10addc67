"""CLI commands: ``rosa tasks``, ``rosa sim render`` and ``rosa sim expert``."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import app, fail, sim_app


@app.command("tasks")
def tasks_cmd() -> None:
    """List benchmark tasks (variations, held-out variants) and the state-collection scenes."""
    from rich.console import Console
    from rich.table import Table

    from rosa.sim import list_tasks, list_variants

    table = Table(title="rosa benchmark tasks")
    table.add_column("task")
    table.add_column("gym id")
    table.add_column("variations")
    table.add_column("held-out variants (split=unseen)")
    from rosa.sim import gym_id

    variants = list_variants()
    for name, vars_ in list_tasks().items():
        table.add_row(name, gym_id(name), ", ".join(vars_), ", ".join(variants.get(name, [])) or "-")
    Console().print(table)
    scenes = Table(title="irrelevant scenes for robot-state collection (not evaluable)")
    scenes.add_column("scene")
    scenes.add_column("variations")
    for name, vars_ in list_tasks("scene").items():
        scenes.add_row(name, ", ".join(vars_))
    Console().print(scenes)


def _make(task: str, size: int, variation: str | None, split: str, variant: str | None):
    from rosa.sim import make_env

    try:
        return make_env(task, variation=variation, image_size=size, split=split, variant=variant)
    except (KeyError, ValueError) as e:
        fail(str(e.args[0]) if e.args else str(e))


@sim_app.command("render")
def render_cmd(
    task: str = typer.Option(..., "--task", help="Task or scene name (see `rosa tasks`)."),
    seed: int = typer.Option(0, "--seed", min=0, max=2147483647),
    size: int = typer.Option(224, "--size", help="Square image size, 96..336.", min=96, max=336),
    out: Path = typer.Option(Path("render.png"), "--out", help="PNG to write."),
    variation: str = typer.Option(None, "--variation"),
    split: str = typer.Option("train", "--split", help="train | unseen"),
    variant: str = typer.Option(None, "--variant"),
    camera: str = typer.Option("front", "--camera", help="front | overhead | wrist"),
) -> None:
    """Render the first observation of an episode to a PNG."""
    import io

    from PIL import Image

    from rosa.atomic import atomic_write_bytes

    env = _make(task, size, variation, split, variant)
    try:
        _, info = env.reset(seed=seed)
        img = env.render(camera=camera)
    except (KeyError, ValueError) as e:
        fail(str(e.args[0]) if e.args else str(e))
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    env.close()
    typer.echo(f"wrote {out} ({size}x{size}, {info['variation']}, {info['instruction']!r})")


@sim_app.command("expert")
def expert_cmd(
    task: str = typer.Option(..., "--task"),
    episodes: int = typer.Option(10, "--episodes", min=1),
    seed: int = typer.Option(
        0, "--seed", help="First seed; episodes use seed, seed+1, ...", min=0, max=2147483647
    ),
    size: int = typer.Option(128, "--size", min=96, max=336),
    variation: str = typer.Option(None, "--variation"),
    split: str = typer.Option("train", "--split"),
    variant: str = typer.Option(None, "--variant"),
    video: Path = typer.Option(None, "--video", help="MP4 of every control step (front view)."),
) -> None:
    """Run the scripted expert and print its success rate."""
    from tqdm import tqdm

    env = _make(task, size, variation, split, variant)
    if not env.task_cls.evaluable:
        fail(f"{task!r} is a state-collection scene: it has no expert")
    if video is not None:
        env.record_dense = env.dense_images = True
    frames = []
    ok = 0
    invalid: dict[str, int] = {}
    for ep in tqdm(range(episodes), desc=f"expert {task}"):
        obs, info = env.reset(seed=seed + ep)
        if video is not None:
            frames.append(obs["image"])
        ex = env.expert()
        while (a := ex.next_action(env)) is not None:
            obs, _, term, trunc, info = env.step(a)
            if video is not None:
                frames += [f["image"] for f in info["trajectory"]]
            if info["invalid"]:
                invalid[info["invalid"]] = invalid.get(info["invalid"], 0) + 1
            if term or trunc:
                break
        ok += bool(info["success"])
    env.close()
    typer.echo(
        f"{task}: expert success {ok}/{episodes} = {100 * ok / episodes:.1f}%  invalid moves: {invalid or 'none'}"
    )
    if video is not None:
        import imageio.v2 as imageio

        video.parent.mkdir(parents=True, exist_ok=True)
        tmp = video.with_name(f".{video.name}.tmp.mp4")
        imageio.mimwrite(tmp, frames, fps=25, macro_block_size=1)
        tmp.replace(video)
        typer.echo(f"wrote {video} ({len(frames)} frames)")
