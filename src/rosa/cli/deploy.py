"""CLI commands (deploy)."""

from __future__ import annotations

from rosa.cli.app import app  # noqa: F401
