"""What a model reference names: a bundled VLM, a local directory, or a Hugging Face hub id.

Every loader (``load_vlm_checkpoint``, the vision tower and LM of a preset, ``rosa train --init``, policies) asks
:func:`locate` first, so the three are told apart in one place and by one rule:

1. ``bundled:<name>`` is a tiny pretrained VLM shipped in the installed package (``rosa/model/bundled/<name>/final``;
   :func:`bundled_names` lists them). It works from any folder. An unknown name is an :class:`UnknownBundledVLM`
   (a ``ValueError`` and a ``FileNotFoundError``) naming the valid ones.
2. A ``Path`` object, or a string naming something that exists on disk (after ``~`` expansion), is local.
3. A string that *looks like a path* is local, whether or not it exists, and a missing one fails at once naming the
   path -- it is never sent to the hub, so a typo costs no network retries. It looks like a path when it

   * is absolute, or starts with ``.`` or ``~`` (``./x``, ``../x``, ``.x``, ``~/x``);
   * contains a backslash or the platform's other separators;
   * has no ``/`` (``vlm``) or more than one (``runs/pretrain/vlm``), or an empty part (``runs/``, ``/x``);
   * has exactly one ``/`` and its first part is an existing local directory (``runs/vlm`` while ``runs/`` exists:
     a path in that directory, not yet made);
   * is not a valid hub repo id (characters a hub id cannot have, ``..`` or ``--`` in a part, ...).
4. Anything else is ``owner/name`` (exactly one ``/``, both parts valid, the owner no local directory): a hub id,
   e.g. ``llava-hf/llava-1.5-7b-hf``. Hub models without an owner (``gpt2``) are spelled with it
   (``openai-community/gpt2``); a path ``owner/name`` under a directory that does not exist yet cannot be told from a
   hub id, so write it ``./owner/name``.

Only rule 4 may touch the network, and only when the loader then asks the hub.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

BUNDLED_PREFIX = "bundled:"
"""``bundled:<name>``: a VLM shipped in the package, e.g. ``bundled:xs``."""

PRETRAINED_ALIAS = "pretrained"
"""What ``rosa train/demo --init pretrained`` means: the bundled VLM of the run's preset (``bundled:<preset>``)."""

Kind = Literal["bundled", "local", "hub"]


class UnknownBundledVLM(FileNotFoundError, ValueError):
    """``bundled:<name>`` with a name the package does not ship. Both a FileNotFoundError and a ValueError, so that
    callers reporting either kind (a missing checkpoint, a bad config value) report it."""


def bundled_dir() -> Path:
    """Where the installed package keeps its bundled VLMs (``rosa/model/bundled``)."""
    # A plain directory in every install the loaders can read (from_pretrained needs real files, not a zip).
    return Path(str(resources.files("rosa.model").joinpath("bundled")))


def bundled_names() -> tuple[str, ...]:
    """The names ``bundled:<name>`` accepts: each ``bundled/<name>/`` that holds a checkpoint in ``final/``."""
    root = bundled_dir()
    if not root.is_dir():
        return ()
    return tuple(sorted(d.name for d in root.iterdir() if (d / "final" / "config.json").is_file()))


def bundled_path(name: str) -> Path:
    """The checkpoint directory of the bundled VLM ``name`` (``xs``, not ``bundled:xs``); a clear error otherwise."""
    names = bundled_names()
    if name not in names:
        valid = ", ".join(BUNDLED_PREFIX + n for n in names) or "none (this install ships no VLM)"
        raise UnknownBundledVLM(f"{BUNDLED_PREFIX}{name}: no such bundled VLM; expected one of {valid}")
    return bundled_dir() / name / "final"


