import pytest

from rosa.serve.config import ServerConfig, exposure_warning


def test_exposure_warning_only_for_non_loopback_without_key():
    assert exposure_warning(ServerConfig(host="0.0.0.0")) is not None
    assert exposure_warning(ServerConfig(host="192.168.1.5")) is not None
    assert exposure_warning(ServerConfig(host="0.0.0.0", api_key="k")) is None
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert exposure_warning(ServerConfig(host=host)) is None


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"port": 99999}, "port"),
        ({"port": -1}, "port"),
        ({"max_batch": 0}, "max_batch"),
        ({"batch_wait_ms": -1.0}, "batch_wait_ms"),
        ({"api_key": "  "}, "api_key"),
    ],
)
def test_server_config_rejects_bad_values(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        ServerConfig(**kwargs)
