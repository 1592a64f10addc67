import sys

import pytest

import rosa.serve


def test_the_public_names_resolve():
    from rosa.serve.app import create_app
    from rosa.serve.client import PolicyClient
    from rosa.serve.config import ServerConfig
    from rosa.serve.server import serve

    assert (rosa.serve.create_app, rosa.serve.ServerConfig) == (create_app, ServerConfig)
    assert (rosa.serve.serve, rosa.serve.PolicyClient) == (serve, PolicyClient)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        rosa.serve.nothing  # noqa: B018


def test_a_missing_serve_extra_is_named_with_its_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "fastapi", None)  # as if the extra were not installed
    monkeypatch.delitem(sys.modules, "rosa.serve.app", raising=False)
    with pytest.raises(ModuleNotFoundError, match=r"'serve' extra \(fastapi is missing\): pip install"):
        rosa.serve.create_app  # noqa: B018
