"""Publishing one agent's steps to the daemon."""

from __future__ import annotations

import time
from typing import Any, Dict, Mapping, Optional, Sequence

import zenoh

from .binary import BINARY_ENCODING, pack_step_batch, validate_steps
from .config import zenoh_config
from .errors import OrderError, ValidationError
from .messages import (
    DEFAULT_PREFIX,
    VectorLike,
    action_message,
    encode_json,
    key_expr,
    state_message,
    step_message,
    validate_agent,
    validate_prefix,
    validate_t,
)

__all__ = ["Publisher"]

_BINARY = zenoh.Encoding(BINARY_ENCODING)

_CONGESTION = {
    "block": zenoh.CongestionControl.BLOCK,
    "drop": zenoh.CongestionControl.DROP,
}


class Publisher:
    """Publishes one agent's ``state``, ``action`` and ``step`` messages.

    Two ways to report a step, pick one per agent:

    * ``state`` after ``reset()`` (``episode_start=True``) and after every ``env.step``, plus
      ``action`` before it: the daemon joins state t, action t and state t+1;
    * ``step`` with the whole transition at once: half the messages, nothing to join.

    The publisher remembers the first observation and action lengths and refuses later
    messages that differ, and refuses a state whose ``t`` is not after the previous state's,
    so that a bug shows up as an exception in the agent rather than as a rejected-message count
    in the daemon. It is not thread-safe: use one per agent thread.

    ``session``: an open ``zenoh.Session`` to share (several agents in one process); when
    omitted, one is opened from :func:`~envdrift_client.zenoh_config` with ``connect``/``mode``
    and closed by :meth:`close`. ``congestion="block"`` (the default) makes ``put`` wait rather
    than lose a step when the link is saturated; ``"drop"`` favours the agent's loop over
    completeness.
    """

    def __init__(
        self,
        agent: str,
        *,
        session: Optional[zenoh.Session] = None,
        prefix: str = DEFAULT_PREFIX,
        connect: Optional[Sequence[str]] = None,
        mode: str = "peer",
        config: Optional[zenoh.Config] = None,
        congestion: str = "block",
        obs_dim: Optional[int] = None,
        action_dim: Optional[int] = None,
    ) -> None:
        self.agent = validate_agent(agent)
        self.prefix = validate_prefix(prefix)
        if congestion not in _CONGESTION:
            raise ValidationError(f"congestion must be 'block' or 'drop', got {congestion!r}")
        self._congestion = _CONGESTION[congestion]
        for name, dim in (("obs_dim", obs_dim), ("action_dim", action_dim)):
            if dim is not None and (isinstance(dim, bool) or not isinstance(dim, int) or dim < 1):
                raise ValidationError(f"{name} must be a positive int, got {dim!r}")
        self.obs_dim: Optional[int] = obs_dim
        self.action_dim: Optional[int] = action_dim
        self._last_state_t: Optional[int] = None
        self._last_step_t: Optional[int] = None
        #: Messages published so far, by topic (a batch counts its steps).
        self.sent: Dict[str, int] = {"state": 0, "action": 0, "step": 0}
        self._publishers: Dict[str, Any] = {}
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
        self._closed = False

    # -- messages ------------------------------------------------------------------------

    def state(
        self,
        t: int,
        obs: VectorLike,
        reward: Optional[float] = None,
        terminated: bool = False,
        truncated: bool = False,
        episode_start: bool = False,
    ) -> None:
        """Publish that the agent is in ``obs`` at step ``t``.

        ``reward``/``terminated``/``truncated`` describe the transition that ended here; after
        ``reset()`` pass ``episode_start=True`` and none of them.
        """
        tt = validate_t(t)
        last = self._last_state_t
        if last is not None and tt <= last and not episode_start:
            raise OrderError(
                f"state t={tt} does not come after the previous state t={last}; within an "
                "episode t grows by 1 per state (only episode_start=True may start it again)"
            )
        msg = state_message(
            tt, obs, reward, terminated, truncated, episode_start, obs_dim=self.obs_dim
        )
        self._put("state", encode_json(msg))
        if self.obs_dim is None:
            self.obs_dim = len(msg["obs"])
        self._last_state_t = tt

    def action(self, t: int, action: VectorLike) -> None:
        """Publish the action taken in the state of step ``t``."""
        msg = action_message(t, action, action_dim=self.action_dim)
        self._put("action", encode_json(msg))
        if self.action_dim is None:
            self.action_dim = len(msg["action"])

    def step(
        self,
        obs: VectorLike,
        action: VectorLike,
        reward: float,
        next_obs: VectorLike,
        terminated: bool = False,
        truncated: bool = False,
        t: Optional[int] = None,
        *,
        episode_start: bool = False,
    ) -> None:
        """Publish one whole transition (``t`` is the step index of ``obs``, optional).

        Pass ``episode_start=True`` for the first step after ``reset()``: then ``t`` may start
        again (a new run), here and in the daemon.
        """
        if t is not None and not episode_start:
            self._check_step_t(validate_t(t))
        msg = step_message(
            obs,
            action,
            reward,
            next_obs,
            terminated,
            truncated,
            t,
            episode_start=episode_start,
            obs_dim=self.obs_dim,
            action_dim=self.action_dim,
        )
        self._put("step", encode_json(msg))
        if self.obs_dim is None:
            self.obs_dim = len(msg["obs"])
        if self.action_dim is None:
            self.action_dim = len(msg["action"])
        if t is not None:
            self._last_step_t = int(t)

    def steps(self, steps: Sequence[Mapping[str, Any]], *, binary: bool = True) -> None:
        """Publish many transitions of this agent in one message.

        Each step is a mapping with ``obs``, ``action``, ``reward``, ``next_obs`` and
        optionally ``terminated``, ``truncated`` and ``t``. ``binary=True`` sends the compact
        ``envdrift-steps-v1`` batch (little-endian f64, a fraction of the JSON's size and
        parsing cost); ``binary=False`` a JSON array. The whole batch is validated before
        anything is sent, and the daemon processes it in order.
        """
        msgs = validate_steps(list(steps), self.obs_dim or 0, self.action_dim or 0)
        last = self._last_step_t
        for m in msgs:
            t = m.get("t")
            if t is not None:
                if last is not None and t <= last and not m.get("episode_start"):
                    raise OrderError(f"step t={t} does not come after the previous step t={last}")
                last = t
        if binary:
            self._publisher("step").put(pack_step_batch(msgs), encoding=_BINARY)
        else:
            self._publisher("step").put(encode_json(msgs))
        self.sent["step"] += len(msgs)
        if self.obs_dim is None:
            self.obs_dim = len(msgs[0]["obs"])
        if self.action_dim is None:
            self.action_dim = len(msgs[0]["action"])
        self._last_step_t = last

    def _check_step_t(self, t: int) -> None:
        if self._last_step_t is not None and t <= self._last_step_t:
            raise OrderError(f"step t={t} does not come after the previous step t={self._last_step_t}")

    # -- plumbing ------------------------------------------------------------------------

    def _publisher(self, topic: str) -> Any:
        pub = self._publishers.get(topic)
        if pub is None:
            if self._closed:
                raise ValidationError(f"publisher for agent {self.agent!r} is closed")
            pub = self._session.declare_publisher(
                key_expr(self.prefix, self.agent, topic),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=self._congestion,
            )
            self._publishers[topic] = pub
        return pub

    def _put(self, topic: str, payload: bytes) -> None:
        self._publisher(topic).put(payload)
        self.sent[topic] += 1

    def wait_for_subscriber(
        self, topics: Sequence[str] = ("state", "action"), timeout: float = 10.0
    ) -> bool:
        """Wait until a subscriber (the daemon) matches every topic in ``topics``.

        Zenoh delivers nothing published before the subscriber is matched, so a short-lived
        publisher (a test, a batch replay) should wait here first; a long-running agent need
        not. Returns whether all matched within ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        pubs = [self._publisher(t) for t in topics]
        while True:
            if all(p.matching_status.matching for p in pubs):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session in use (for declaring more entities on it)."""
        return self._session

    def close(self) -> None:
        """Undeclare the publishers and close the session if this publisher opened it."""
        if self._closed:
            return
        self._closed = True
        for pub in self._publishers.values():
            pub.undeclare()
        self._publishers.clear()
        if self._owns_session:
            self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> "Publisher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"Publisher(agent={self.agent!r}, prefix={self.prefix!r}, "
            f"obs_dim={self.obs_dim}, action_dim={self.action_dim}, sent={self.sent})"
        )

