"""rosa.serve: the policy over HTTP. ``rosa serve`` runs :func:`create_app`; :class:`PolicyClient` calls it.

Imports are lazy so ``import rosa.serve`` does not pull in FastAPI/httpx until they are used.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rosa.serve.app import create_app
    from rosa.serve.client import PolicyClient, PolicyServerError
    from rosa.serve.config import ServerConfig
    from rosa.serve.server import serve

__all__ = ["PolicyClient", "PolicyServerError", "ServerConfig", "create_app", "serve"]

_EXPORTS = {
    "PolicyClient": "rosa.serve.client",
    "PolicyServerError": "rosa.serve.client",
    "ServerConfig": "rosa.serve.config",
    "create_app": "rosa.serve.app",
    "serve": "rosa.serve.server",
}
# What the serve extra installs: a missing one is named with the command that installs it.
_EXTRA_MODULES = ("fastapi", "uvicorn", "httpx", "multipart", "starlette", "pydantic", "h11")


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rosa.serve' has no attribute {name!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] not in _EXTRA_MODULES:
            raise
        raise ModuleNotFoundError(
            f"rosa.serve.{name} needs the 'serve' extra ({e.name} is missing): pip install 'rosa-vla[serve]'",
            name=e.name,
        ) from e
