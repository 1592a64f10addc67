"""Shared helpers for the sim tests."""

from __future__ import annotations

import pytest


def _run_expert(env, seed: int, **reset_kw) -> dict:
    """Run the expert for one episode; return the last info (with "success")."""
    env.reset(seed=seed, **reset_kw)
    ex = env.expert()
    info = {"success": False}
    while (a := ex.next_action(env)) is not None:
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return info


@pytest.fixture(scope="module")
def envs():
    """A cache of envs per (task, kwargs) for a test module; closed at the end."""
    from rosa.sim import make_env

    cache: dict = {}

    def get(task: str, **kw):
        key = (task, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = make_env(task, **kw)
        return cache[key]

    yield get
    for e in cache.values():
        e.close()


@pytest.fixture
def run_expert():
    """``run_expert(env, seed)`` -> the last step's info of one expert episode."""
    return _run_expert
