"""Recorder: the transition files ``envdrift train`` reads, written from Python.

Unit tests of the format, the episode boundaries and the refusal of bad values need no binary;
the end-to-end test records a gymnasium Pendulum run, trains a GPAction model on it with the
real ``envdrift train``, serves it with ``envdrift serve`` on free loopback ports (Zenoh
``tcp/127.0.0.1``, multicast scouting off) and sees the daemon score the steps a wrapped
environment publishes, without a file written by hand. The binary comes from ``ENVDRIFT_BIN``
as in ``test_daemon_e2e.py``; without it that test skips, except under CI (``CI=true``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any, Dict, Iterator, List, NamedTuple, Optional, Tuple

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from envdrift_client import (
    DimensionError,
    EnvdriftMonitor,
    NonFiniteError,
    OrderError,
    Recorder,
    ValidationError,
)
from envdrift_client.messages import step_message

from conftest import free_port

ROOT = Path(__file__).resolve().parents[3]


def lines(path: Path) -> List[Dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# -- format ------------------------------------------------------------------------------


def test_lines_are_the_transition_file_format(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path, agent="pend-1") as rec:
        rec.record([0.1, 1 / 3], np.array([0.5], dtype=np.float32), -1.25, (0.2, 5e-324))
        rec.record(np.array([0.2, 5e-324]), 2, np.float64(-0.5), np.array([0.3, 0.0]),
                   terminated=np.bool_(True), truncated=False)  # type: ignore[arg-type]
    assert rec.closed and rec.steps == 2 and rec.episodes == 1 and rec.lines == 2
    text = path.read_text()
    assert text.endswith("\n") and text.count("\n") == 2
    first, second = text.splitlines()
    # Field order as the Rust writer (crates/core/src/data/jsonl.rs) writes it; compact JSON.
    assert first == (
        '{"obs":[0.1,0.3333333333333333],"action":[0.5],"reward":-1.25,'
        '"next_obs":[0.2,5e-324],"terminated":false,"truncated":false,"agent":"pend-1",'
        '"t":0,"episode_start":true}'
    )
    # A scalar action is a 1-vector; episode_start is omitted when false, as envdrift sim does.
    assert json.loads(second) == {
        "obs": [0.2, 5e-324], "action": [2.0], "reward": -0.5, "next_obs": [0.3, 0.0],
        "terminated": True, "truncated": False, "agent": "pend-1", "t": 1,
    }
    # float32 values are written as the float64 they widen to, bit for bit.
    assert json.loads(first)["action"][0] == float(np.float32(0.5))
    # Every line is also a valid step message (the wire protocol's), value for value.
    for line in lines(path):
        msg = {k: v for k, v in line.items() if k != "agent"}
        assert step_message(**{k: msg[k] for k in ("obs", "action", "reward", "next_obs",
                                                   "terminated", "truncated", "t")},
                            episode_start=msg.get("episode_start", False)) == msg


def test_floats_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(50, 3)) * 10.0 ** rng.integers(-300, 300, size=(50, 3))
    path = tmp_path / "run.jsonl"
    with Recorder(path) as rec:
        for i in range(49):
            rec.record(obs[i], [obs[i, 0]], float(obs[i, 1]), obs[i + 1])
    back = lines(path)
    assert [row["obs"] for row in back] == obs[:49].tolist()
    assert [row["next_obs"] for row in back] == obs[1:].tolist()
    assert [row["t"] for row in back] == list(range(49))
    assert all("agent" not in row for row in back)


# -- episode boundaries ------------------------------------------------------------------


def walk(rec: Recorder, n: int, *, start: float = 0.0, end: str = "", **kw: Any) -> float:
    """``n`` steps of a 1-D walk from ``start``; the last one ``terminated``/``truncated``."""
    x = start
    for i in range(n):
        last = i == n - 1
        rec.record([x], [1.0], -1.0, [x + 1.0], terminated=last and end == "terminated",
                   truncated=last and end == "truncated", **(kw if i == 0 else {}))
        x += 1.0
    return x


def test_episode_start_follows_every_end_and_t_counts_across_episodes(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path, start_t=10) as rec:
        walk(rec, 3, end="terminated")
        walk(rec, 2, start=100.0, end="truncated")
        walk(rec, 2, start=200.0)
    rows = lines(path)
    assert [r["t"] for r in rows] == [10, 11, 12, 13, 14, 15, 16]
    assert [r.get("episode_start", False) for r in rows] == [
        True, False, False, True, False, True, False]
    assert [(r["terminated"], r["truncated"]) for r in rows] == [
        (False, False), (False, False), (True, False),
        (False, False), (False, True),
        (False, False), (False, False),  # the run ended here: the last step is as recorded
    ]
    assert rec.episodes == 3


def test_a_reset_mid_episode_marks_the_cut_step_truncated(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path) as rec:
        walk(rec, 3)
        walk(rec, 2, start=50.0, episode_start=True)  # reset() without an end flag
        walk(rec, 2, start=52.0, end="terminated")  # the same episode goes on, and ends
        rec.end_episode()  # the episode already ended: nothing changes
        rec.end_episode()
        walk(rec, 2, start=90.0)
        rec.end_episode()  # cut short by the caller
        walk(rec, 1, start=0.0)
    rows = lines(path)
    assert [r["t"] for r in rows] == list(range(10))
    assert [r.get("episode_start", False) for r in rows] == [
        True, False, False, True, False, False, False, True, False, True]
    assert [r["truncated"] for r in rows] == [
        False, False, True, False, False, False, False, False, True, False]
    assert [r["terminated"] for r in rows] == [False] * 6 + [True] + [False] * 3
    assert rec.episodes == 4


def test_a_step_that_does_not_continue_the_last_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path) as rec:
        rec.record([0.0, 1.0], [0.0], 0.0, [0.5, 1.5])
        with pytest.raises(ValidationError, match=r"step 1 \(t=1\): obs does not continue.*"
                           r"obs\[0\] is 9\.0.*next_obs\[0\] was 0\.5.*episode_start=True"):
            rec.record([9.0, 1.5], [0.0], 0.0, [9.5, 2.0])
        rec.record([0.5, 1.5], [0.0], 0.0, [1.0, 2.0])
        # Starting to record mid-episode: episode_start=False on the first step is allowed.
    with Recorder(tmp_path / "mid.jsonl") as mid:
        mid.record([3.0], [0.0], 0.0, [4.0], episode_start=False)
    assert lines(tmp_path / "mid.jsonl") == [
        {"obs": [3.0], "action": [0.0], "reward": 0.0, "next_obs": [4.0], "terminated": False,
         "truncated": False, "t": 0}]
    assert [r["t"] for r in lines(path)] == [0, 1]


def test_explicit_t_must_grow_within_an_episode(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path) as rec:
        rec.record([0.0], [0.0], 0.0, [1.0], t=5)
        rec.record([1.0], [0.0], 0.0, [2.0], t=7)  # gaps are allowed, as on the wire
        with pytest.raises(OrderError, match=r"step 2 \(t=7\).*previous step's t=7"):
            rec.record([2.0], [0.0], 0.0, [3.0], t=7)
        rec.record([2.0], [0.0], 0.0, [3.0])  # default: one more than the last
        rec.record([0.0], [0.0], 0.0, [1.0], t=0, episode_start=True)  # a new run may go back
        with pytest.raises(ValidationError, match=r"step 4 \(t=-1\): t must be in \[0, 2\*\*64\)"):
            rec.record([1.0], [0.0], 0.0, [2.0], t=-1)
    assert [r["t"] for r in lines(path)] == [5, 7, 8, 0]


# -- refusing what the daemon would refuse --------------------------------------------------


@pytest.mark.parametrize(
    "field, kwargs, pattern, error",
    [
        ("obs", {"obs": [0.0, math.nan]}, r"obs\[1\] is nan", NonFiniteError),
        ("next_obs", {"next_obs": np.array([0.0, np.inf])}, r"next_obs\[1\] is inf", NonFiniteError),
        ("action", {"action": -math.inf}, r"action\[0\] is -inf", NonFiniteError),
        ("reward", {"reward": math.nan}, r"reward is nan", NonFiniteError),
        ("obs", {"obs": [0.0, 0.0, 0.0], "next_obs": [0.0, 0.0, 0.0]},
         r"obs has 3 values, expected 2", DimensionError),
        ("next_obs", {"next_obs": [0.0]}, r"next_obs has 1 values, expected 2", DimensionError),
        ("action", {"action": [0.0, 1.0]}, r"action has 2 values, expected 1", DimensionError),
        ("obs", {"obs": np.zeros((1, 2))}, r"obs must be 1-D", DimensionError),
        ("action", {"action": []}, r"action is empty", DimensionError),
        ("reward", {"reward": "1"}, r"reward must be a real number", ValidationError),
        ("terminated", {"terminated": 1}, r"terminated must be a bool", ValidationError),
    ],
)
def test_bad_values_are_refused_naming_field_and_step_and_leave_the_file_readable(
    tmp_path: Path, field: str, kwargs: Dict[str, Any], pattern: str, error: type
) -> None:
    path = tmp_path / "run.jsonl"
    with Recorder(path) as rec:
        rec.record([0.0, 0.0], [0.0], 0.0, [1.0, 1.0])
        rec.record([1.0, 1.0], [0.0], 0.0, [2.0, 2.0])
        step: Dict[str, Any] = {"obs": [2.0, 2.0], "action": [0.0], "reward": 0.0,
                                "next_obs": [3.0, 3.0], "terminated": False, "truncated": False}
        step.update(kwargs)
        with pytest.raises(error, match=rf"run\.jsonl: step 2 \(t=2\): {pattern}") as info:
            rec.record(**step)
        assert isinstance(info.value, ValueError) and field in str(info.value)
        assert rec.steps == 2  # nothing changed: the next good step is step 2
        rec.record([2.0, 2.0], [0.0], 0.0, [3.0, 3.0])
    rows = lines(path)
    assert [r["t"] for r in rows] == [0, 1, 2]
    assert all(len(r["obs"]) == 2 and len(r["action"]) == 1 for r in rows)


def test_dimensions_given_up_front_and_bad_options(tmp_path: Path) -> None:
    with Recorder(tmp_path / "a.jsonl", obs_dim=3, action_dim=1) as rec:
        with pytest.raises(DimensionError, match=r"step 0 \(t=0\): obs has 2 values, expected 3"):
            rec.record([0.0, 0.0], [0.0], 0.0, [0.0, 0.0])
    with pytest.raises(ValidationError, match="agent name"):
        Recorder(tmp_path / "b.jsonl", agent="a/b")
    with pytest.raises(ValidationError, match="obs_dim"):
        Recorder(tmp_path / "c.jsonl", obs_dim=0)
    with pytest.raises(ValidationError, match="start_t"):
        Recorder(tmp_path / "d.jsonl", start_t=-1)


# -- durability ----------------------------------------------------------------------------


def test_whole_lines_reach_the_file_as_soon_as_they_are_final(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    rec = Recorder(path)
    assert path.read_text() == ""  # created (or truncated) at once
    walk(rec, 5)
    # The latest step is held back (a reset may still mark it truncated); the rest is on disk,
    # in whole lines, without close(): what an interrupted run leaves.
    text = path.read_text()
    assert text.endswith("\n") and [r["t"] for r in lines(path)] == [0, 1, 2, 3]
    rec.end_episode()
    assert [r["t"] for r in lines(path)] == [0, 1, 2, 3, 4] and lines(path)[-1]["truncated"]
    walk(rec, 2, start=0.0)
    rec.close()
    rec.close()  # twice is fine
    assert [r["t"] for r in lines(path)] == [0, 1, 2, 3, 4, 5, 6]
    with pytest.raises(ValueError, match="closed"):
        rec.record([0.0], [0.0], 0.0, [0.0])
    with pytest.raises(ValueError, match="closed"):
        rec.end_episode()


def test_an_exception_in_the_with_block_still_writes_what_was_recorded(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    with pytest.raises(RuntimeError):
        with Recorder(path) as rec:
            walk(rec, 3)
            raise RuntimeError("the agent crashed")
    assert [r["t"] for r in lines(path)] == [0, 1, 2]


# -- the gymnasium wrapper's record= -------------------------------------------------------


class Walk(gymnasium.Env):  # type: ignore[type-arg]
    """obs = position (2-D); Discrete(3) moves it; episodes of ``episode`` steps; NaN on ask."""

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


class StepSink:
    """Duck-types Publisher for ``messages="step"``: keeps the step messages (no network)."""

    def __init__(self, agent: str) -> None:
        self.agent = agent
        self.sent: List[Dict[str, Any]] = []
        self.closed = False

    def step(self, *args: Any, **kw: Any) -> None:
        self.sent.append(step_message(*args, **kw))

    def close(self) -> None:
        self.closed = True


def run(env: EnvdriftMonitor, actions: List[Tuple[int, bool]]) -> None:
    """Steps ``env`` with each action; ``True`` after one means reset() right after it."""
    env.reset()
    for a, reset in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated or reset:
            env.reset()


def test_the_wrapper_records_what_it_publishes(tmp_path: Path) -> None:
    path = tmp_path / "walk.jsonl"
    sink = StepSink("walk")
    env = EnvdriftMonitor(Walk(), agent="walk", publisher=sink, messages="step",  # type: ignore[arg-type]
                          record=path, on_error="raise")
    # Two whole episodes, then one cut short by a reset after two steps, then two steps.
    run(env, [(2, False)] * 6 + [(0, False), (1, True), (2, False), (2, False)])
    assert env.recorder is not None and env.recorder.steps == 10
    env.close()
    assert env.recorder.closed and not sink.closed  # the path's recorder is the wrapper's
    rows = lines(path)
    assert len(rows) == len(sink.sent) == 10
    for row, msg in zip(rows, sink.sent):
        # The same values and the same t as published, plus the agent; the step cut short by
        # the reset is truncated in the file (the wire has episode_start for that instead).
        assert {k: v for k, v in row.items() if k not in ("agent", "truncated")} == {
            k: v for k, v in msg.items() if k != "truncated"}
        assert row["agent"] == "walk"
    assert [r["t"] for r in rows] == [0, 1, 2, 4, 5, 6, 8, 9, 11, 12]  # a reset takes a t
    assert [r.get("episode_start", False) for r in rows] == [
        True, False, False] * 2 + [True, False, True, False]
    assert [r["truncated"] for r in rows] == [False] * 7 + [True, False, False]
    assert [r["terminated"] for r in rows] == [False, False, True] * 2 + [False] * 4
    assert rows[0]["action"] == [0.0, 0.0, 1.0]  # Discrete(3) is one-hot, as published


def test_recording_without_publishing_opens_no_session(tmp_path: Path) -> None:
    path = tmp_path / "walk.jsonl"
    with Recorder(path) as rec:
        env = EnvdriftMonitor(Walk(), agent="walk", record=rec, publish=False, on_error="raise")
        assert env.publisher is None and env.recorder is rec
        run(env, [(2, False)] * 4)
        env.close()
        assert not rec.closed  # a recorder passed in is the caller's
    rows = lines(path)
    assert [r["t"] for r in rows] == [0, 1, 2, 4]
    assert all("agent" not in r for r in rows)  # the caller's recorder has no agent
    with pytest.raises(ValidationError, match="needs record="):
        EnvdriftMonitor(Walk(), agent="walk", publish=False)
    with pytest.raises(ValidationError, match="opens no session"):
        EnvdriftMonitor(Walk(), agent="walk", publish=False, record=tmp_path / "x.jsonl",
                        connect=["tcp/127.0.0.1:7447"])
    with pytest.raises(ValidationError, match="recorder is for agent 'other'"):
        with Recorder(tmp_path / "y.jsonl", agent="other") as other:
            EnvdriftMonitor(Walk(), agent="walk", publish=False, record=other)


def test_a_step_that_cannot_be_recorded_ends_the_episode_there(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "walk.jsonl"
    env = EnvdriftMonitor(Walk(episode=100, nan_at=3), agent="walk", record=path, publish=False)
    with caplog.at_level(logging.WARNING, logger="envdrift_client.gym"):
        run(env, [(2, False)] * 6)
    env.close()
    # Step t=2 ends in a NaN and t=3 starts from it: both are refused, logged and counted.
    assert env.errors == 2 and "could not record the step" in caplog.text and "obs[1]" in caplog.text
    rows = lines(path)
    assert [r["t"] for r in rows] == [0, 1, 4, 5]
    assert [r["truncated"] for r in rows] == [False, True, False, False]
    assert [r.get("episode_start", False) for r in rows] == [True, False, True, False]

    raising = EnvdriftMonitor(Walk(nan_at=2), agent="walk", record=tmp_path / "r.jsonl",
                              publish=False, on_error="raise")
    raising.reset()
    raising.step(1)
    with pytest.raises(NonFiniteError, match=r"step 1 \(t=1\): next_obs\[1\] is nan"):
        raising.step(1)
    raising.close()


# -- end to end: record, train, serve ------------------------------------------------------


def daemon_binary() -> Path:
    path = Path(os.environ.get("ENVDRIFT_BIN") or ROOT / "target" / "debug" / "envdrift")
    if not os.access(path, os.X_OK):
        msg = f"daemon binary {path} not found (set ENVDRIFT_BIN or run `cargo build`)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    usage = subprocess.run([str(path), "serve", "--help"], capture_output=True, text=True,
                           timeout=30)
    if "--config" not in usage.stdout:
        pytest.skip(f"{path} has no `serve --config` yet: the daemon is not in this build")
    return path


class Daemon(NamedTuple):
    proc: subprocess.Popen  # type: ignore[type-arg]
    zenoh: str
    http: str
    log: Path


def http_get(url: str, timeout: float = 5.0) -> Any:
    with urllib.request.urlopen(url, timeout=timeout) as r:  # loopback only
        return json.loads(r.read())


def wait_ready(d: Daemon, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if d.proc.poll() is not None:
            pytest.fail(f"daemon exited with {d.proc.returncode}:\n{d.log.read_text()[-4000:]}")
        try:
            with urllib.request.urlopen(f"{d.http}/readyz", timeout=2) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.1)
    pytest.fail(f"daemon not ready after {timeout} s:\n{d.log.read_text()[-4000:]}")


@contextlib.contextmanager
def serving(binary: Path, tmp_path: Path, model: Path) -> Iterator[Daemon]:
    """``envdrift serve`` with one GPAction monitor on ``model``, on free loopback ports."""
    zport, hport = free_port(), free_port()
    config = tmp_path / "envdrift.toml"
    config.write_text(
        f"""
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{zport}"]
connect = []

