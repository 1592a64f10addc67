"""rosa.serve: the policy over HTTP. ``rosa serve`` runs :func:`create_app`; :class:`PolicyClient` calls it.

Imports are lazy so ``import rosa.serve`` does not pull in FastAPI/httpx until they are used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rosa.serve.client import PolicyClient, PolicyServerError
    from rosa.serve.server import ServerConfig, create_app, serve

__all__ = ["PolicyClient", "PolicyServerError", "ServerConfig", "create_app", "serve"]


def __getattr__(name: str):
    if name in ("PolicyClient", "PolicyServerError"):
        from rosa.serve import client

        return getattr(client, name)
    if name in ("ServerConfig", "create_app", "serve"):
        from rosa.serve import server

        return getattr(server, name)
    raise AttributeError(f"module 'rosa.serve' has no attribute {name!r}")
