"""envdrift-client: publish an RL agent's steps to the envdrift daemon and receive its alarms.

The daemon (``envdrift serve``) watches every step an agent takes and raises an alarm when the
environment drifts. This package is the agent's side of that: a :class:`Publisher` for
``state``/``action``/``step`` messages over Zenoh, a gymnasium wrapper
(:class:`EnvdriftMonitor`, needs the ``gym`` extra) that publishes every step of an
environment, :class:`Recorder`, which writes an agent's transitions to the file ``envdrift
train`` reads (the wrapper's ``record=`` option uses it), and :func:`subscribe_alarms` /
:func:`alarm_stream` for the alarms.

Every Zenoh session it opens has multicast scouting off and connects only to explicit
``tcp/HOST:PORT`` endpoints, by default the daemon's on loopback (:data:`DEFAULT_CONNECT`).
"""

from __future__ import annotations

from typing import Any

from .alarms import (
    AlarmStream,
    AlarmSubscription,
    IncidentStream,
    IncidentSubscription,
    alarm_stream,
    incident_stream,
    subscribe_alarms,
    subscribe_incidents,
)
from .config import DEFAULT_CONNECT, validate_endpoint, zenoh_config
from .errors import (
    AlarmDecodeError,
    DimensionError,
    EndpointError,
    EnvdriftClientError,
    NonFiniteError,
    OrderError,
    ValidationError,
)
from .messages import (
    DEFAULT_PREFIX,
    Alarm,
    Attribution,
    Incident,
    Share,
    action_message,
    encode_json,
    key_expr,
    state_message,
    step_message,
    validate_agent,
)
from .publisher import Publisher
from .recorder import Recorder

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_PREFIX",
    "Alarm",
    "AlarmDecodeError",
    "Attribution",
    "AlarmStream",
    "AlarmSubscription",
    "DimensionError",
    "EndpointError",
    "EnvdriftClientError",
    "EnvdriftMonitor",
    "Incident",
    "IncidentStream",
    "IncidentSubscription",
    "NonFiniteError",
    "OrderError",
    "Publisher",
    "Recorder",
    "Share",
    "ValidationError",
    "action_message",
    "alarm_stream",
    "encode_json",
    "incident_stream",
    "key_expr",
    "state_message",
    "step_message",
    "subscribe_alarms",
    "subscribe_incidents",
    "validate_agent",
    "validate_endpoint",
    "zenoh_config",
]


def __getattr__(name: str) -> Any:
    # The wrapper needs gymnasium and numpy, which are an optional extra: import it on first use
    # so that a plain publisher works without them.
    if name == "EnvdriftMonitor":
        from .gym import EnvdriftMonitor

        return EnvdriftMonitor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
