"""CLI command: ``rosa tasks``, the benchmark's tasks, their variations and the state-collection scenes."""

from __future__ import annotations

import shutil
import textwrap

import typer

from rosa.cli.app import app, example, fail

# Longer variation lists are summarised in the overview (push_buttons has 40); `rosa tasks NAME` lists them all.
MAX_LISTED = 8


def _wrap(text: str, indent: int = 0) -> str:
    """``text`` wrapped at the terminal's width, never inside a name (task and variation names are copied into
    flags)."""
    pad = " " * indent
    width = max(shutil.get_terminal_size().columns - 1, 40)
    return textwrap.fill(
        text,
        width,
        initial_indent=pad,
        subsequent_indent=pad + "  ",
        break_long_words=False,
        break_on_hyphens=False,
    )


def _listed(label: str, items: list[str], indent: int) -> str:
    return _wrap(f"{label}: {', '.join(items) if items else '-'}", indent)


@app.command("tasks", epilog=example("rosa tasks", "rosa tasks push_buttons"))
def tasks_cmd(
    name: str = typer.Argument(None, help="A task or scene: list all of its variations and variants."),
) -> None:
    """List benchmark tasks (variations, held-out variants) and the state-collection scenes.

    A variation (--variation) is one of a task's training set-ups (which objects, colours or target); a held-out
    variant (--split unseen --variant) is one its training demos never show."""
    from rosa.sim import gym_id, list_tasks, list_variants, metaworld

    tasks, scenes, variants = list_tasks(), list_tasks("scene"), list_variants()
    if name is not None:
        if name not in tasks and name not in scenes:
            fail(
                f"unknown task {name!r}; valid tasks: {sorted(tasks)}; state-collection scenes: {sorted(scenes)}"
                + metaworld.left_out([name])
            )
        if name in tasks:
            typer.echo(f"{name}  {gym_id(name)}")
            typer.echo(_listed(f"{len(tasks[name])} variations (--variation)", tasks[name], 2))
            typer.echo(_listed("held-out variants (--split unseen --variant)", variants.get(name, []), 2))
        else:
            typer.echo(f"{name}  (state-collection scene: no expert, not evaluable)")
            typer.echo(_listed("variations (--variation)", scenes[name], 2))
        return
    # Plain lines rather than a table: a table squeezed into 80 columns cut exactly the names a user copies.
    typer.echo(_wrap("Benchmark tasks (--task NAME; in Python, gymnasium.make(ID)):"))
    width = max(len(n) for n in tasks)
    for task, vars_ in tasks.items():
        typer.echo(f"  {task:<{width}}  {gym_id(task)}")
        if len(vars_) > MAX_LISTED:
            shown = [*vars_[:4], f"... (rosa tasks {task} lists all)"]
            typer.echo(_listed(f"{len(vars_)} variations (--variation)", shown, 4))
        else:
            typer.echo(_listed("variations (--variation)", vars_, 4))
        typer.echo(_listed("held-out variants (--split unseen --variant)", variants.get(task, []), 4))
    typer.echo("")
    typer.echo(
        _wrap(
            "Irrelevant scenes for robot-state collection (rosa collect states --scenes irrelevant; not evaluable):"
        )
    )
    width = max(len(n) for n in scenes)
    for scene, vars_ in scenes.items():
        typer.echo(_listed(f"  {scene:<{width}}  variations", vars_, 0))
