"""Running the policy server: :func:`serve` (uvicorn, in the foreground) and the connection limits it runs with.

What the app cannot see -- connections that never finish their headers, bodies no route reads, too many
connections from one address -- is bounded at the connection, by :mod:`rosa.serve.connections`;
:func:`uvicorn_options` wires it in.
"""

from __future__ import annotations

import logging
from typing import Any

import uvicorn
from fastapi import FastAPI

from rosa.core import Policy
from rosa.serve.app import create_app
from rosa.serve.config import ServerConfig, exposure_warning
from rosa.serve.connections import ConnectionGuard

log = logging.getLogger("rosa.serve")


def serve(
    policy: Policy,
    config: ServerConfig = ServerConfig(),
    source: str = "",
    info: dict | None = None,
    warn: bool = True,
) -> None:
    """Run the server in the foreground (blocks until interrupted). ``warn``: log :func:`exposure_warning`
    (``rosa serve`` prints it itself)."""
    if warn and (warning := exposure_warning(config)) is not None:
        log.warning(warning)
    app = create_app(policy, config, source, info)
    uvicorn.run(app, **uvicorn_options(app, config), log_level="info")


def uvicorn_options(app: FastAPI, config: ServerConfig) -> dict[str, Any]:
    """Keyword arguments for ``uvicorn.run`` / ``uvicorn.Config`` that serve ``app`` with the connection limits
    of ``config.limits`` (header timeout, body backstop, per-address cap; see :mod:`rosa.serve.connections`).
    The guard is kept as ``app.state.connections``."""
    guard = ConnectionGuard(config.limits)
    app.state.connections = guard
    # Always uvicorn's h11 protocol (even where httptools is installed): the guard is built on it. No
    # WebSockets: the app has none, and an upgraded connection would leave the guard's protocol uncounted.
    # uvicorn's limit_concurrency stays unset: it counts idle connections and would answer 503 to every request.
    return {"host": config.host, "port": config.port, "http": guard.protocol_class(), "ws": "none"}
