"""Zenoh session configuration that is safe by construction.

Zenoh's defaults suit a robot fleet on a LAN: a peer listens on every interface
(``tcp/[::]:0``) and multicast-scouts for others. Beside a deployed agent that is both a
surprise and a leak, so every config built here

* has multicast scouting switched off, always (also on top of a user's JSON5 file);
* connects to explicit ``tcp/HOST:PORT`` endpoints, by default the daemon's on loopback;
* listens nowhere unless told to, and never on a wildcard address;
* refuses non-loopback hosts unless ``allow_remote=True`` says that is deliberate.
"""

from __future__ import annotations

import ipaddress
import json
import re
from typing import Iterable, List, Optional, Sequence

import zenoh

from .errors import EndpointError, ValidationError

__all__ = [
    "DEFAULT_CONNECT",
    "MODES",
    "validate_endpoint",
    "zenoh_config",
]

#: The daemon's default Zenoh listen endpoint (``[zenoh] listen`` in ``config/envdrift.toml``).
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"

#: Zenoh session modes. ``peer`` (the default) opens even while the daemon is down and keeps
#: retrying in the background, so an agent never fails to start because monitoring is off;
#: ``client`` fails at open when nothing answers, which some deployments prefer.
MODES = ("peer", "client")

_ENDPOINT_RE = re.compile(r"tcp/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>[0-9]{1,5})\Z")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _is_unspecified(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_unspecified
    except ValueError:
        return False


def validate_endpoint(endpoint: str, *, role: str = "connect", allow_remote: bool = False) -> str:
    """Return ``endpoint`` if it is an explicit, allowed ``tcp/HOST:PORT``; else raise.

    ``role`` is ``"connect"`` or ``"listen"``. Wildcard hosts (``0.0.0.0``, ``[::]``) are always
    refused: listening on them exposes the session on every interface, and connecting to them
    is not meaningful. Port 0 is allowed only to listen (the system picks a free port).
    """
    if role not in ("connect", "listen"):
        raise ValidationError(f"role must be 'connect' or 'listen', got {role!r}")
    if not isinstance(endpoint, str):
        raise EndpointError(f"{role} endpoint must be a str, got {type(endpoint).__name__}")
    m = _ENDPOINT_RE.match(endpoint)
    if not m:
        raise EndpointError(
            f"{role} endpoint {endpoint!r} must be an explicit 'tcp/HOST:PORT', "
            f"for example {DEFAULT_CONNECT!r}"
        )
    host, port = m.group("host"), int(m.group("port"))
    if _is_unspecified(host):
        raise EndpointError(
            f"{role} endpoint {endpoint!r} uses a wildcard address; name the interface, "
            "for example 127.0.0.1"
        )
    if port > 65535 or (port == 0 and role == "connect"):
        raise EndpointError(f"{role} endpoint {endpoint!r} has no usable port")
    if not allow_remote and not _is_loopback(host):
        raise EndpointError(
            f"{role} endpoint {endpoint!r} is not on loopback; pass allow_remote=True if "
            "reaching another host is deliberate"
        )
    return endpoint


def _endpoints(eps: Iterable[str], role: str, allow_remote: bool) -> List[str]:
    if isinstance(eps, str):
        eps = [eps]
    return [validate_endpoint(e, role=role, allow_remote=allow_remote) for e in eps]


def zenoh_config(
    connect: Optional[Sequence[str]] = None,
    *,
    listen: Sequence[str] = (),
    mode: str = "peer",
    config_file: Optional[str] = None,
    allow_remote: bool = False,
) -> zenoh.Config:
    """Build a ``zenoh.Config`` for talking to the envdrift daemon.

    ``connect`` defaults to :data:`DEFAULT_CONNECT`; a single string is accepted for one
    endpoint. ``config_file`` starts from a Zenoh JSON5 file (to join an existing router
    setup); the endpoints given here then replace the file's, multicast scouting is switched
    off whatever the file says, and the file's listen endpoints are checked like ours.
    """
    if mode not in MODES:
        raise ValidationError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    connect_eps = _endpoints([DEFAULT_CONNECT] if connect is None else connect, "connect", allow_remote)
    listen_eps = _endpoints(listen, "listen", allow_remote)
    if not connect_eps and not listen_eps:
        raise EndpointError("give at least one connect or listen endpoint")
    if mode == "client" and listen_eps:
        raise ValidationError("a client-mode session cannot listen; use mode='peer'")

    if config_file is not None:
        conf = zenoh.Config.from_file(config_file)
        file_listen = _json_list(conf, "listen/endpoints")
        for ep in file_listen:
            validate_endpoint(ep, role="listen", allow_remote=allow_remote)
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(connect_eps))
    if mode == "peer":
        # Explicitly empty: a peer's default is to listen on tcp/[::]:0, every interface.
        conf.insert_json5("listen/endpoints", json.dumps(listen_eps))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _json_list(conf: zenoh.Config, key: str) -> List[str]:
    try:
        value = json.loads(conf.get_json(key))
    except Exception:  # noqa: BLE001 - absent keys raise a zenoh error whose type varies
        return []
    if isinstance(value, dict):  # some keys take per-mode maps: {"peer": [...], ...}
        out: List[str] = []
        for v in value.values():
            if isinstance(v, list):
                out.extend(str(e) for e in v)
        return out
    return [str(e) for e in value] if isinstance(value, list) else []
