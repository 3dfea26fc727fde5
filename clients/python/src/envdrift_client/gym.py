"""A gymnasium wrapper that publishes every step of an environment to the daemon.

Requires the ``gym`` extra (``pip install envdrift-client[gym]``).
"""

from __future__ import annotations

import logging
from typing import Any, Dict, List, Optional, Sequence, SupportsFloat, Tuple, Union

import gymnasium
import numpy as np
from gymnasium import spaces

from .errors import ValidationError
from .messages import DEFAULT_PREFIX, step_message, validate_agent
from .publisher import Publisher
from .recorder import PathLike, Recorder

__all__ = ["EnvdriftMonitor"]

_log = logging.getLogger(__name__)

_MESSAGES = ("state-action", "step")
_ON_ERROR = ("warn", "raise")


def _flat(space: "spaces.Space[Any]", x: Any) -> List[float]:
    # spaces.flatten gives Box values raveled and Discrete values one-hot: a fixed-length
    # float vector for any space, which is what the GP models regress on.
    out: List[float] = np.asarray(spaces.flatten(space, x), dtype=np.float64).tolist()
    return out


class EnvdriftMonitor(gymnasium.Wrapper):
    """Publishes every transition of ``env`` under ``<prefix>/<agent>/...``; one line to add:

    ``env = EnvdriftMonitor(gymnasium.make("Pendulum-v1"), agent="pendulum-1")``

    With ``messages="state-action"`` (the default) it publishes the state after ``reset()``
    with ``episode_start=True``, the action before each ``env.step``, and the next state with
    its reward, terminated and truncated after it. With ``messages="step"`` it publishes one
    ``step`` message per transition instead (half the messages), and with ``batch=N`` as well
    one binary batch of N transitions (for high step rates; alarms then lag by up to N steps,
    and :meth:`flush` or ``close()`` sends a partial batch). ``t`` counts steps over the
    wrapper's whole life, across episodes, as the daemon expects.

    Observations and actions are flattened with ``gymnasium.spaces.flatten`` (Box raveled,
    Discrete one-hot), so any space works; the lengths are fixed from the spaces up front.

    Monitoring must not break the agent: with ``on_error="warn"`` (the default) a message that
    cannot be built or sent (a NaN observation, a closed session) is logged, counted in
    :attr:`errors` and skipped, and the environment's result is returned as usual. Use
    ``on_error="raise"`` in tests and while developing an environment.

    ``record=PATH`` (or a :class:`~envdrift_client.Recorder`) also writes every transition to
    a transition file that ``envdrift train`` reads: the same flattened float64 vectors that
    are published, with the same ``t``, ``episode_start`` on the first step after each
    ``reset()``, and the last step before a ``reset()`` that cut an episode short marked
    ``truncated``. ``publish=False`` records without publishing: no Zenoh session is opened
    (:attr:`publisher` is then ``None``), for recording training data where no daemon runs. A
    recorder made from a path is the wrapper's (``close()`` closes it, and each line carries
    ``agent``); one passed in is the caller's to close. A step that cannot be recorded is
    handled per ``on_error`` like a message that cannot be sent; with ``"warn"`` the recording
    then ends its episode at the last good step and goes on with a new one from the next.
    """

    def __init__(
        self,
        env: "gymnasium.Env[Any, Any]",
        agent: str,
        *,
        publisher: Optional[Publisher] = None,
        prefix: str = DEFAULT_PREFIX,
        connect: Optional[Sequence[str]] = None,
        messages: str = "state-action",
        on_error: str = "warn",
        start_t: int = 0,
        batch: int = 1,
        record: Union[PathLike, Recorder, None] = None,
        publish: bool = True,
    ) -> None:
        super().__init__(env)
        validate_agent(agent)
        if messages not in _MESSAGES:
            raise ValidationError(f"messages must be one of {', '.join(_MESSAGES)}, got {messages!r}")
        if on_error not in _ON_ERROR:
            raise ValidationError(f"on_error must be one of {', '.join(_ON_ERROR)}, got {on_error!r}")
        if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
            raise ValidationError(f"batch must be a positive int, got {batch!r}")
        if batch > 1 and messages != "step":
            raise ValidationError("batch > 1 needs messages='step'")
        self._messages = messages
        self._batch_size = batch
        self._pending: List[Dict[str, Any]] = []
        self._on_error = on_error
        if not isinstance(publish, bool):
            raise ValidationError(f"publish must be a bool, got {publish!r}")
        if not publish and record is None:
            raise ValidationError("publish=False needs record=: the wrapper would do nothing")
        if not publish and (publisher is not None or connect is not None):
            raise ValidationError("publish=False opens no session: pass no publisher or connect")
        if isinstance(record, Recorder) and record.agent not in (None, agent):
            raise ValidationError(f"recorder is for agent {record.agent!r}, not {agent!r}")
        self.agent = agent
        obs_dim = spaces.flatdim(env.observation_space)
        action_dim = spaces.flatdim(env.action_space)
        self._owns_publisher = False
        self.publisher: Optional[Publisher] = None
        if publisher is not None:
            if publisher.agent != agent:
                raise ValidationError(
                    f"publisher is for agent {publisher.agent!r}, not {agent!r}"
                )
            self.publisher = publisher
        elif publish:
            self.publisher = Publisher(
                agent, prefix=prefix, connect=connect, obs_dim=obs_dim, action_dim=action_dim
            )
            self._owns_publisher = True
        #: Where the transitions are recorded (``record=``), or ``None``.
        self.recorder: Optional[Recorder] = None
        self._owns_recorder = False
        if isinstance(record, Recorder):
            self.recorder = record
        elif record is not None:
            try:
                self.recorder = Recorder(
                    record, agent=agent, obs_dim=obs_dim, action_dim=action_dim
                )
            except BaseException:
                if self._owns_publisher and self.publisher is not None:
                    self.publisher.close()
                raise
            self._owns_recorder = True
        # The next recorded step starts an episode: after reset(), or after a refused step.
        self._record_start = True
        #: The step index of the current observation.
        self.t = start_t
        self._started = False
        self._episode_start = True
        self._obs: Optional[List[float]] = None
        #: Messages that could not be built or sent (``on_error="warn"``).
        self.errors = 0

    def _guard(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)``, or ``None`` after handling its exception per ``on_error``."""
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - see on_error in the class docstring
            if self._on_error == "raise":
                raise
            self.errors += 1
            # Bounded logging: the first few, then one in a thousand.
            if self.errors <= 5 or self.errors % 1000 == 0:
                _log.warning(
                    "envdrift: could not %s %s of agent %r at t=%d (%d errors so far): %s",
                    "record" if what == "record" else "publish",
                    "the step" if what == "record" else what,
                    self.agent,
                    self.t,
                    self.errors,
                    e,
                )
            return None

    def reset(self, **kwargs: Any) -> Tuple[Any, Dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if self._started:
            self.t += 1
        self._started = True
        self._episode_start = True
        if self.recorder is not None and not self._record_start:
            # The episode before this reset ends with its last recorded step (truncated, if
            # the environment did not end it).
            self._guard("record", self.recorder.end_episode)
        self._record_start = True
        flat = self._guard("state", _flat, self.observation_space, obs)
        self._obs = flat
        if flat is not None and self._messages == "state-action" and self.publisher is not None:
            self._guard("state", self.publisher.state, self.t, flat, episode_start=True)
        return obs, info

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        if not self._started:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        flat_action = self._guard("action", _flat, self.action_space, action)
        publisher = self.publisher
        if flat_action is not None and self._messages == "state-action" and publisher is not None:
            self._guard("action", publisher.action, self.t, flat_action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        t0 = self.t
        self.t += 1
        flat = self._guard("state", _flat, self.observation_space, obs)
        if self.recorder is not None:
            self._record(t0, flat_action, reward, flat, terminated, truncated)
        if flat is not None and publisher is not None:
            if self._messages == "state-action":
                self._guard(
                    "state",
                    lambda: publisher.state(
                        self.t,
                        flat,
                        reward=float(reward),
                        terminated=bool(terminated),
                        truncated=bool(truncated),
                    ),
                )
            elif self._obs is not None and flat_action is not None and self._batch_size > 1:
                # Validated now, so one bad step is skipped alone rather than failing its batch.
                msg = self._guard(
                    "step",
                    step_message,
                    self._obs,
                    flat_action,
                    reward,
                    flat,
                    bool(terminated),
                    bool(truncated),
                    t0,
                    episode_start=self._episode_start,
                )
                if msg is not None:
                    self._pending.append(msg)
                if len(self._pending) >= self._batch_size:
                    self.flush()
            elif self._obs is not None and flat_action is not None:
                prev, first = self._obs, self._episode_start
                self._guard(
                    "step",
                    lambda: publisher.step(
                        prev,
                        flat_action,
                        float(reward),
                        flat,
                        bool(terminated),
                        bool(truncated),
                        t=t0,
                        episode_start=first,
                    ),
                )
        self._episode_start = False
        self._obs = flat
        return obs, reward, terminated, truncated, info

    def _record(
        self,
        t0: int,
        flat_action: Optional[List[float]],
        reward: SupportsFloat,
        flat: Optional[List[float]],
        terminated: bool,
        truncated: bool,
    ) -> None:
        recorder = self.recorder
        assert recorder is not None
        obs, ok = self._obs, None
        if obs is not None and flat_action is not None and flat is not None:
            start = self._record_start

            def record() -> bool:
                recorder.record(
                    obs,
                    flat_action,
                    float(reward),
                    flat,
                    bool(terminated),
                    bool(truncated),
                    t=t0,
                    episode_start=start,
                )
                return True

            ok = self._guard("record", record)
        if ok:
            self._record_start = False
        elif not self._record_start:
            # A hole in the recording: the episode ends at the last good step, and the next
            # good step starts a new one (a transition file has no other way to say "gap").
            self._guard("record", recorder.end_episode)
            self._record_start = True

    def flush(self) -> None:
        """Send the transitions waiting for a full batch (``batch > 1``), if any."""
        if self._pending and self.publisher is not None:
            pending, self._pending = self._pending, []
            self._guard("step batch", self.publisher.steps, pending)

    def close(self) -> None:
        try:
            self.flush()
            super().close()
        finally:
            try:
                if self._owns_recorder and self.recorder is not None:
                    self.recorder.close()
            finally:
                if self._owns_publisher and self.publisher is not None:
                    self.publisher.close()