@dataclass(frozen=True)
class ModelRef:
    """What a model reference names: ``kind`` and, for a bundled or local one, its ``path`` (which, for a local
    one, need not exist: :meth:`require` says so)."""

    given: str
    kind: Kind
    path: Path | None = None

    @property
    def source(self) -> str:
        """What ``from_pretrained`` is given: the directory, or the hub id."""
        return str(self.path) if self.path is not None else self.given

    def require(self) -> ModelRef:
        """This reference, if it can be loaded from here: a bundled or existing local one, or a hub id (for the hub
        to answer); a local path that does not exist is a ``FileNotFoundError`` naming it."""
        if self.kind == "local" and self.path is not None and not self.path.exists():
            raise FileNotFoundError(_missing(self.given, self.path))
        return self


def locate(ref: str | os.PathLike[str]) -> ModelRef:
    """Classify ``ref`` by the module's rule (no network, no check that a hub id exists)."""
    if isinstance(ref, os.PathLike):
        return ModelRef(str(ref), "local", Path(ref).expanduser())
    text = str(ref)
    if not text.strip():
        raise ValueError(
            "model reference: expected a bundled name, a directory or a hub id, got an empty string"
        )
    if text.startswith(BUNDLED_PREFIX):
        return ModelRef(text, "bundled", bundled_path(text[len(BUNDLED_PREFIX) :]))
    path = Path(text).expanduser()
    if path.exists() or looks_like_path(text):
        return ModelRef(text, "local", path)
    return ModelRef(text, "hub")


def looks_like_path(text: str) -> bool:
    """Rule 3 of the module doc: whether ``text`` (that names nothing on disk) must be a local path."""
    if text.startswith((".", "~")) or os.path.isabs(text) or text.startswith("/"):
        return True
    if "\\" in text or any(sep and sep != "/" and sep in text for sep in (os.sep, os.altsep)):
        return True
    parts = text.split("/")
    if len(parts) != 2 or not all(parts):
        return True
    if Path(parts[0]).expanduser().is_dir():
        return True
    # Here, not at the top: `rosa --help` loads this module, and huggingface_hub takes a while to import.
    from huggingface_hub.utils import HFValidationError, validate_repo_id

    try:
        validate_repo_id(text)
    except HFValidationError:
        return True
    return False


def resolve(ref: str | os.PathLike[str]) -> str:
    """What a loader passes to ``from_pretrained`` for ``ref``: a bundled VLM's or an existing local directory, or a
    hub id; a local path that does not exist fails here, before anything asks the network."""
    return locate(ref).require().source


def expand_bundled(ref: str) -> str:
    """``ref`` with a ``bundled:<name>`` replaced by its directory; anything else as it is (not checked)."""
    return str(bundled_path(ref[len(BUNDLED_PREFIX) :])) if ref.startswith(BUNDLED_PREFIX) else ref


def _missing(given: str, path: Path) -> str:
    where = path if path.is_absolute() else Path.cwd() / path
    text = (
        f"{given}: no such directory ({where}); a path, not a hub id (hub ids are 'owner/name'), so it is not "
        "looked up on the Hugging Face hub"
    )
    if "bundled" in given:  # e.g. src/rosa/model/bundled/xs/final outside the repository
        text += f"; the package's own VLMs are named {', '.join(BUNDLED_PREFIX + n for n in bundled_names())}"
    return text


def expand_pretrained(ref: str | None, preset: str) -> str | None:
    """``pretrained`` (what ``rosa demo --init`` calls its default start) as ``bundled:<preset>``, the bundled VLM
    of the run's preset; anything else, and a local path that happens to be called ``pretrained``, as it is."""
    if ref != PRETRAINED_ALIAS or Path(ref).exists():
        return ref
    if preset not in bundled_names():
        raise ValueError(
            f"--init {PRETRAINED_ALIAS}: the bundled VLM of preset {preset!r}, but the package ships none for it "
            f"(bundled: {', '.join(BUNDLED_PREFIX + n for n in bundled_names())}); make one with `rosa pretrain "
            f"--preset {preset} --out runs/vlm` and pass --init runs/vlm"
        )
    return BUNDLED_PREFIX + preset
