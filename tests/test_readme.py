"""The code blocks of README.md and docs/quickstart.md, run as a newcomer would run them.

Why: the first thing a newcomer does is paste the README's commands. A renamed flag, a moved path or a step that
now needs an earlier one breaks that silently, since no other test reads the docs. Here every ```bash, ```sh,
```console and ```python block of a page runs in document order, from one empty folder outside the repository
(later blocks use what earlier ones wrote, as for a reader following the page), with the venv's ``bin`` first on
PATH. Blocks of other languages (diagrams, file trees, BibTeX) are output, never run.

Tiny sizes come from ``SUBSTITUTIONS``: explicit regex rewrites of the numbers in the commands, each with its
reason. A whole block is skipped only by ``<!-- readme-test: skip (reason) -->`` on the line before its fence, a
single command inside a block that runs only by ``SKIP_COMMANDS``, with its reason. A substitution or skip that no
longer matches anything fails ``test_tables_match_the_docs``, so the tables cannot rot silently.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the venv's bin: rosa, python
DOCS = ("README.md", "docs/quickstart.md")
SHELL = frozenset({"bash", "sh", "console"})
PYTHON = frozenset({"python"})
# Hang guards, not time limits: a block takes about a minute on an idle CI core, and several on a loaded machine,
# which must not fail the suite.
BLOCK_TIMEOUT_S = 1200
FENCE = re.compile(r"^(?P<indent>\s*)```(?P<lang>[\w+-]*)\s*$")
MARKER = re.compile(r"^\s*<!--\s*readme-test:\s*skip\s*\((?P<reason>.*\S.*)\)\s*-->\s*$")

# (regex, replacement, why), applied in order to the blocks of a page that run; each must match at least once.
# Click (under Typer) keeps a repeated option's last value, so a flag injected after the command name sets a default that the
# page's own flags (later on the line) still override.
_EVAL = (r"\brosa eval\b", "rosa eval --episodes 1 --repeats 1 --max-steps 2", "one short episode per task")
_EVAL_SIZES = [
    (r"--episodes 25\b", "--episodes 1", "one episode per task"),
    (r"--repeats 3\b", "--repeats 1", "one repeat"),
    (
        r"(rosa eval .*)--workers 2\b",
        r"\1--workers 1",
        "a worker pool's start-up outweighs two tiny episodes",
    ),
]
_TRAIN = (r"\brosa train\b", "rosa train --epochs 1 --max-steps 2", "two optimizer steps")
_COLLECT = [
    (r"--episodes-per-task 50\b", "--episodes-per-task 2", "two expert demos per task"),
    (r"--num-scenes 100\b", "--num-scenes 2", "two state scenes"),
]
_PYTHON = [
    (r"\bepochs=12,", "epochs=1, max_steps=2,", "TrainConfig: two optimizer steps"),
    (r"\bEvalConfig\(", "EvalConfig(episodes=1, repeats=1, max_steps=2, ", "one short episode"),
    (
        r"\bdemos_per_task=150\b",
        'demos_per_task=2, tasks=("pick_place",), state_scenes=2, epochs=1, eval_episodes=1, eval_repeats=1, '
        "workers=1",
        "the whole main job at its smallest: one task, two demos, one epoch, one episode",
    ),
]
SUBSTITUTIONS: dict[str, list[tuple[str, str, str]]] = {
    "README.md": [
        (r"--episodes 10\b", "--episodes 1", "rosa sim expert: one episode (its video is the slow part)"),
        *_COLLECT,
        (
            r"\brosa data import-lerobot PATH\b",
            "rosa data export-lerobot data/demos --out lerobot; rosa data import-lerobot lerobot",
            "PATH is a placeholder: the LeRobot dataset that export-lerobot writes, as the comment says",
        ),
        (
            r"\brosa pretrain\b",
            "rosa pretrain --scenes 2 --tower-steps 2 --epochs 1 --max-steps 2 --batch-size 2",
            "two scenes, two steps per phase",
        ),
        _TRAIN,
        _EVAL,
        *_EVAL_SIZES,
        (r"--port 8000\b", "--port $README_PORT", "a free port: 8000 may be taken on a shared machine"),
        (
            r"--policy http://127\.0\.0\.1:8000\b",
            "--policy http://127.0.0.1:$README_PORT",
            "the same free port",
        ),
        (
            r"^(rosa serve\b[^#\n]*?)\s*(#.*)?$",
            r"\1 & ROSA_SERVE=$!; trap 'kill $ROSA_SERVE' EXIT; wait_for_http http://127.0.0.1:$README_PORT/health "
            "$ROSA_SERVE",
            "the server runs in the background (the page's reader uses a second terminal) until the block ends",
        ),
        (r"\brosa run --robot sim\b", "rosa run --max-steps 2 --robot sim", "two keyframe steps"),
        *_PYTHON,
    ],
    "docs/quickstart.md": [
        (
            r"\brosa demo\b",
            "rosa demo --tasks pick_place --demos-per-task 2 --state-scenes 2 --epochs 1 --eval-episodes 1 "
            "--eval-repeats 1 --workers 1",
            "the whole main job at its smallest; the page's own flags on the line come later and still apply",
        ),
        (
            r"--benchmark metaworld\b",
            "--benchmark metaworld --tasks mw_reach --held-out-tasks mw_drawer_open",
            "one Meta-World task and one held-out task (the tabletop's pick_place before it is not one of them)",
        ),
        (r"--demos-per-task 20\b", "--demos-per-task 2", "two demos per task"),
        (r"--epochs 4\b", "--epochs 1", "one epoch"),
        (r"--eval-episodes 5\b", "--eval-episodes 1", "one evaluation episode"),
        *_COLLECT,
        _TRAIN,
        _EVAL,
        *_EVAL_SIZES,
        *_PYTHON,
    ],
}

# (regex matched at the start of a command, reason): commands left out of a block that otherwise runs.
SKIP_COMMANDS: dict[str, list[tuple[str, str]]] = {
    "README.md": [
        (r"rosa train .*--init llava-hf/llava-1\.5-7b-hf", "downloads the 7B LLaVA weights from the hub"),
        (r"accelerate launch .*--preset paper", "needs GPUs and the 7B weights"),
    ],
    "docs/quickstart.md": [],
}

# Line 1 of every shell block's script: stop at the first failing command and name it.
SHELL_PRELUDE = (
    "set -eo pipefail; "
    """trap 'echo "readme-test: line $LINENO exited with $?: $BASH_COMMAND" >&2' ERR; """
    "wait_for_http() { for _ in $(seq 600); do "
    """python -c 'import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=1)' "$1" 2>/dev/null """
    """&& return 0; kill -0 "$2" 2>/dev/null || return 1; sleep 0.1; done; return 1; }"""
)


@dataclass(frozen=True)
class Block:
    """One fenced code block: ``line`` is its opening fence's (1-based) line in ``doc``."""

    doc: str
    line: int
    lang: str
    lines: tuple[str, ...]
    skip: str | None  # the reason of a skip marker

    @property
    def runs(self) -> bool:
        return self.skip is None and self.lang in SHELL | PYTHON


