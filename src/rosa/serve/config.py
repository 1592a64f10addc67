"""The policy server's settings (:class:`ServerConfig`), and the warning for a server exposed without a key."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from rosa.serve.schema import DEFAULT_LIMITS, Limits


@dataclass(frozen=True)
class ServerConfig:
    """Where ``rosa serve`` listens, how it batches, what it accepts (:class:`~rosa.serve.schema.Limits`) and
    who may call it."""

    host: str = (
        "127.0.0.1"  # loopback by default: a policy server drives a robot, don't expose it by accident
    )
    port: int = 8000
    max_batch: int = 1  # >1 groups concurrent requests into one policy call
    batch_wait_ms: float = 2.0  # how long the worker waits for more requests to fill a batch
    limits: Limits = DEFAULT_LIMITS
    api_key: str | None = None  # when set, every request needs "Authorization: Bearer <key>"
    verbose_health: bool = (
        False  # /health adds paths, provenance (git commit, CPU) and the policy's describe()
    )

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f"port: expected an integer in [0, 65535], got {self.port!r}")
        if isinstance(self.max_batch, bool) or not isinstance(self.max_batch, int) or self.max_batch < 1:
            raise ValueError(f"max_batch: expected an integer >= 1, got {self.max_batch!r}")
        if not 0.0 <= float(self.batch_wait_ms) <= 1000.0:
            raise ValueError(f"batch_wait_ms: expected a number in [0, 1000], got {self.batch_wait_ms!r}")
        if self.api_key is not None and not self.api_key.strip():
            raise ValueError("api_key: expected a non-empty key (or none at all)")


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def exposure_warning(config: ServerConfig) -> str | None:
    """A warning when the server is reachable from other machines without a key (it drives a robot)."""
    if config.api_key is None and not is_loopback(config.host):
        return (
            f"binding {config.host}, reachable from other machines, without --api-key: anyone who can reach "
            "this port can drive the robot behind it"
        )
    return None
