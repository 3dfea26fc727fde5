"""EnvdriftMonitor's sequencing and error handling, with a recording publisher (no network)."""

from __future__ import annotations

import logging
from typing import Any, List, Optional, Tuple

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from envdrift_client import EnvdriftMonitor, NonFiniteError, Publisher, ValidationError
from envdrift_client.messages import action_message, state_message, step_message


class Recorder:
    """Duck-types Publisher: validates like it and records (topic, message) pairs."""

    def __init__(self, agent: str) -> None:
        self.agent = agent
        self.sent: List[Tuple[str, dict]] = []
        self.closed = False

    def state(self, t: int, obs: Any, **kw: Any) -> None:
        self.sent.append(("state", state_message(t, obs, **kw)))

    def action(self, t: int, action: Any) -> None:
        self.sent.append(("action", action_message(t, action)))

    def step(self, *args: Any, **kw: Any) -> None:
        self.sent.append(("step", step_message(*args, **kw)))

    def close(self) -> None:
        self.closed = True


class Walk(gymnasium.Env):
    """obs = position (2-D); action in Discrete(3) moves it; a NaN appears when asked."""

    def __init__(self, episode: int = 3, nan_at: Optional[int] = None) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = spaces.Discrete(3)
        self.episode, self.nan_at, self.n, self.total = episode, nan_at, 0, 0

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
        super().reset(seed=seed)
        self.n = 0
        self.pos = np.zeros(2)
        return self.pos.copy(), {}

    def step(self, action: Any) -> Any:
        self.n += 1
        self.total += 1
        self.pos = self.pos + (int(action) - 1)
        obs = self.pos.copy()
        if self.total == self.nan_at:
            obs[1] = np.nan
        return obs, -float(self.n), self.n >= self.episode, False, {}


def make(messages: str = "state-action", **env_kw: Any) -> Tuple[EnvdriftMonitor, Recorder]:
    rec = Recorder("walk")
    env = EnvdriftMonitor(Walk(**env_kw), agent="walk", publisher=rec, messages=messages,  # type: ignore[arg-type]
                          on_error="raise")
    return env, rec


def test_state_action_sequence_across_episodes() -> None:
    env, rec = make()
    for _ in range(2):
        env.reset()
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(2)
            done = term or trunc
    topics = [t for t, _ in rec.sent]
    assert topics == ["state"] + ["action", "state"] * 3 + ["state"] + ["action", "state"] * 3
    states = [m for t, m in rec.sent if t == "state"]
    assert [s["t"] for s in states] == [0, 1, 2, 3, 4, 5, 6, 7]
    assert [s.get("episode_start") for s in states] == [True, False, False, False] * 2
    assert states[3]["terminated"] is True and states[3]["reward"] == -3.0
    actions = [m for t, m in rec.sent if t == "action"]
    assert [a["t"] for a in actions] == [0, 1, 2, 4, 5, 6]
    assert actions[0]["action"] == [0.0, 0.0, 1.0]  # Discrete(3) is one-hot
    env.close()
    assert not rec.closed  # a publisher passed in belongs to the caller


def test_step_messages() -> None:
    env, rec = make(messages="step")
    env.reset()
    env.step(2)
    env.step(0)
    assert rec.sent == [
        ("step", {"obs": [0.0, 0.0], "action": [0.0, 0.0, 1.0], "reward": -1.0,
                  "next_obs": [1.0, 1.0], "terminated": False, "truncated": False, "t": 0,
                  "episode_start": True}),
        ("step", {"obs": [1.0, 1.0], "action": [1.0, 0.0, 0.0], "reward": -2.0,
                  "next_obs": [0.0, 0.0], "terminated": False, "truncated": False, "t": 1}),
    ]


def test_nan_observation_raises_in_raise_mode() -> None:
    env, _ = make(nan_at=2)
    env.reset()
    env.step(1)
    with pytest.raises(NonFiniteError, match=r"obs\[1\]"):
        env.step(1)


def test_nan_observation_is_logged_and_skipped_in_warn_mode(caplog: pytest.LogCaptureFixture) -> None:
    rec = Recorder("walk")
    env = EnvdriftMonitor(Walk(nan_at=2), agent="walk", publisher=rec)  # type: ignore[arg-type]
    env.reset()
    with caplog.at_level(logging.WARNING, logger="envdrift_client.gym"):
        returned = [env.step(1)[0] for _ in range(3)]
    assert env.errors == 1
    assert "obs[1]" in caplog.text
    states = [m["t"] for t, m in rec.sent if t == "state"]
    assert states == [0, 1, 3]  # t=2 was skipped, the stream goes on
    assert np.isnan(returned[1][1])  # the agent still gets what the env returned


def test_step_before_reset_and_bad_options() -> None:
    env, _ = make()
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(1)
    with pytest.raises(ValidationError, match="messages"):
        EnvdriftMonitor(Walk(), agent="walk", publisher=Recorder("walk"), messages="x")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="on_error"):
        EnvdriftMonitor(Walk(), agent="walk", publisher=Recorder("walk"), on_error="x")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="not 'other'"):
        EnvdriftMonitor(Walk(), agent="other", publisher=Recorder("walk"))  # type: ignore[arg-type]


def test_owned_publisher_is_closed_with_the_env(port: int) -> None:
    env = EnvdriftMonitor(Walk(), agent="walk", connect=[f"tcp/127.0.0.1:{port}"])
    assert isinstance(env.publisher, Publisher)
    assert env.publisher.obs_dim == 2 and env.publisher.action_dim == 3
    env.close()
    assert env.publisher._closed


def test_binary_batches_from_the_wrapper() -> None:
    rec = Recorder("walk")
    batches: List[List[dict]] = []
    rec.steps = lambda steps: batches.append(list(steps))  # type: ignore[attr-defined]
    env = EnvdriftMonitor(Walk(episode=100), agent="walk", publisher=rec, messages="step",  # type: ignore[arg-type]
                          batch=4, on_error="raise")
    env.reset()
    for _ in range(10):
        env.step(2)
    assert [len(b) for b in batches] == [4, 4]
    env.close()
    assert [len(b) for b in batches] == [4, 4, 2]
    assert [s["t"] for b in batches for s in b] == list(range(10))
    # The first step after reset() says so: a restarted process is a new run to the daemon.
    assert [s.get("episode_start", False) for b in batches for s in b] == [True] + [False] * 9
    with pytest.raises(ValidationError, match="batch"):
        EnvdriftMonitor(Walk(), agent="walk", publisher=Recorder("walk"), batch=2)  # type: ignore[arg-type]
