"""MkDocs hook: links from the docs to files elsewhere in the repository.

The research notes link to ``../../CONTRIBUTING.md`` (and could link to committed results,
``../../results/<experiment>/*.png``): paths that work where the Markdown is read in the repository. The site is built
from ``docs/`` alone, so this hook adds each such file to the site under ``repo/<its path>`` (a Markdown file
becomes a page, whose own links are followed the same way) and points the links there. A link to a file that
exists nowhere is left as it is, so ``mkdocs build --strict`` still reports it. A ``repo/<path>`` entry in
the nav (``repo/CONTRIBUTING.md``) adds that file the same way.

A link to a folder inside ``docs/`` (``2026-12-15-tables/``) points to its ``index.md`` or ``README.md``; a folder
without one gets a generated ``index.md`` listing its files, so the link does not end in a 404. A link to a
``README.md`` beside an ``index.md`` (``research/README.md``, as the repository's own files link the notes) points
to the ``index.md``, the page the site has.
"""

from __future__ import annotations

import os
import posixpath
import re
from pathlib import Path

from mkdocs.structure.files import File, Files

# The target of [text](target) or ![alt](target), without its #anchor or "title".
LINK = re.compile(r"(\]\()([^)\s#]+)((?:#[^)\s]*)?(?:\s+\"[^\"]*\")?\))")
PREFIX = "repo"
INDEX_NAMES = ("index.md", "README.md")


def _paths(config) -> tuple[Path, Path]:
    docs_dir = Path(config["docs_dir"]).resolve()
    return docs_dir, docs_dir.parent


def _resolve(source: Path, target: str, docs_dir: Path, root: Path) -> str | None:
    """Where ``target``, linked from the real file ``source``, lands in the site (a docs-relative URI)."""
    if "://" in target or target.startswith(("/", "mailto:")):
        return None
    resolved = (source.parent / target).resolve()
    if resolved.is_dir() and resolved.is_relative_to(docs_dir):
        for name in INDEX_NAMES:
            if (resolved / name).is_file():
                return (resolved / name).relative_to(docs_dir).as_posix()
        return (resolved / INDEX_NAMES[0]).relative_to(docs_dir).as_posix()
    if not resolved.is_file():
        return None
    if resolved.is_relative_to(docs_dir):
        if resolved.name == INDEX_NAMES[1] and (resolved.parent / INDEX_NAMES[0]).is_file():
            # mkdocs keeps a folder's index.md and drops its README.md (GitHub's view of the folder).
            resolved = resolved.parent / INDEX_NAMES[0]
        return resolved.relative_to(docs_dir).as_posix()
    if resolved.is_relative_to(root):
        return f"{PREFIX}/{resolved.relative_to(root).as_posix()}"
    return None


def _nav_uris(nav) -> list[str]:
    """Every ``repo/...`` page named in the nav."""
    if isinstance(nav, str):
        return [nav] if nav.startswith(f"{PREFIX}/") else []
    items = nav.values() if isinstance(nav, dict) else nav or []
    return [uri for item in items for uri in _nav_uris(item)]


def on_files(files: Files, config) -> Files:
    docs_dir, root = _paths(config)
    todo = [Path(f.abs_src_path) for f in files if f.src_uri.endswith(".md")]
    seen = set(todo)

    def add(uri: str) -> None:
        real = root / uri.removeprefix(f"{PREFIX}/")
        if files.get_file_from_path(uri) is not None or not real.is_file():
            return
        files.append(File.generated(config, uri, abs_src_path=str(real)))
        if uri.endswith(".md") and real not in seen:
            seen.add(real)
            todo.append(real)

    def add_index(uri: str) -> None:
        if files.get_file_from_path(uri) is None:
            files.append(File.generated(config, uri, content=_listing(docs_dir / posixpath.dirname(uri))))

    for uri in _nav_uris(config["nav"]):
        add(uri)
    while todo:
        source = todo.pop()
        for match in LINK.finditer(source.read_text(encoding="utf-8")):
            uri = _resolve(source, match.group(2), docs_dir, root)
            if uri is None:
                continue
            if uri.startswith(f"{PREFIX}/"):
                add(uri)
            elif not (docs_dir / uri).exists():
                add_index(uri)
    return files


def _listing(folder: Path) -> str:
    """A page linking every file below ``folder`` (Markdown files as pages)."""
    lines = [f"# {folder.name}", ""]
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        lines.append(f"* [{rel}]({rel})")
    return "\n".join(lines) + "\n"


def on_page_markdown(markdown: str, page, config, files) -> str:
    if page.file.abs_src_path is None:  # a generated folder listing: its links are already in place
        return markdown
    docs_dir, root = _paths(config)
    source = Path(page.file.abs_src_path)
    here = posixpath.dirname(page.file.src_uri)

    def relink(match: re.Match) -> str:
        uri = _resolve(source, match.group(2), docs_dir, root)
        if uri is None:
            return match.group(0)
        return match.group(1) + os.path.relpath(uri, here or ".").replace(os.sep, "/") + match.group(3)

    return LINK.sub(relink, markdown)
