"""A pretrained checkpoint's side files: the image processor settings and the chat template it was saved with.

Read from a local or bundled checkpoint directory, or for a hub id from the local cache only (never the
network); a checkpoint without them gives None, and the caller falls back to its defaults.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from huggingface_hub import hf_hub_download
from transformers import PreTrainedTokenizerBase

from rosa.model.locate import locate

# transformers < 5 wrote the image processor alone to preprocessor_config.json; transformers 5 writes the
# whole processor to processor_config.json with the image processor nested under "image_processor".
_PROCESSOR_FILES = ("preprocessor_config.json", "processor_config.json")


def _checkpoint_file(name_or_path: str, filename: str) -> Path | None:
    """``filename`` of a local (or bundled) checkpoint directory, or of a hub id from the local cache only (never the
    network); None where it has none."""
    ref = locate(name_or_path)
    if ref.path is not None:
        path = ref.path / filename
        return path if path.is_file() else None
    try:
        return Path(hf_hub_download(name_or_path, filename, local_files_only=True))
    except Exception:  # noqa: BLE001 - not cached (or not a hub id): the caller falls back to defaults
        return None


def image_processor_config(name_or_path: str) -> dict[str, Any] | None:
    """The image processor settings (``image_mean``, ``image_std``, ``size``, ...) a checkpoint was saved with,
    whichever processor file transformers wrote; None if it has neither."""
    for filename in _PROCESSOR_FILES:
        path = _checkpoint_file(name_or_path, filename)
        if path is None:
            continue
        d = json.loads(path.read_text())
        nested = d.get("image_processor")
        if isinstance(nested, dict):
            return nested
        if "image_mean" in d or "image_processor_type" in d:
            return d
    return None


def checkpoint_chat_template(name_or_path: str, tokenizer: PreTrainedTokenizerBase) -> str | None:
    """The chat template a checkpoint carries: the processor's (chat_template.jinja / .json, or a key of
    processor_config.json), else the tokenizer's."""
    path = _checkpoint_file(name_or_path, "chat_template.jinja")
    if path is not None:
        return path.read_text()
    path = _checkpoint_file(name_or_path, "chat_template.json")
    if path is not None:
        return json.loads(path.read_text()).get("chat_template")
    path = _checkpoint_file(name_or_path, "processor_config.json")
    if path is not None and isinstance(json.loads(path.read_text()).get("chat_template"), str):
        return json.loads(path.read_text())["chat_template"]
    template = getattr(tokenizer, "chat_template", None)
    return template if isinstance(template, str) else None
