"""The compact binary step batch, ``application/octet-stream;envdrift-steps-v1``.

JSON costs the daemon a parse per number and Zenoh a message per step; at thousands of steps a
second per agent a batch of little-endian f64 records is what keeps both cheap. The layout is
specified in ``docs/wire-protocol.md`` ("Binary step batch"); this module is its Python side.
"""

from __future__ import annotations

import struct
from typing import Any, Dict, List, Mapping, Sequence, Tuple

from .errors import DimensionError, ValidationError
from .messages import step_message

__all__ = [
    "BINARY_ENCODING",
    "MAGIC",
    "NO_T",
    "decode_step_batch",
    "encode_step_batch",
    "pack_step_batch",
    "validate_steps",
]

#: The Zenoh encoding that tells the daemon a ``step`` payload is a binary batch.
BINARY_ENCODING = "application/octet-stream;envdrift-steps-v1"
MAGIC = b"EDS1"
VERSION = 1
#: The ``t`` field's value for "this step has no t".
NO_T = 0xFFFF_FFFF_FFFF_FFFF

_HEADER = struct.Struct("<4sHHIHH")
_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFF_FFFF


def _record(obs_dim: int, action_dim: int) -> struct.Struct:
    return struct.Struct(f"<QQd{obs_dim}d{action_dim}d{obs_dim}d")


def validate_steps(
    steps: Sequence[Mapping[str, Any]], obs_dim: int = 0, action_dim: int = 0
) -> List[Dict[str, Any]]:
    """Validate a batch: each step a mapping with :func:`~envdrift_client.step_message`'s
    fields, all of one observation and action length (``0``: the first step's).

    Errors name the step's index in the batch. Returns the step messages.
    """
    if not steps:
        raise ValidationError("a step batch needs at least one step")
    if len(steps) > _U32_MAX:
        raise ValidationError(f"a step batch holds at most {_U32_MAX} steps, got {len(steps)}")
    msgs: List[Dict[str, Any]] = []
    for i, s in enumerate(steps):
        if not isinstance(s, Mapping):
            raise ValidationError(f"steps[{i}] must be a mapping, got {type(s).__name__}")
        try:
            msg = step_message(
                s["obs"],
                s["action"],
                s["reward"],
                s["next_obs"],
                s.get("terminated", False),
                s.get("truncated", False),
                s.get("t"),
                episode_start=s.get("episode_start", False),
                obs_dim=obs_dim or None,
                action_dim=action_dim or None,
            )
        except KeyError as e:
            raise ValidationError(f"steps[{i}] lacks field {e.args[0]!r}") from None
        except ValidationError as e:
            raise type(e)(f"steps[{i}]: {e}") from None
        if not obs_dim:
            obs_dim = len(msg["obs"])
        if not action_dim:
            action_dim = len(msg["action"])
        msgs.append(msg)
    return msgs


def pack_step_batch(msgs: Sequence[Mapping[str, Any]]) -> bytes:
    """Pack step messages that :func:`validate_steps` returned into one binary batch."""
    if not msgs:
        raise ValidationError("a step batch needs at least one step")
    obs_dim, action_dim = len(msgs[0]["obs"]), len(msgs[0]["action"])
    if obs_dim > _U16_MAX or action_dim > _U16_MAX:
        raise DimensionError(
            f"binary batches carry at most {_U16_MAX} values per vector "
            f"(obs {obs_dim}, action {action_dim}); publish JSON instead"
        )
    rec = _record(obs_dim, action_dim)
    out = bytearray(_HEADER.size + rec.size * len(msgs))
    _HEADER.pack_into(out, 0, MAGIC, VERSION, 0, len(msgs), obs_dim, action_dim)
    off = _HEADER.size
    for m in msgs:
        flags = (
            int(m["terminated"])
            | (int(m["truncated"]) << 1)
            | (int(m.get("episode_start", False)) << 2)
        )
        t = m.get("t", NO_T)
        # struct.error here means the caller skipped validate_steps (lengths differ).
        rec.pack_into(out, off, t, flags, m["reward"], *m["obs"], *m["action"], *m["next_obs"])
        off += rec.size
    return bytes(out)


def encode_step_batch(
    steps: Sequence[Mapping[str, Any]], obs_dim: int = 0, action_dim: int = 0
) -> bytes:
    """Validate ``steps`` and pack them into one binary batch (see :func:`validate_steps`).

    A step's ``t`` may be omitted (encoded as :data:`NO_T`).
    """
    return pack_step_batch(validate_steps(steps, obs_dim, action_dim))


def decode_step_batch(payload: bytes) -> Tuple[int, int, List[Dict[str, Any]]]:
    """Unpack a binary batch into ``(obs_dim, action_dim, steps)``; for tools and tests.

    Checks what the daemon checks (magic, version, exact length, non-zero dimensions, flag
    bits) and raises :class:`ValidationError` saying which.
    """
    if len(payload) < _HEADER.size:
        raise ValidationError(f"binary batch of {len(payload)} bytes is shorter than its header")
    magic, version, reserved, count, obs_dim, action_dim = _HEADER.unpack_from(payload, 0)
    if magic != MAGIC or version != VERSION or reserved != 0:
        raise ValidationError(f"not an envdrift-steps-v1 batch (magic {magic!r}, version {version})")
    if obs_dim == 0 or action_dim == 0:
        raise DimensionError("binary batch declares a zero dimension")
    rec = _record(obs_dim, action_dim)
    if len(payload) != _HEADER.size + count * rec.size:
        raise ValidationError(
            f"binary batch is {len(payload)} bytes; {count} steps need {_HEADER.size + count * rec.size}"
        )
    steps = []
    for i in range(count):
        v = rec.unpack_from(payload, _HEADER.size + i * rec.size)
        t, flags, reward = v[0], v[1], v[2]
        if flags & ~0b111:
            raise ValidationError(f"steps[{i}] has unknown flag bits {flags:#x}")
        a = 3 + obs_dim
        b = a + action_dim
        step: Dict[str, Any] = {
            "obs": list(v[3:a]),
            "action": list(v[a:b]),
            "reward": reward,
            "next_obs": list(v[b:]),
            "terminated": bool(flags & 1),
            "truncated": bool(flags & 2),
        }
        if t != NO_T:
            step["t"] = t
        if flags & 4:
            step["episode_start"] = True
        steps.append(step)
    return obs_dim, action_dim, steps