def parse(doc: str) -> list[Block]:
    """The page's fenced blocks in document order; a malformed or stray skip marker raises ValueError."""
    lines = (ROOT / doc).read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        fence = FENCE.match(lines[i])
        if fence is None:
            if "readme-test:" in lines[i]:
                if MARKER.match(lines[i]) is None:
                    raise ValueError(f"{doc}:{i + 1}: write a skip as <!-- readme-test: skip (reason) -->")
                if i + 1 == len(lines) or FENCE.match(lines[i + 1]) is None:
                    raise ValueError(f"{doc}:{i + 1}: a skip marker belongs on the line right before a fence")
            i += 1
            continue
        start, indent = i, len(fence["indent"])
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            i += 1
        if i == len(lines):
            raise ValueError(f"{doc}:{start + 1}: the block is never closed")
        marker = MARKER.match(lines[start - 1]) if start else None
        body = tuple(line[indent:] for line in lines[start + 1 : i])
        blocks.append(Block(doc, start + 1, fence["lang"], body, marker["reason"] if marker else None))
        i += 1
    return blocks


def _commands(lines: list[str]) -> list[tuple[int, int]]:
    """The [first, end) line ranges of a shell block's commands (a command goes on while a line ends in ``\\``)."""
    out, i = [], 0
    while i < len(lines):
        if not lines[i].strip() or lines[i].lstrip().startswith("#"):
            i += 1
            continue
        j = i
        while lines[j].rstrip().endswith("\\") and j + 1 < len(lines):
            j += 1
        out.append((i, j + 1))
        i = j + 1
    return out


