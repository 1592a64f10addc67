"""Irrelevant scenes for robot-state collection (filled below)."""

from __future__ import annotations

SCENES: dict[str, type] = {}
