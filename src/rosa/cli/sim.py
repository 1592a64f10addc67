"""CLI commands of the simulator group: ``rosa sim render`` and ``rosa sim expert``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import typer

from rosa.cli.app import example, fail, sim_app
from rosa.cli.cleanup import cleans_up
from rosa.cli.options import Fields, Flag, config_options


@dataclass(frozen=True)
class SceneOptions:
    """The scene options `rosa sim render` and `rosa sim expert` share: which episode of which task to set up."""

    task: str
    """Task or scene name (see `rosa tasks`)."""
    seed: int = field(default=0, metadata={"range": (0, 2_147_483_647)})
    """Scene seed."""
    image_size: int = field(default=128, metadata={"range": (96, 336)})
    """Square image size, 96..336."""
    variation: str | None = None
    """The task's set-up (which objects, colours or target; `rosa tasks` lists them), e.g. banana_bowl for
    pick_place (default: a random one per episode)."""
    split: str = "train"
    """train (the training variations) or unseen (held-out variants the training demos never show)."""
    variant: str | None = None
    """With --split unseen: the held-out variant, e.g. unseen_object for pick_place (default: a random one per
    episode; `rosa tasks` lists them)."""


_SIZE_ALIAS = {"--size": None}  # the older spelling of --image-size


def _make(scene: SceneOptions):
    from rosa.sim import make_env

    try:
        return make_env(
            scene.task,
            variation=scene.variation,
            image_size=scene.image_size,
            split=scene.split,
            variant=scene.variant,
        )
    except (KeyError, ValueError) as e:
        fail(str(e.args[0]) if e.args else str(e))


@sim_app.command(
    "render",
    epilog=example(
        "rosa sim render --task pick_place --variation banana_bowl --out scene.png",
        "rosa sim render --task pick_place --split unseen --variant unseen_object --camera overhead",
    ),
)
@cleans_up("out")
@config_options(SceneOptions, param="scene", flags={"image_size": Flag(default=224, aliases=_SIZE_ALIAS)})
def render_cmd(
    scene: Fields,
    out: Path = typer.Option(Path("render.png"), "--out", help="PNG to write."),
    camera: str = typer.Option(
        None,
        "--camera",
        help="Camera (default: the one policies see: front on the tabletop, corner2 on Meta-World); the tabletop "
        "has front | overhead | wrist.",
    ),
) -> None:
    """Render the first observation of an episode to a PNG."""
    import io

    from PIL import Image

    from rosa.atomic import atomic_write_bytes

    where = SceneOptions(**scene.values)
    size = where.image_size
    env = _make(where)
    try:
        _, info = env.reset(seed=where.seed)
        img = env.render() if camera is None else env.render(camera=camera)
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
@config_options(
    SceneOptions,
    param="scene",
    flags={
        "task": Flag(help="Benchmark task (see `rosa tasks`)."),
        "seed": Flag(help="First seed; episodes use seed, seed+1, ..."),
        "image_size": Flag(aliases=_SIZE_ALIAS),
    },
)
def expert_cmd(
    scene: Fields,
    episodes: int = typer.Option(10, "--episodes", help="Episodes to run.", min=1, max=1000000),
    video: Path = typer.Option(None, "--video", help="MP4 of every control step (front view)."),
) -> None:
    """Run the scripted expert and print its success rate."""
    from rosa.progress import progress_bar

    where = SceneOptions(**scene.values)
    task, seed = where.task, where.seed
    env = _make(where)
    # Meta-World envs have no task class: every one of their tasks has an expert.
    if not getattr(getattr(env, "task_cls", None), "evaluable", True):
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
        if getattr(ex, "dense", False):  # Meta-World's scripted policies act every control step
            trajectory, success = ex.rollout(env)
            frames += [f["image"] for f in trajectory if "image" in f]
            ok += success
            continue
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
