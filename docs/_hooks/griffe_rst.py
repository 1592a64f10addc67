"""Griffe extension: reStructuredText habits of rosa's docstrings, read as Markdown for the API pages.

The docstrings are written for ``help()`` and Sphinx: cross-references as roles (``:class:`Bounds```,
``:func:`~rosa.data.mix.select_state_indices```) and literal blocks introduced by ``::``. Markdown would print the
roles as text; here they become code spans (``~`` keeping the last name only, as in Sphinx), and a trailing
``::`` becomes ``:`` (the indented block after it is already a Markdown code block). The source files are not
touched.
"""

from __future__ import annotations

import re
from typing import Any

from griffe import Extension

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const|any):`(~?)([^`]+)`")
LITERAL = re.compile(r"(\S)::$", re.MULTILINE)
BARE_LITERAL = re.compile(r"^\s*::\s*$\n?", re.MULTILINE)


def _role(match: re.Match) -> str:
    short, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def markdown_of(text: str) -> str:
    """``text`` with its roles as code spans and its ``::`` markers as colons."""
    text = ROLE.sub(_role, text)
    text = BARE_LITERAL.sub("", text)
    return LITERAL.sub(r"\1:", text)


class RstRoles(Extension):
    def on_instance(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_of(obj.docstring.value)