def prepare(doc: str) -> list[tuple[Block, str]]:
    """Each block that runs with the text it runs: commands skipped, sizes substituted, one line per doc line.

    Fails when a skip or substitution of the tables matches nothing on the page."""
    skips = SKIP_COMMANDS[doc]
    skip_hits = [0] * len(skips)
    texts: list[tuple[Block, str]] = []
    for block in parse(doc):
        if not block.runs:
            continue
        lines = list(block.lines)
        if block.lang == "console":  # commands after a "$ " prompt; the rest is their output
            lines = [line[2:] if line.startswith("$ ") else "" for line in lines]
        if block.lang in SHELL:
            for first, end in _commands(lines):
                command = " ".join(line.rstrip("\\").strip() for line in lines[first:end])
                for k, (pattern, reason) in enumerate(skips):
                    if re.match(pattern, command):
                        skip_hits[k] += 1
                        lines[first:end] = [f"# readme-test: skipped ({reason})"] * (end - first)
                        break
        texts.append((block, "\n".join(lines)))
    subs = SUBSTITUTIONS[doc]
    sub_hits = [0] * len(subs)
    for k, (pattern, repl, _why) in enumerate(subs):
        for n, (block, text) in enumerate(texts):
            new, hits = re.subn(pattern, repl, text, flags=re.MULTILINE)
            assert new.count("\n") == text.count("\n"), f"{pattern!r} must not add or remove lines"
            sub_hits[k] += hits
            texts[n] = (block, new)
    rotten = [f"skip {p!r}" for (p, _), h in zip(skips, skip_hits, strict=True) if not h]
    rotten += [f"substitution {p!r}" for (p, _, _), h in zip(subs, sub_hits, strict=True) if not h]
    assert not rotten, (
        f"{doc}: these entries of tests/test_readme.py match nothing on the page any more: {rotten}"
    )
    return texts


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # the installed package, as a newcomer has it
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MUJOCO_GL", "egl")  # as the Makefile: egl unless the machine says otherwise (osmesa)
    env.update(OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", README_PORT=str(_free_port()))
    return env


def _run(block: Block, text: str, work: Path, scripts: Path, env: dict[str, str]) -> None:
    """Run one block from ``work``; padding puts each of its lines at its doc line number in the script, so the
    ERR trap's and tracebacks' line numbers are the page's."""
    name = f"{block.doc.replace('/', '_')}-L{block.line}"
    if block.lang in PYTHON:
        script = scripts / f"{name}.py"
        script.write_text("\n" * block.line + text + "\n", encoding="utf-8")
        cmd = [str(BIN / "python"), str(script)]
    else:
        script = scripts / f"{name}.sh"
        script.write_text(SHELL_PRELUDE + "\n" * block.line + text + "\n", encoding="utf-8")
        cmd = ["bash", str(script)]
    proc = subprocess.Popen(
        cmd,
        cwd=work,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=BLOCK_TIMEOUT_S)
        status = f"exited with {proc.returncode}"
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        status = f"ran past {BLOCK_TIMEOUT_S} s"
    with contextlib.suppress(
        ProcessLookupError
    ):  # anything the block left running (a server whose trap did not fire)
        os.killpg(proc.pid, signal.SIGKILL)
    if proc.returncode != 0:
        tail = "\n".join((err.strip() or out.strip()).splitlines()[-40:])
        pytest.fail(
            f"{block.doc}:{block.line}: the ```{block.lang} block {status} (run from {work} as {script}).\n"
            f"--- {'stderr' if err.strip() else 'stdout'}, last lines ---\n{tail}",
            pytrace=False,
        )


def test_tables_match_the_docs() -> None:
    for doc in DOCS:
        prepare(doc)
        for block in parse(doc):
            if block.lang in SHELL | PYTHON and not block.runs:
                assert block.skip, f"{doc}:{block.line}: skipped without a reason"


@pytest.mark.slow
@pytest.mark.timeout(3 * BLOCK_TIMEOUT_S)
@pytest.mark.parametrize("doc", DOCS)
def test_doc_commands_run(doc: str, tmp_path: Path) -> None:
    assert not tmp_path.resolve().is_relative_to(ROOT), "the blocks must run outside the repository"
    assert (BIN / "rosa").exists(), f"no rosa beside {sys.executable}: install the package (make setup)"
    work, scripts = tmp_path / "work", tmp_path / "scripts"
    work.mkdir()
    scripts.mkdir()
    env = _env()
    for block, text in prepare(doc):
        _run(block, text, work, scripts, env)
