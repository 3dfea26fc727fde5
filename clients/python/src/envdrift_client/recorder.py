"""Recording an agent's transitions to the file ``envdrift train`` reads.

The file is the daemon's one transition-file format (``docs/data-format.md``): JSON Lines, one
transition per line, with gymnasium's names. ``envdrift train --data``, ``train --reference``,
``calibrate --reference``, ``replay --data`` and ``eval --data`` read it, and every line is
also a valid ``step`` message (``docs/wire-protocol.md``).
"""

from __future__ import annotations

import json
import os
from types import TracebackType
from typing import IO, Any, Dict, List, Optional, Type, Union

from .errors import OrderError, ValidationError
from .messages import VectorLike, step_message, validate_agent, validate_t

__all__ = ["Recorder"]

PathLike = Union[str, "os.PathLike[str]"]


class Recorder:
    """Writes one agent's transitions to a JSON Lines transition file.

    ``with Recorder("train.jsonl") as rec: rec.record(obs, action, reward, next_obs,
    terminated, truncated)`` once per ``env.step``, then ``envdrift train --data train.jsonl``.
    Each line is ``{"obs", "action", "reward", "next_obs", "terminated", "truncated"}``, then
    ``"agent"`` when ``agent`` is given, ``"t"``, and ``"episode_start": true`` on the first
    step of an episode (omitted when false, as ``envdrift sim`` omits it). Floats are written in
    Python's shortest round-trip form, so ``envdrift`` reads back the same float64 values.

    Episode boundaries, which the Rust side takes from ``terminated``/``truncated`` alone
    (after such a line, the next starts from a state after ``reset()``):

    * a step starts an episode (``episode_start``) if it is the first one recorded, or follows
      a step that was ``terminated`` or ``truncated``, or follows :meth:`end_episode`, or is
      recorded with ``episode_start=True``;
    * a step that starts an episode while the previous one did not end it (the agent reset the
      environment mid-episode) marks the previous step ``truncated``: the episode was cut, and
      the file says so. To make that possible the latest step is held back until the next
      :meth:`record`, :meth:`end_episode` or :meth:`close`;
    * within an episode a step must start where the previous one ended (``obs`` equal to the
      previous ``next_obs``); a step that does not is refused with a :class:`ValidationError`
      that says to pass ``episode_start=True`` after a reset (``check_continuity=False`` turns
      this off, for an agent whose observations are transformed between steps).

    ``t`` is the step index of ``obs`` in the run: by default ``start_t`` for the first step and
    one more for every further step, across episodes (as ``envdrift sim`` numbers its lines).
    An explicit ``t`` (the gymnasium wrapper passes the ``t`` it publishes, so that a line and
    the daemon's alarm name the same step) must grow from step to step, except on a step that
    starts an episode, the daemon's rule for ``step`` messages.

    Everything is checked before anything is written, with the rules the daemon applies: a NaN
    or an infinity in ``obs``, ``action``, ``next_obs`` or ``reward``
    (:class:`~envdrift_client.NonFiniteError`), an empty or 2-D vector or a length that differs
    from the first step's (:class:`~envdrift_client.DimensionError`), a ``t`` that does not grow
    (:class:`~envdrift_client.OrderError`); every one is a ``ValueError`` whose message names the
    field, the index and the step. A refused step writes nothing and changes nothing: the
    recorder goes on as if it had not been called.

    Durability: each line is written whole, in one write, and flushed to the operating system
    as soon as it is final (when the next step is recorded, at :meth:`end_episode` and at
    :meth:`close`), so an interrupted process leaves a file of whole lines that ``envdrift``
    reads, missing at most its last step. There is no ``fsync``: a crash of the machine itself
    may lose what the OS had not yet written. The file is created or truncated when the
    recorder is made. A recorder is for one agent's run in one thread.

    Vectors may be lists, tuples or 1-D numpy arrays of any real dtype, or a single number for a
    one-dimensional action (it becomes ``[x]``); all are written as float64.
    """

    def __init__(
        self,
        path: PathLike,
        *,
        agent: Optional[str] = None,
        start_t: int = 0,
        obs_dim: Optional[int] = None,
        action_dim: Optional[int] = None,
        check_continuity: bool = True,
    ) -> None:
        #: Refuse a step whose ``obs`` is not the previous step's ``next_obs`` within an
        #: episode (a reset not marked); off for agents that transform observations between
        #: steps in a way that breaks the equality.
        self.check_continuity = check_continuity
        self.agent: Optional[str] = None if agent is None else validate_agent(agent)
        self._next_t = validate_t(start_t, "start_t")
        for name, dim in (("obs_dim", obs_dim), ("action_dim", action_dim)):
            if dim is not None and (isinstance(dim, bool) or not isinstance(dim, int) or dim < 1):
                raise ValidationError(f"{name} must be a positive int, got {dim!r}")
        #: Observation and action lengths: given, or fixed by the first step.
        self.obs_dim: Optional[int] = obs_dim
        self.action_dim: Optional[int] = action_dim
        self.path = os.fspath(path)
        self._file: Optional[IO[bytes]] = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        # The latest step, held back so that a reset can still mark it truncated.
        self._pending: Optional[Dict[str, Any]] = None
        self._last_t: Optional[int] = None
        self._start_next = True
        #: Steps recorded so far (the one held back included).
        self.steps = 0
        #: Episodes begun so far.
        self.episodes = 0
        #: Lines written to the file so far.
        self.lines = 0

    # -- recording -----------------------------------------------------------------------

    def record(
        self,
        obs: VectorLike,
        action: VectorLike,
        reward: float,
        next_obs: VectorLike,
        terminated: bool = False,
        truncated: bool = False,
        *,
        t: Optional[int] = None,
        episode_start: Optional[bool] = None,
    ) -> None:
        """Record one transition: in ``obs`` the agent took ``action``, got ``reward`` and the
        environment moved to ``next_obs`` (``terminated``/``truncated`` as ``env.step`` says).

        ``episode_start``: ``None`` (the default) works it out (see the class docstring);
        ``True`` says this is the first step after a ``reset()``; ``False`` says it is not,
        which is how to start recording in the middle of an episode. ``t``: the step index of
        ``obs``, by default one more than the previous step's.
        """
        file = self._open_file()
        step = self.steps
        start = self._start_next if episode_start is None else episode_start
        tt = self._next_t if t is None else t
        where = f"{self.path}: step {step}"
        try:
            msg = step_message(
                obs,
                action,
                reward,
                next_obs,
                terminated,
                truncated,
                tt,
                episode_start=start,
                obs_dim=self.obs_dim,
                action_dim=self.action_dim,
            )
        except ValidationError as e:
            raise type(e)(f"{where} (t={tt!r}): {e}") from e
        tt = msg["t"]
        where = f"{where} (t={tt})"
        start = bool(msg.get("episode_start", False))
        last = self._last_t
        if last is not None and tt <= last and not (start or self._start_next):
            raise OrderError(
                f"{where}: t does not come after the previous step's t={last}; within an "
                "episode t must grow (only a step that starts an episode may start it again)"
            )
        pending = self._pending
        if (
            self.check_continuity
            and pending is not None
            and not start
            and not self._ended(pending)
        ):
            prev: List[float] = pending["next_obs"]
            if msg["obs"] != prev:
                i = next(
                    (i for i, (a, b) in enumerate(zip(msg["obs"], prev)) if a != b), 0
                )
                raise ValidationError(
                    f"{where}: obs does not continue the previous step (obs[{i}] is "
                    f"{msg['obs'][i]!r}, the previous next_obs[{i}] was {prev[i]!r}); a "
                    "transition starts where the last one ended. After a reset(), pass "
                    "episode_start=True (or call end_episode() before it)"
                )
        line: Dict[str, Any] = {
            "obs": msg["obs"],
            "action": msg["action"],
            "reward": msg["reward"],
            "next_obs": msg["next_obs"],
            "terminated": msg["terminated"],
            "truncated": msg["truncated"],
        }
        if self.agent is not None:
            line["agent"] = self.agent
        line["t"] = tt
        if start:
            line["episode_start"] = True
        # Accepted: from here on nothing can fail but the write itself.
        if pending is not None:
            if start and not self._ended(pending):
                pending = dict(pending, truncated=True)  # reset mid-episode: the episode was cut
            self._write(file, pending)
        self._pending = line
        if self.obs_dim is None:
            self.obs_dim = len(line["obs"])
        if self.action_dim is None:
            self.action_dim = len(line["action"])
        self.steps += 1
        if start:
            self.episodes += 1
        self._last_t = tt
        self._next_t = tt + 1
        self._start_next = self._ended(line)

    def end_episode(self) -> None:
        """The episode ends with the last recorded step (call it before a ``reset()`` that
        cuts an episode short): that step is marked ``truncated`` unless it was already
        ``terminated`` or ``truncated``, and written. The next step starts an episode.
        """
        file = self._open_file()
        pending = self._pending
        if pending is not None:
            if not self._ended(pending):
                pending = dict(pending, truncated=True)
            self._write(file, pending)
            self._pending = None
        self._start_next = True

    def close(self) -> None:
        """Write the last step as it was recorded and close the file. Closing twice is fine."""
        file = self._file
        if file is None:
            return
        try:
            if self._pending is not None:
                self._write(file, self._pending)
                self._pending = None
        finally:
            self._file = None
            file.close()

    @property
    def closed(self) -> bool:
        return self._file is None

    @property
    def t(self) -> Optional[int]:
        """The ``t`` of the last recorded step, or ``None`` before the first."""
        return self._last_t

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(
        self,
        exc_type: Optional[Type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"Recorder({self.path!r}, agent={self.agent!r}, steps={self.steps}, {state})"

    # -- internals -----------------------------------------------------------------------

    @staticmethod
    def _ended(line: Dict[str, Any]) -> bool:
        return bool(line["terminated"] or line["truncated"])

    def _open_file(self) -> IO[bytes]:
        if self._file is None:
            raise ValueError(f"the recorder of {self.path} is closed")
        return self._file

    def _write(self, file: IO[bytes], line: Dict[str, Any]) -> None:
        # One write of the whole line, then a flush: the OS never holds half a line of ours
        # (allow_nan=False is a second guard; validation already refused non-finite values).
        data = json.dumps(line, allow_nan=False, separators=(",", ":")).encode("utf-8") + b"\n"
        file.write(data)
        file.flush()
        self.lines += 1
