"""Receiving the daemon's drift alarms over Zenoh."""

from __future__ import annotations

import logging
import queue
from typing import Callable, Iterator, Optional, Sequence

import zenoh

from .config import zenoh_config
from .errors import AlarmDecodeError, ValidationError
from .messages import DEFAULT_PREFIX, Alarm, key_expr

__all__ = ["AlarmStream", "AlarmSubscription", "alarm_stream", "subscribe_alarms"]

_log = logging.getLogger(__name__)


class AlarmSubscription:
    """A live subscription to ``<prefix>/<agent>/alarm``; :meth:`close` (or ``with``) ends it.

    Decoding errors and exceptions raised by the callback are logged and counted
    (:attr:`malformed`, :attr:`callback_errors`) instead of propagating: they would surface on
    one of Zenoh's threads, where nobody could catch them.
    """

    def __init__(
        self,
        callback: Callable[[Alarm], None],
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
        self.key_expr = key_expr(prefix, agent, "alarm")
        self._callback = callback
        #: Alarms received and handed to the callback.
        self.received = 0
        #: Samples on the alarm key that were not a valid alarm.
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
            alarm = Alarm.from_json(sample.payload.to_bytes())
        except AlarmDecodeError as e:
            self.malformed += 1
            _log.warning("ignoring a malformed alarm on %s: %s", sample.key_expr, e)
            return
        self.received += 1
        try:
            self._callback(alarm)
        except Exception:  # noqa: BLE001 - see the class docstring
            self.callback_errors += 1
            _log.exception("alarm callback failed for %s", sample.key_expr)

    def close(self) -> None:
        """Undeclare the subscriber and close the session if this subscription opened it."""
        if self._closed:
            return
        self._closed = True
        self._subscriber.undeclare()  # type: ignore[no-untyped-call]
        if self._owns_session:
            self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> "AlarmSubscription":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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


class AlarmStream:
    """Alarms as an iterator, buffered in a bounded queue.

    ``for alarm in stream`` blocks until the next alarm; :meth:`get` takes a timeout. When the
    consumer falls behind by ``maxsize`` alarms, new ones are dropped and counted in
    :attr:`dropped` rather than blocking Zenoh's thread.
    """

    def __init__(self, maxsize: int = 1024, **subscribe_kwargs: object) -> None:
        if maxsize < 1:
            raise ValidationError(f"maxsize must be at least 1, got {maxsize}")
        self._queue: "queue.Queue[Alarm]" = queue.Queue(maxsize)
        #: Alarms dropped because the queue was full.
        self.dropped = 0
        self._subscription = AlarmSubscription(self._offer, **subscribe_kwargs)  # type: ignore[arg-type]

    def _offer(self, alarm: Alarm) -> None:
        try:
            self._queue.put_nowait(alarm)
        except queue.Full:
            self.dropped += 1

    def get(self, timeout: Optional[float] = None) -> Optional[Alarm]:
        """The next alarm, or ``None`` if none arrives within ``timeout`` seconds."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def __iter__(self) -> Iterator[Alarm]:
        while True:
            yield self._queue.get()

    @property
    def subscription(self) -> AlarmSubscription:
        """The underlying subscription (its counters, its key expression)."""
        return self._subscription

    def close(self) -> None:
        """End the subscription; alarms already queued can still be read with :meth:`get`."""
        self._subscription.close()

    def __enter__(self) -> "AlarmStream":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def alarm_stream(maxsize: int = 1024, **subscribe_kwargs: object) -> AlarmStream:
    """An :class:`AlarmStream`; takes :func:`subscribe_alarms`'s keyword arguments."""
    return AlarmStream(maxsize, **subscribe_kwargs)
