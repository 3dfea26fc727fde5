"""Exceptions raised by the client.

Every input problem is a :class:`ValidationError` (a ``ValueError``), so callers that only care
whether a message was acceptable catch one type; the subclasses say what kind of problem it was.
Messages name the field and, for vectors, the index, because "NaN in obs[3] at t=17" is what a
person needs to find the bug in their environment.
"""

from __future__ import annotations

__all__ = [
    "EnvdriftClientError",
    "ValidationError",
    "NonFiniteError",
    "DimensionError",
    "OrderError",
    "EndpointError",
    "AlarmDecodeError",
]


class EnvdriftClientError(Exception):
    """Base class of every exception this package raises on purpose."""


class ValidationError(EnvdriftClientError, ValueError):
    """A message field, agent name, prefix or option is not acceptable."""


class NonFiniteError(ValidationError):
    """A NaN or an infinity where the daemon needs a finite number."""


class DimensionError(ValidationError):
    """A vector whose length differs from the agent's earlier messages (or is empty)."""


class OrderError(ValidationError):
    """A state whose ``t`` does not come after the previous state's ``t``."""


class EndpointError(ValidationError):
    """A Zenoh endpoint that is not an explicit ``tcp/HOST:PORT``, or that is not allowed."""


class AlarmDecodeError(EnvdriftClientError, ValueError):
    """An alarm payload that is not the JSON object the wire protocol describes."""
