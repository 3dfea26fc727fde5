"""The wire messages (``docs/wire-protocol.md``), built and checked without any network.

These functions are pure: ``*_message`` validate their inputs and return the message as a dict,
:func:`encode_json` turns it into the bytes to publish, so the rules are testable on their own
and shared by :class:`~envdrift_client.Publisher` and any other transport. They reject what
the daemon would reject (NaN, infinities, empty vectors, negative ``t``) at the source, where
the traceback still points at the code that produced the bad value; the daemon would only
count it under ``envdrift_rejected_messages_total``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any, ClassVar, Dict, List, Mapping, Optional, Sequence, Union, cast

from .errors import (
    AlarmDecodeError,
    DimensionError,
    NonFiniteError,
    ValidationError,
)

__all__ = [
    "DEFAULT_PREFIX",
    "TOPICS",
    "Alarm",
    "Attribution",
    "Incident",
    "Share",
    "as_vector",
    "action_message",
    "encode_json",
    "state_message",
    "step_message",
    "key_expr",
    "validate_agent",
    "validate_prefix",
    "validate_t",
]

#: The key prefix the daemon subscribes under unless its config's ``[bus] prefix`` says otherwise.
DEFAULT_PREFIX = "envdrift"

#: The per-agent topics: what agents publish, and ``alarm`` and ``incident``, which only the
#: daemon publishes.
TOPICS = ("state", "action", "step", "alarm", "incident")

_AGENT_RE = re.compile(r"[A-Za-z0-9_.\-]{1,128}\Z")
# A prefix is one or more plain key segments; wildcards and Zenoh's reserved characters would
# make the daemon's subscription and ours disagree about which keys are meant.
_SEGMENT_RE = re.compile(r"[A-Za-z0-9_.\-]+\Z")
_U64_MAX = 2**64 - 1

#: What the vector conversion accepts: a sequence of real numbers, a 1-D array, or one number.
VectorLike = Union[Sequence[Real], Real, Any]


def validate_agent(agent: str) -> str:
    """Return ``agent`` if it is one key segment of ``[A-Za-z0-9_.-]{1,128}``, else raise.

    One agent per segment is what lets one daemon subscribe to ``<prefix>/*/state`` and tell
    agents apart by the key alone.
    """
    if not isinstance(agent, str):
        raise ValidationError(f"agent name must be a str, got {type(agent).__name__}")
    if not _AGENT_RE.match(agent):
        raise ValidationError(
            f"agent name {agent!r} must be one key segment of 1 to 128 letters, digits, '_', "
            "'.' or '-' (no '/', '*' or spaces)"
        )
    return agent


def validate_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is one or more plain key segments joined by ``/``, else raise."""
    if not isinstance(prefix, str):
        raise ValidationError(f"prefix must be a str, got {type(prefix).__name__}")
    segments = prefix.split("/")
    if not prefix or any(not _SEGMENT_RE.match(s) for s in segments):
        raise ValidationError(
            f"prefix {prefix!r} must be key segments of letters, digits, '_', '.' or '-' "
            "joined by '/', with no wildcards and no leading or trailing '/'"
        )
    return prefix


def key_expr(prefix: str, agent: str, topic: str) -> str:
    """The key expression ``<prefix>/<agent>/<topic>``; ``agent`` may be ``*`` for all agents."""
    if topic not in TOPICS:
        raise ValidationError(f"topic {topic!r} is not one of {', '.join(TOPICS)}")
    validate_prefix(prefix)
    if agent != "*":
        validate_agent(agent)
    return f"{prefix}/{agent}/{topic}"


def validate_t(t: Any, name: str = "t") -> int:
    """Return ``t`` as an int if it is an integer in ``[0, 2**64)``; bools are refused."""
    if type(t) is int and 0 <= t <= _U64_MAX:
        return t
    if isinstance(t, bool) or not isinstance(t, Integral):
        raise ValidationError(f"{name} must be a non-negative integer, got {t!r}")
    value = int(t)
    if value < 0 or value > _U64_MAX:
        raise ValidationError(f"{name} must be in [0, 2**64), got {value}")
    return value


def _finite(value: Any, name: str) -> float:
    if type(value) is float and value - value == 0.0:
        return value
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValidationError(f"{name} must be a real number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise NonFiniteError(f"{name} is {x}, not a finite number")
    return x


def _flag(value: Any, name: str) -> bool:
    # numpy.bool_ is not a bool subclass but has the same truth semantics; accept it by value.
    if value is True or value is False:
        return value
    if type(value).__name__ in ("bool_", "bool"):
        return bool(value)
    raise ValidationError(f"{name} must be a bool, got {value!r}")


def as_vector(value: VectorLike, name: str, dim: Optional[int] = None) -> List[float]:
    """Convert ``value`` to a list of finite floats, checking its length against ``dim``.

    Accepts sequences of real numbers, 1-D arrays (anything with ``tolist`` and ``ndim``) and a
    single number (a 1-vector, for one-dimensional actions). Arrays of two or more dimensions
    are refused rather than flattened: which axis order is meant is the caller's decision.
    """
    tv = type(value)
    items: Sequence[Any]
    if tv is list or tv is tuple:  # the common case, without the ABC checks below
        items = cast(Sequence[Any], value)
    elif hasattr(value, "ndim") and hasattr(value, "tolist"):
        ndim = value.ndim
        if ndim == 0:
            items = [value.tolist()]
        elif ndim == 1:
            items = value.tolist()
        else:
            raise DimensionError(
                f"{name} must be 1-D, got an array of shape {tuple(getattr(value, 'shape', ()))}; "
                "flatten it first"
            )
    elif isinstance(value, (str, bytes, Mapping)):
        raise ValidationError(f"{name} must be a sequence of numbers, got {type(value).__name__}")
    elif isinstance(value, Real) and not isinstance(value, bool):
        items = [value]
    elif isinstance(value, Sequence) or hasattr(value, "__iter__"):
        items = list(value)
    else:
        raise ValidationError(f"{name} must be a sequence of numbers, got {type(value).__name__}")
    if not items:
        raise DimensionError(f"{name} is empty; it needs at least one value")
    if dim is not None and len(items) != dim:
        raise DimensionError(f"{name} has {len(items)} values, expected {dim}")
    out = []
    for i, v in enumerate(items):
        t = type(v)
        if t is float:
            x = v
        elif t is int:
            x = float(v)
        elif isinstance(v, bool) or not isinstance(v, Real):
            raise ValidationError(f"{name}[{i}] must be a real number, got {v!r}")
        else:
            x = float(v)
        if x - x != 0.0:  # NaN or an infinity (inf - inf is NaN); cheaper than isfinite
            raise NonFiniteError(f"{name}[{i}] is {x}, not a finite number")
        out.append(x)
    return out


def state_message(
    t: int,
    obs: VectorLike,
    reward: Optional[float] = None,
    terminated: bool = False,
    truncated: bool = False,
    episode_start: bool = False,
    *,
    obs_dim: Optional[int] = None,
) -> Dict[str, Any]:
    """The ``state`` message: the agent is in ``obs`` at step ``t``.

    ``reward``, ``terminated`` and ``truncated`` belong to the transition that ENDED in this
    state, so they are required (reward) or meaningful only when ``episode_start`` is false.
    A state after ``reset()`` has ``episode_start=True`` and no reward: no transition is formed
    from the previous state, and passing a reward or an end flag with it is refused as a
    contradiction rather than silently dropped.
    """
    tt = validate_t(t)
    vec = as_vector(obs, "obs", obs_dim)
    start = _flag(episode_start, "episode_start")
    term = _flag(terminated, "terminated")
    trunc = _flag(truncated, "truncated")
    msg: Dict[str, Any] = {"t": tt, "obs": vec}
    if start:
        if reward is not None or term or trunc:
            raise ValidationError(
                f"state t={tt}: episode_start=True begins an episode, so it ends no transition; "
                "reward, terminated and truncated must be left unset"
            )
        msg["episode_start"] = True
        return msg
    if reward is None:
        raise ValidationError(
            f"state t={tt}: reward is required (it belongs to the transition ending here); "
            "pass episode_start=True for the first state after reset()"
        )
    msg["reward"] = _finite(reward, "reward")
    msg["terminated"] = term
    msg["truncated"] = trunc
    msg["episode_start"] = False
    return msg


def action_message(
    t: int, action: VectorLike, *, action_dim: Optional[int] = None
) -> Dict[str, Any]:
    """The ``action`` message: the action taken in the state of step ``t``."""
    return {"t": validate_t(t), "action": as_vector(action, "action", action_dim)}


def step_message(
    obs: VectorLike,
    action: VectorLike,
    reward: float,
    next_obs: VectorLike,
    terminated: bool = False,
    truncated: bool = False,
    t: Optional[int] = None,
    *,
    episode_start: bool = False,
    obs_dim: Optional[int] = None,
    action_dim: Optional[int] = None,
) -> Dict[str, Any]:
    """The ``step`` message: one whole transition, in the transition-file format.

    For publishers that have the transition at once: one message per step instead of two, and
    nothing for the daemon to join. ``t`` (the step index of ``obs``) is optional on the wire,
    but with it the daemon can report duplicates and gaps. ``episode_start=True`` marks the
    first step after ``reset()``; a ``t`` that goes back is accepted with it, so a restarted
    publisher is recognised as a new run instead of being rejected as out of order.
    """
    o = as_vector(obs, "obs", obs_dim)
    n = as_vector(next_obs, "next_obs", len(o))
    msg: Dict[str, Any] = {
        "obs": o,
        "action": as_vector(action, "action", action_dim),
        "reward": _finite(reward, "reward"),
        "next_obs": n,
        "terminated": _flag(terminated, "terminated"),
        "truncated": _flag(truncated, "truncated"),
    }
    if t is not None:
        msg["t"] = validate_t(t)
    if _flag(episode_start, "episode_start"):
        msg["episode_start"] = True
    return msg


def encode_json(msg: Union[Dict[str, Any], List[Dict[str, Any]]]) -> bytes:
    """A message dict as the compact JSON bytes published with encoding ``application/json``.

    ``allow_nan=False`` is a second guard: validation already refused non-finite values.
    Python's float repr round-trips exactly, so the daemon sees the same f64 the agent had.
    """
    return json.dumps(msg, allow_nan=False, separators=(",", ":")).encode("utf-8")


@dataclass(frozen=True)
class Share:
    """One dimension's part in an :class:`Attribution`: its name (``action[j]``,
    ``delta_obs[i]`` or ``obs[i]``) and its fraction (a list's shares sum to 1)."""

    name: str
    share: float


def _shares(items: Any) -> List[Share]:
    return [Share(name=str(s["name"]), share=float(s["share"])) for s in items or []]


@dataclass(frozen=True)
class Attribution:
    """Which dimension drifted, as a GP monitor's alarm (and its incident) says.

    :attr:`outputs` are the monitor's outputs (GPAction: the action's dimensions; GPState: the
    state change's, ``delta_obs[i]``) by their share of the score over the last
    :attr:`window_steps` scored steps, largest first; :attr:`top_output` names the first.
    :attr:`inputs` are the model's input features (``obs[i]`` and ``delta_obs[i]`` for
    GPAction, ``obs[i]`` and ``action[j]`` for GPState) by how sensitive the prediction is to
    them at the alarm's step, weighted by the outputs' shares; :attr:`top_input` names the
    first (``None`` when the gradient vanished). :attr:`rise` are the outputs by how far their
    error rose against their own undrifted level, largest first; :attr:`top_rise` names the
    first (empty and ``None`` for daemons and models that do not report it).
    ``docs/wire-protocol.md`` has the details.
    """

    window_steps: int
    top_output: str
    outputs: List[Share]
    top_input: Optional[str] = None
    inputs: List[Share] = field(default_factory=list)
    rise: List[Share] = field(default_factory=list)
    top_rise: Optional[str] = None

    @classmethod
    def from_dict(cls, obj: Any) -> Optional["Attribution"]:
        """Decode the ``attribution`` field: ``None`` for null (AveStepRew, older daemons)."""
        if obj is None:
            return None
        if not isinstance(obj, Mapping):
            raise AlarmDecodeError(
                f"attribution must be a JSON object or null, got {type(obj).__name__}"
            )
        try:
            top_input = obj.get("top_input")
            top_rise = obj.get("top_rise")
            return cls(
                window_steps=int(obj["window_steps"]),
                top_output=str(obj["top_output"]),
                outputs=_shares(obj.get("outputs")),
                top_input=None if top_input is None else str(top_input),
                inputs=_shares(obj.get("inputs")),
                rise=_shares(obj.get("rise")),
                top_rise=None if top_rise is None else str(top_rise),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise AlarmDecodeError(f"attribution is malformed: {e!r}") from e


@dataclass(frozen=True)
class Alarm:
    """A drift alarm as the daemon publishes it on ``<prefix>/<agent>/alarm``.

    Fields the daemon adds in later versions land in :attr:`extra` instead of failing the
    decode, so an older client keeps working against a newer daemon.
    """

    agent: str
    monitor: str
    detector: str
    step: int
    score: float
    time: str
    t: Optional[int] = None
    raw_score: Optional[float] = None
    time_unix_ms: Optional[int] = None
    model_id: Optional[str] = None
    #: The alarm's position in the daemon's alarm log (0, 1, 2, ...; survives restarts).
    seq: Optional[int] = None
    #: What the monitor scores: ``gp-action``, ``gp-state`` or ``avg-reward-W``.
    kind: Optional[str] = None
    #: The id of the :class:`Incident` this alarm opened or was counted into.
    incident: Optional[int] = None
    #: Which dimension drifted (GP monitors); ``None`` for AveStepRew and older daemons.
    attribution: Optional[Attribution] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    _REQUIRED = ("agent", "monitor", "detector", "step", "score", "time")
    _OPTIONAL = (
        "t", "raw_score", "time_unix_ms", "model_id", "seq", "kind", "incident", "attribution",
    )

    @classmethod
    def from_json(cls, payload: Union[bytes, str]) -> "Alarm":
        """Decode one alarm; raises :class:`AlarmDecodeError` naming what is wrong."""
        try:
            obj = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as e:
            raise AlarmDecodeError(f"alarm is not valid JSON: {e}") from e
        if not isinstance(obj, dict):
            raise AlarmDecodeError(f"alarm must be a JSON object, got {type(obj).__name__}")
        return cls.from_dict(obj)

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> "Alarm":
        """Build an alarm from a decoded JSON object (as ``/alarms`` also returns them)."""
        missing = [k for k in cls._REQUIRED if k not in obj]
        if missing:
            raise AlarmDecodeError(f"alarm lacks field(s) {', '.join(missing)}")
        known = set(cls._REQUIRED) | set(cls._OPTIONAL)
        try:
            return cls(
                agent=str(obj["agent"]),
                monitor=str(obj["monitor"]),
                detector=str(obj["detector"]),
                step=int(obj["step"]),
                score=float(obj["score"]),
                time=str(obj["time"]),
                t=None if obj.get("t") is None else int(obj["t"]),
                raw_score=None if obj.get("raw_score") is None else float(obj["raw_score"]),
                time_unix_ms=None
                if obj.get("time_unix_ms") is None
                else int(obj["time_unix_ms"]),
                model_id=None if obj.get("model_id") is None else str(obj["model_id"]),
                seq=None if obj.get("seq") is None else int(obj["seq"]),
                kind=None if obj.get("kind") is None else str(obj["kind"]),
                incident=_opt(int, obj.get("incident")),
                attribution=Attribution.from_dict(obj.get("attribution")),
                extra={k: v for k, v in obj.items() if k not in known},
            )
        except (TypeError, ValueError) as e:
            raise AlarmDecodeError(f"alarm has a field of the wrong type: {e}") from e


def _opt(kind: Any, value: Any) -> Any:
    return None if value is None else kind(value)


#: An incident's states: it opens ``firing`` and ends ``resolved``.
INCIDENT_STATES = ("firing", "resolved")


@dataclass(frozen=True)
class Incident:
    """A drift incident as the daemon publishes it on ``<prefix>/<agent>/incident``.

    One per drift rather than one per detection: the first alarm of an agent and monitor opens
    it (published with :attr:`state` ``"firing"``), further alarms are counted into it
    (:attr:`count`), and it is published once more when it ends (``"resolved"``, with
    :attr:`how`: ``"score"`` when the score behaved like the reference again, ``"api"`` when an
    operator resolved it, ``"gone"`` when its agent or monitor went away) and its duration.
    Unknown fields land in :attr:`extra`, as for :class:`Alarm`.
    """

    id: int
    state: str
    agent: str
    monitor: str
    first_step: int
    first_score: float
    count: int
    #: The record's position in the daemon's alarm log (alarms and incidents share it).
    seq: Optional[int] = None
    kind: Optional[str] = None
    detector: Optional[str] = None
    model_id: Optional[str] = None
    first_t: Optional[int] = None
    opened: Optional[str] = None
    opened_unix_ms: Optional[int] = None
    last_step: Optional[int] = None
    last_score: Optional[float] = None
    peak_score: Optional[float] = None
    resolved: Optional[str] = None
    resolved_unix_ms: Optional[int] = None
    how: Optional[str] = None
    duration_steps: Optional[int] = None
    duration_ms: Optional[int] = None
    #: Which dimension drifted, as the incident's first alarm said.
    attribution: Optional[Attribution] = None
    #: The attribution of its latest alarm so far.
    last_attribution: Optional[Attribution] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    _REQUIRED = ("id", "state", "agent", "monitor", "first_step", "first_score", "count")
    _OPTIONAL: ClassVar[Dict[str, Any]] = {
        "seq": int, "kind": str, "detector": str, "model_id": str, "first_t": int,
        "opened": str, "opened_unix_ms": int, "last_step": int, "last_score": float,
        "peak_score": float, "resolved": str, "resolved_unix_ms": int, "how": str,
        "duration_steps": int, "duration_ms": int,
        "attribution": Attribution.from_dict, "last_attribution": Attribution.from_dict,
    }

    @property
    def is_firing(self) -> bool:
        return self.state == "firing"

    @property
    def is_resolved(self) -> bool:
        return self.state == "resolved"

    @classmethod
    def from_json(cls, payload: Union[bytes, str]) -> "Incident":
        """Decode one incident; raises :class:`AlarmDecodeError` naming what is wrong."""
        try:
            obj = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as e:
            raise AlarmDecodeError(f"incident is not valid JSON: {e}") from e
        if not isinstance(obj, dict):
            raise AlarmDecodeError(f"incident must be a JSON object, got {type(obj).__name__}")
        return cls.from_dict(obj)

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> "Incident":
        """Build an incident from a decoded JSON object (as ``/incidents`` also returns them)."""
        missing = [k for k in cls._REQUIRED if k not in obj]
        if missing:
            raise AlarmDecodeError(f"incident lacks field(s) {', '.join(missing)}")
        state = obj["state"]
        if state not in INCIDENT_STATES:
            raise AlarmDecodeError(f"incident state {state!r} is not firing or resolved")
        known = set(cls._REQUIRED) | set(cls._OPTIONAL)
        try:
            return cls(
                id=int(obj["id"]),
                state=str(state),
                agent=str(obj["agent"]),
                monitor=str(obj["monitor"]),
                first_step=int(obj["first_step"]),
                first_score=float(obj["first_score"]),
                count=int(obj["count"]),
                extra={k: v for k, v in obj.items() if k not in known},
                **{k: _opt(kind, obj.get(k)) for k, kind in cls._OPTIONAL.items()},
            )
        except (TypeError, ValueError) as e:
            raise AlarmDecodeError(f"incident has a field of the wrong type: {e}") from e
