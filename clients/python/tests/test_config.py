"""The Zenoh config helper never scouts by multicast and never listens on all interfaces."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from envdrift_client import DEFAULT_CONNECT, EndpointError, ValidationError, zenoh_config
from envdrift_client.config import validate_endpoint


def get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_default_config_connects_to_the_daemon_on_loopback() -> None:
    conf = zenoh_config()
    assert get(conf, "mode") == "peer"
    assert get(conf, "connect/endpoints") == [DEFAULT_CONNECT]
    assert get(conf, "listen/endpoints") == []
    assert get(conf, "scouting/multicast/enabled") is False


def test_client_mode_and_explicit_endpoints() -> None:
    conf = zenoh_config("tcp/127.0.0.1:17447", mode="client")
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17447"]
    assert get(conf, "scouting/multicast/enabled") is False
    with pytest.raises(ValidationError, match="cannot listen"):
        zenoh_config([], listen=["tcp/127.0.0.1:0"], mode="client")
    with pytest.raises(ValidationError, match="mode"):
        zenoh_config(mode="router")
    with pytest.raises(EndpointError, match="at least one"):
        zenoh_config([])


@pytest.mark.parametrize(
    "ep", ["tcp/127.0.0.1:7447", "tcp/localhost:1", "tcp/[::1]:7447", "tcp/127.0.0.2:80"]
)
def test_loopback_endpoints_accepted(ep: str) -> None:
    assert validate_endpoint(ep) == ep


@pytest.mark.parametrize(
    "ep, match",
    [
        ("tcp/0.0.0.0:7447", "wildcard"),
        ("tcp/[::]:7447", "wildcard"),
        ("tcp/127.0.0.1:0", "port"),
        ("tcp/127.0.0.1:70000", "port"),
        ("udp/127.0.0.1:7447", "explicit"),
        ("tcp/127.0.0.1", "explicit"),
        ("127.0.0.1:7447", "explicit"),
        ("tcp/10.1.2.3:7447", "loopback"),
        ("tcp/example.org:7447", "loopback"),
    ],
)
def test_bad_connect_endpoints_refused(ep: str, match: str) -> None:
    with pytest.raises(EndpointError, match=match):
        validate_endpoint(ep)


def test_remote_hosts_need_allow_remote_and_wildcards_never_pass() -> None:
    assert validate_endpoint("tcp/10.1.2.3:7447", allow_remote=True)
    with pytest.raises(EndpointError, match="wildcard"):
        validate_endpoint("tcp/0.0.0.0:7447", role="listen", allow_remote=True)
    assert validate_endpoint("tcp/127.0.0.1:0", role="listen")


def test_config_file_gets_multicast_off_and_its_listen_checked(tmp_path: Path) -> None:
    f = tmp_path / "zenoh.json5"
    f.write_text('{ scouting: { multicast: { enabled: true } }, listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    conf = zenoh_config("tcp/127.0.0.1:7447", config_file=str(f))
    assert get(conf, "scouting/multicast/enabled") is False
    f.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7447"] } }')
    with pytest.raises(EndpointError, match="wildcard"):
        zenoh_config(config_file=str(f))
