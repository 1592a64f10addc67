"""The documentation site: an address, a short nav that reaches every page, and API headings that keep their code."""

from __future__ import annotations

import fnmatch
import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml", reason="mkdocs.yml is read with PyYAML (installed with mkdocs)")

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MAX_TOP_LEVEL = 12
# The target of [text](target), without its #anchor or "title".
LINK = re.compile(r"\]\(([^)\s#]+)")


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads mkdocs' ``!!python/name:`` and ``!ENV`` tags as plain values instead of failing."""


_Loader.add_multi_constructor("", lambda loader, suffix, node: None)


def _config() -> dict:
    return yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=_Loader)


def _nav_pages(nav: object) -> list[str]:
    if isinstance(nav, str):
        return [nav]
    items = nav.values() if isinstance(nav, dict) else nav or []
    return [page for item in items for page in _nav_pages(item)]


def _excluded(uri: str, patterns: str) -> bool:
    """Whether ``exclude_docs`` (gitignore-style lines, only the forms mkdocs.yml uses) leaves ``uri`` out."""
    for pattern in (p.strip() for p in patterns.splitlines()):
        if not pattern or pattern.startswith("#"):
            continue
        if pattern.endswith("/") and (uri + "/").startswith(pattern.lstrip("/")):
            return True
        if fnmatch.fnmatch(uri, pattern.lstrip("/")):
            return True
    return False


def _links_from(uri: str) -> set[str]:
    """The docs pages (docs-relative, folder links as their index.md) that the page ``uri`` links to."""
    page = DOCS / uri
    out = set()
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if "://" in target or target.startswith(("/", "mailto:")):
            continue
        resolved = (page.parent / target).resolve()
        if resolved.is_dir():
            resolved = resolved / "index.md"
        if resolved.is_relative_to(DOCS):
            out.add(resolved.relative_to(DOCS).as_posix())
    return out


def test_site_url_is_set():
    # Without it 404.html links to the domain's root and sitemap.xml lists nothing.
    url = _config().get("site_url")
    assert isinstance(url, str) and url.startswith("https://") and url.endswith("/"), url


def test_nav_is_short():
    nav = _config()["nav"]
    assert len(nav) <= MAX_TOP_LEVEL, [next(iter(e)) if isinstance(e, dict) else e for e in nav]
    # The notes are listed on their index page, not one by one in the nav.
    assert not [p for p in _nav_pages(nav) if p.startswith("research/") and p != "research/index.md"]


def test_every_page_is_in_the_nav_or_linked_from_a_nav_page():
    cfg = _config()
    nav = [p for p in _nav_pages(cfg["nav"]) if (DOCS / p).is_file()]
    reachable = set(nav).union(*(_links_from(p) for p in nav))
    pages = [p.relative_to(DOCS).as_posix() for p in [*DOCS.glob("*.md"), *DOCS.glob("research/*.md")]]
    orphans = sorted(p for p in pages if p not in reachable and not _excluded(p, cfg.get("exclude_docs", "")))
    assert not orphans, f"pages neither in the nav of mkdocs.yml nor linked from a nav page: {orphans}"


def test_every_research_note_is_on_the_notes_index():
    notes = {p.name for p in DOCS.glob("research/2*.md")}
    listed = {Path(p).name for p in _links_from("research/index.md")}
    assert notes and not notes - listed, sorted(notes - listed)


VOID = {"br", "img", "hr", "input", "meta", "link", "wbr", "source"}


class _Headings(HTMLParser):
    """A page's headings (``kind`` "doc" for an object's, "md" for one written in a docstring or page) and its
    table-of-contents and nav links ("toc"), as ``(kind, text)``; the permalink's pilcrow is dropped."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[tuple[str, str]] = []
        self._depth = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag in VOID:
            return
        classes = (dict(attrs).get("class") or "").split()
        if self._depth:
            self._depth += 1
        elif re.fullmatch(r"h[1-6]", tag):
            self._depth = 1
            self.found.append(("doc" if "doc-heading" in classes else "md", ""))
        elif tag == "a" and "md-nav__link" in classes:
            self._depth = 1
            self.found.append(("toc", ""))

    def handle_endtag(self, tag: str) -> None:
        if self._depth and tag not in VOID:
            self._depth -= 1

    def handle_data(self, data: str) -> None:
        if self._depth:
            kind, text = self.found[-1]
            self.found[-1] = (kind, text + data)

    @classmethod
    def of(cls, page: Path) -> list[tuple[str, str]]:
        parser = cls()
        parser.feed(page.read_text(encoding="utf-8"))
        return [(kind, " ".join(text.replace("\u00b6", "").split())) for kind, text in parser.found]


def test_strict_build_keeps_inline_code_in_api_headings(tmp_path):
    for module in ("mkdocs", "material", "mkdocstrings"):
        pytest.importorskip(module, reason="the docs extra is not installed (pip install -e '.[docs]')")
    site = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d", str(site)],
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    api = sorted(site.glob("api/*/index.html"))
    assert api
    for page in api:
        found = _Headings.of(page)
        # A code span lost from a docstring heading's entry leaves "(see )"; one resolved against the wrong page
        # makes the entry another block's text. Either way the entry no longer reads as the heading does.
        empty = [t for _, t in found if re.search(r"(^|\s)\(\s*(see\s*)?\)", t)]
        toc = {t for kind, t in found if kind == "toc"}
        unlisted = [t for kind, t in found if kind == "md" and t not in toc]
        assert not empty and not unlisted, (page, empty, unlisted)
    assert ("toc", "Mixing (see rosa.train.data)") in _Headings.of(site / "api/train/index.html")
    assert "<loc>" in (site / "sitemap.xml").read_text()
    assert 'href="/assets' not in (site / "404.html").read_text()  # rooted at site_url's path, not at /
