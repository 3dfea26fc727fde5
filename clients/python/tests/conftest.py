"""Shared fixtures: free loopback ports and Zenoh sessions that never leave 127.0.0.1."""

from __future__ import annotations

import socket
from typing import Iterator

import pytest
import zenoh

from envdrift_client import zenoh_config


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picked it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def listener(port: int) -> Iterator[zenoh.Session]:
    """A peer session listening on tcp/127.0.0.1:<port>, standing in for the daemon."""
    conf = zenoh_config([], listen=[f"tcp/127.0.0.1:{port}"])
    session = zenoh.open(conf)
    try:
        yield session
    finally:
        session.close()
