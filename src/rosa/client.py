"""``rosa.client.PolicyClient``: the remote policy, re-exported from :mod:`rosa.serve.client`."""

from __future__ import annotations

from rosa.serve.client import PolicyClient, PolicyServerError

__all__ = ["PolicyClient", "PolicyServerError"]
