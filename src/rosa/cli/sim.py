"""CLI commands of the simulator group: ``rosa sim render`` and ``rosa sim expert``."""

from __future__ import annotations

from pathlib import Path

import typer

from rosa.cli.app import example, fail, sim_app
from rosa.cli.cleanup import cleans_up


def _make(task: str, size: int, variation: str | None, split: str, variant: str | None):
    from rosa.sim import make_env

    try:
        return make_env(task, variation=variation, image_size=size, split=split, variant=variant)
    except (KeyError, ValueError) as e:
        fail(str(e.args[0]) if e.args else str(e))


_VARIATION_HELP = (
    "The task's set-up (which objects, colours or target; `rosa tasks` lists them), e.g. banana_bowl for "
    "pick_place (default: a random one per episode)."
)
_SPLIT_HELP = "train (the training variations) or unseen (held-out variants the training demos never show)."
_VARIANT_HELP = (
    "With --split unseen: the held-out variant, e.g. unseen_object for pick_place (default: a random one per "
    "episode; `rosa tasks` lists them)."
)


@sim_app.command(
    "render",
    epilog=example(
        "rosa sim render --task pick_place --variation banana_bowl --out scene.png",
        "rosa sim render --task pick_place --split unseen --variant unseen_object --camera overhead",
    ),
)
@cleans_up("out")
def render_cmd(
    task: str = typer.Option(..., "--task", help="Task or scene name (see `rosa tasks`)."),
    seed: int = typer.Option(0, "--seed", help="Scene seed.", min=0, max=2147483647),
    image_size: int = typer.Option(224, "--image-size", help="Square image size, 96..336.", min=96, max=336),
    size: int = typer.Option(None, "--size", hidden=True, min=96, max=336),  # the older spelling
    out: Path = typer.Option(Path("render.png"), "--out", help="PNG to write."),
    variation: str = typer.Option(None, "--variation", help=_VARIATION_HELP),
    split: str = typer.Option("train", "--split", help=_SPLIT_HELP),
    variant: str = typer.Option(None, "--variant", help=_VARIANT_HELP),
    camera: str = typer.Option("front", "--camera", help="front | overhead | wrist"),
) -> None:
    """Render the first observation of an episode to a PNG."""
    import io

    from PIL import Image

    from rosa.atomic import atomic_write_bytes

    size = size or image_size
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


@sim_app.command(
    "expert",
    epilog=example(
        "rosa sim expert --task close_jar --episodes 5",
        "rosa sim expert --task pick_place --split unseen --variant distractors --video expert.mp4",
    ),
)
@cleans_up("video")
def expert_cmd(
    task: str = typer.Option(..., "--task", help="Benchmark task (see `rosa tasks`)."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes to run.", min=1, max=1000000),
    seed: int = typer.Option(
        0, "--seed", help="First seed; episodes use seed, seed+1, ...", min=0, max=2147483647
    ),
    image_size: int = typer.Option(128, "--image-size", help="Square image size, 96..336.", min=96, max=336),
    size: int = typer.Option(None, "--size", hidden=True, min=96, max=336),  # the older spelling
    variation: str = typer.Option(None, "--variation", help=_VARIATION_HELP),
    split: str = typer.Option("train", "--split", help=_SPLIT_HELP),
    variant: str = typer.Option(None, "--variant", help=_VARIANT_HELP),
    video: Path = typer.Option(None, "--video", help="MP4 of every control step (front view)."),
) -> None:
    """Run the scripted expert and print its success rate."""
    from rosa.progress import progress_bar

    env = _make(task, size or image_size, variation, split, variant)
    if not env.task_cls.evaluable:
        fail(f"{task!r} is a state-collection scene: it has no expert")
    if video is not None:
        env.record_dense = env.dense_images = True
    frames = []
    ok = 0
    invalid: dict[str, int] = {}
    for ep in progress_bar(range(episodes), desc=f"expert {task}", unit="episode"):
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
