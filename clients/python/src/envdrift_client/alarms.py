"""Receiving the daemon's drift alarms and incidents over Zenoh.

The daemon publishes every alarm (a raw detection) on ``<prefix>/<agent>/alarm`` and, once per
drift, an :class:`~envdrift_client.Incident` on ``<prefix>/<agent>/incident``: when it opens
(``firing``) and when it ends (``resolved``). An operator's tooling wants the incidents
(:func:`subscribe_incidents`, :func:`incident_stream`); evaluations want every alarm
(:func:`subscribe_alarms`, :func:`alarm_stream`).
"""

from __future__ import annotations

import logging
import queue
from typing import Callable, Generic, Iterator, Optional, Sequence, TypeVar

import zenoh

from .config import zenoh_config
from .errors import AlarmDecodeError, ValidationError
from .messages import DEFAULT_PREFIX, Alarm, Incident, key_expr

__all__ = [
    "AlarmStream",
    "AlarmSubscription",
    "IncidentStream",
    "IncidentSubscription",
    "alarm_stream",
    "incident_stream",
    "subscribe_alarms",
    "subscribe_incidents",
]

_log = logging.getLogger(__name__)

T = TypeVar("T", Alarm, Incident)


class _Subscription(Generic[T]):
    """A live subscription to one of the daemon's keys, decoding with ``kind.from_json``."""

    _topic = ""
    _kind: "type[T]"

    def __init__(
        self,
        callback: Callable[[T], None],
        *,
        agent: str = "*",
        session: Optional[zenoh.Session] = None,
        prefix: str = DEFAULT_PREFIX,
        connect: Optional[Sequence[str]] = None,
        mode: str = "peer",
        config: Optional[zenoh.Config] = None,
    ) -> None:
        if not callable(callback):
            raise ValidationError("callback must be callable")
        self.key_expr = key_expr(prefix, agent, self._topic)
        self._callback: Callable[[T], None] = callback
        #: Messages received and handed to the callback.
        self.received = 0
        #: Samples on the key that were not a valid message.
        self.malformed = 0
        #: Exceptions the callback raised.
        self.callback_errors = 0
        if session is None:
            if config is None:
                config = zenoh_config(connect, mode=mode)
            self._session = zenoh.open(config)
            self._owns_session = True
        else:
            if connect is not None or config is not None:
                raise ValidationError("pass either session or connect/config, not both")
            self._session = session
            self._owns_session = False
        self._subscriber = self._session.declare_subscriber(self.key_expr, self._on_sample)
        self._closed = False

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            message = self._kind.from_json(sample.payload.to_bytes())
        except AlarmDecodeError as e:
            self.malformed += 1
            _log.warning("ignoring a malformed %s on %s: %s", self._topic, sample.key_expr, e)
            return
        self.received += 1
        try:
            self._callback(message)
        except Exception:  # noqa: BLE001 - see the subclasses' docstrings
            self.callback_errors += 1
            _log.exception("%s callback failed for %s", self._topic, sample.key_expr)

    def close(self) -> None:
        """Undeclare the subscriber and close the session if this subscription opened it."""
        if self._closed:
            return
        self._closed = True
        self._subscriber.undeclare()  # type: ignore[no-untyped-call]
        if self._owns_session:
            self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self: "S") -> "S":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


S = TypeVar("S", bound="_Subscription")  # type: ignore[type-arg]


class AlarmSubscription(_Subscription[Alarm]):
    """A live subscription to ``<prefix>/<agent>/alarm``; :meth:`close` (or ``with``) ends it.

    Decoding errors and exceptions raised by the callback are logged and counted
    (:attr:`malformed`, :attr:`callback_errors`) instead of propagating: they would surface on
    one of Zenoh's threads, where nobody could catch them.
    """

    _topic = "alarm"
    _kind = Alarm


class IncidentSubscription(_Subscription[Incident]):
    """A live subscription to ``<prefix>/<agent>/incident``: one :class:`Incident` when a drift
    opens one (``firing``) and one when it resolves. Errors are counted as for
    :class:`AlarmSubscription`.
    """

    _topic = "incident"
    _kind = Incident