[http]
listen = "127.0.0.1:{hport}"

[alarms]
log = "{tmp_path / 'alarms.jsonl'}"

[[monitor]]
name = "gp-action"
agents = ["pendulum-*"]
model = "{model}"
detector = {{ kind = "adwin" }}
"""
    )
    log = tmp_path / "daemon.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ENVDRIFT_")}
    env.setdefault("RUST_LOG", "info")
    with open(log, "wb") as out:
        proc = subprocess.Popen([str(binary), "serve", "--config", str(config)], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    d = Daemon(proc, f"tcp/127.0.0.1:{zport}", f"http://127.0.0.1:{hport}", log)
    try:
        wait_ready(d)
        yield d
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)  # our child, by its PID
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
                pytest.fail(f"daemon ignored SIGTERM:\n{log.read_text()[-4000:]}")
            if proc.returncode != 0:
                pytest.fail(f"daemon exited {proc.returncode} on SIGTERM:\n{log.read_text()[-4000:]}")


class Damping:
    """A seeded policy for Pendulum-v1: torque against the angular velocity, plus noise."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Any) -> Any:
        a = -2.0 * obs[2] + self.rng.normal(0.0, 0.5)
        return np.array([np.clip(a, -2.0, 2.0)], dtype=np.float32)


def record_pendulum(recorder: Recorder, steps: int, seed: int) -> None:
    """``steps`` steps of Pendulum-v1 under :class:`Damping`, recorded by the Recorder itself."""
    env = gymnasium.make("Pendulum-v1")
    policy = Damping(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        action = policy(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        recorder.record(obs, action, float(reward), next_obs, terminated, truncated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()


def agents_entry(d: Daemon, agent: str) -> Optional[Dict[str, Any]]:
    for a in http_get(f"{d.http}/agents")["agents"]:
        if a["agent"] == agent:
            return a  # type: ignore[no-any-return]
    return None


def test_record_a_gymnasium_run_train_on_it_and_serve_it(tmp_path: Path) -> None:
    binary = daemon_binary()
    train, reference, served = (tmp_path / f"{n}.jsonl" for n in ("train", "reference", "served"))
    model = tmp_path / "pendulum.envdrift"

    # 1. Record: training data with the gymnasium wrapper's record= (no daemon, no session);
    #    a separate reference run with the Recorder by hand.
    env = EnvdriftMonitor(gymnasium.make("Pendulum-v1"), agent="pendulum-train", record=train,
                          publish=False, on_error="raise")
    policy = Damping(1)
    obs, _ = env.reset(seed=1)
    for _ in range(3000):
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    with Recorder(reference) as rec:
        record_pendulum(rec, 1000, seed=2)
    rows = lines(train)
    assert len(rows) == 3000 and len(lines(reference)) == 1000
    # Pendulum-v1 truncates at 200 steps: 15 episodes, each starting after its predecessor's end.
    assert [i for i, r in enumerate(rows) if r["truncated"]] == list(range(199, 3000, 200))
    assert [i for i, r in enumerate(rows) if r.get("episode_start")] == list(range(0, 3000, 200))

    # 2. Train on it: the real envdrift train reads both files.
    out = subprocess.run(
        [str(binary), "train", "--data", str(train), "--reference", str(reference),
         "--monitor", "action", "--inducing", "20", "--max-iters", "30", "--quiet", "--json",
         "--out", str(model)],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["rows"] == 3000 and summary["reference"]["n"] > 0, summary
    assert summary["reference"]["source"] != "heldout", summary  # the recorded reference was used

    # 3. Serve it, and publish a wrapped environment's steps (recording them as well).
    steps = 600
    with serving(binary, tmp_path, model) as daemon:
        env = EnvdriftMonitor(gymnasium.make("Pendulum-v1"), agent="pendulum-1",
                              connect=[daemon.zenoh], messages="step", record=served,
                              on_error="raise")
        try:
            assert env.publisher is not None
            assert env.publisher.wait_for_subscriber(("step",), timeout=30), "never subscribed"
            policy = Damping(3)
            obs, _ = env.reset(seed=3)
            for _ in range(steps):
                obs, _, terminated, truncated, _ = env.step(policy(obs))
                if terminated or truncated:
                    obs, _ = env.reset()
        finally:
            env.close()

        def scored() -> Optional[Dict[str, Any]]:
            entry = agents_entry(daemon, "pendulum-1")
            if entry is None:
                return None
            mon = entry["monitors"][0]
            return mon if mon["steps"] >= steps else None  # type: ignore[no-any-return]

        deadline, mon = time.monotonic() + 30, None
        while mon is None and time.monotonic() < deadline:
            mon = scored()
            time.sleep(0.2)
        assert mon is not None, (http_get(f"{daemon.http}/agents"), daemon.log.read_text()[-4000:])

    # The daemon scored every published step with the model trained on the recording...
    assert mon["monitor"] == "gp-action" and mon["model_id"] == summary["model_id"], mon
    assert mon["steps"] == steps and math.isfinite(mon["last_score"]), mon
    # ...and the recording of what was served names the steps as the daemon does.
    served_rows = lines(served)
    assert len(served_rows) == steps and {r["agent"] for r in served_rows} == {"pendulum-1"}
    assert mon["last_t"] == served_rows[-1]["t"], (mon, served_rows[-1])


def test_continuity_check_can_be_turned_off(tmp_path: Path) -> None:
    path = tmp_path / "t.jsonl"
    with Recorder(path, check_continuity=False) as rec:
        rec.record([0.0], [0.0], 0.0, [1.0])
        rec.record([5.0], [0.0], 0.0, [6.0])  # does not continue [1.0]: accepted
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [line["obs"] for line in lines] == [[0.0], [5.0]]