def subscribe_alarms(
    callback: Callable[[Alarm], None],
    *,
    agent: str = "*",
    session: Optional[zenoh.Session] = None,
    prefix: str = DEFAULT_PREFIX,
    connect: Optional[Sequence[str]] = None,
    mode: str = "peer",
    config: Optional[zenoh.Config] = None,
) -> AlarmSubscription:
    """Call ``callback(alarm)`` for every alarm of ``agent`` (``"*"``: every agent).

    The callback runs on a Zenoh thread: keep it short, or hand the alarm to a queue (which is
    what :func:`alarm_stream` does).
    """
    return AlarmSubscription(
        callback,
        agent=agent,
        session=session,
        prefix=prefix,
        connect=connect,
        mode=mode,
        config=config,
    )


def subscribe_incidents(
    callback: Callable[[Incident], None],
    *,
    agent: str = "*",
    session: Optional[zenoh.Session] = None,
    prefix: str = DEFAULT_PREFIX,
    connect: Optional[Sequence[str]] = None,
    mode: str = "peer",
    config: Optional[zenoh.Config] = None,
) -> IncidentSubscription:
    """Call ``callback(incident)`` when an incident of ``agent`` (``"*"``: every agent) fires
    and when it resolves. Runs on a Zenoh thread, as :func:`subscribe_alarms`."""
    return IncidentSubscription(
        callback,
        agent=agent,
        session=session,
        prefix=prefix,
        connect=connect,
        mode=mode,
        config=config,
    )


class _Stream(Generic[T]):
    """Messages as an iterator, buffered in a bounded queue.

    ``for m in stream`` blocks until the next one; :meth:`get` takes a timeout. When the
    consumer falls behind by ``maxsize`` messages, new ones are dropped and counted in
    :attr:`dropped` rather than blocking Zenoh's thread.
    """

    _subscription: _Subscription[T]

    def __init__(self, maxsize: int, subscribe: Callable[..., _Subscription[T]],
                 **subscribe_kwargs: object) -> None:
        if maxsize < 1:
            raise ValidationError(f"maxsize must be at least 1, got {maxsize}")
        self._queue: "queue.Queue[T]" = queue.Queue(maxsize)
        #: Messages dropped because the queue was full.
        self.dropped = 0
        self._subscription = subscribe(self._offer, **subscribe_kwargs)

    def _offer(self, message: T) -> None:
        try:
            self._queue.put_nowait(message)
        except queue.Full:
            self.dropped += 1

    def get(self, timeout: Optional[float] = None) -> Optional[T]:
        """The next message, or ``None`` if none arrives within ``timeout`` seconds."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def __iter__(self) -> Iterator[T]:
        while True:
            yield self._queue.get()

    def close(self) -> None:
        """End the subscription; messages already queued can still be read with :meth:`get`."""
        self._subscription.close()

    def __enter__(self: "R") -> "R":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


R = TypeVar("R", bound="_Stream")  # type: ignore[type-arg]


class AlarmStream(_Stream[Alarm]):
    """Alarms as an iterator, buffered in a bounded queue (``maxsize``; overflow is dropped and
    counted in :attr:`dropped`)."""

    def __init__(self, maxsize: int = 1024, **subscribe_kwargs: object) -> None:
        super().__init__(maxsize, AlarmSubscription, **subscribe_kwargs)

    @property
    def subscription(self) -> AlarmSubscription:
        """The underlying subscription (its counters, its key expression)."""
        assert isinstance(self._subscription, AlarmSubscription)
        return self._subscription


class IncidentStream(_Stream[Incident]):
    """Incidents (firing, then resolved) as an iterator, buffered like :class:`AlarmStream`."""

    def __init__(self, maxsize: int = 1024, **subscribe_kwargs: object) -> None:
        super().__init__(maxsize, IncidentSubscription, **subscribe_kwargs)

    @property
    def subscription(self) -> IncidentSubscription:
        """The underlying subscription (its counters, its key expression)."""
        assert isinstance(self._subscription, IncidentSubscription)
        return self._subscription


def alarm_stream(maxsize: int = 1024, **subscribe_kwargs: object) -> AlarmStream:
    """An :class:`AlarmStream`; takes :func:`subscribe_alarms`'s keyword arguments."""
    return AlarmStream(maxsize, **subscribe_kwargs)


def incident_stream(maxsize: int = 1024, **subscribe_kwargs: object) -> IncidentStream:
    """An :class:`IncidentStream`; takes :func:`subscribe_incidents`'s keyword arguments."""
    return IncidentStream(maxsize, **subscribe_kwargs)
