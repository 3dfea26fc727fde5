"""Publisher and alarm subscriber against a second Zenoh session on tcp/127.0.0.1:<free port>.

Both sessions have multicast scouting off (zenoh_config) and the only endpoints are loopback:
the listener stands in for the daemon, as the daemon listens and agents connect.
"""

from __future__ import annotations

import json
import queue
import time
from typing import Iterator, List, Tuple

import gymnasium
import numpy as np
import pytest
import zenoh

from envdrift_client import (
    Alarm,
    DimensionError,
    EnvdriftMonitor,
    Incident,
    OrderError,
    Publisher,
    alarm_stream,
    incident_stream,
    subscribe_alarms,
    subscribe_incidents,
    zenoh_config,
)

Received = Tuple[str, str, dict]


@pytest.fixture
def inbox(listener: zenoh.Session) -> Iterator["queue.Queue[Received]"]:
    """Every sample under envdrift/** the listener receives: (key, encoding, decoded JSON)."""
    q: "queue.Queue[Received]" = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        q.put((str(sample.key_expr), str(sample.encoding), json.loads(sample.payload.to_bytes())))

    sub = listener.declare_subscriber("envdrift/**", on_sample)
    try:
        yield q
    finally:
        sub.undeclare()


def drain(q: "queue.Queue[Received]", n: int, timeout: float = 10.0) -> List[Received]:
    out: List[Received] = []
    deadline = time.monotonic() + timeout
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            out.append(q.get(timeout=left))
        except queue.Empty:
            break
    return out


def test_scouting_is_off_in_both_sessions(port: int) -> None:
    for conf in (zenoh_config(f"tcp/127.0.0.1:{port}"), zenoh_config([], listen=[f"tcp/127.0.0.1:{port}"])):
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_publisher_messages_arrive_as_json(port: int, inbox: "queue.Queue[Received]") -> None:
    with Publisher("agent-1", connect=[f"tcp/127.0.0.1:{port}"]) as pub:
        assert pub.wait_for_subscriber(("state", "action", "step"))
        pub.state(0, [0.1, 0.2], episode_start=True)
        pub.action(0, [1.5])
        pub.state(1, np.array([0.3, 0.4]), reward=-0.5, truncated=True)
        pub.step([0.3, 0.4], [1.0], 2.0, [0.5, 0.6], terminated=True, t=1)
        got = drain(inbox, 4)
        assert pub.sent == {"state": 2, "action": 1, "step": 1}
    # One publisher per topic: Zenoh keeps order per publisher, not across them.
    by_key = {}
    for key, enc, msg in got:
        assert enc.startswith("application/json")
        by_key.setdefault(key, []).append(msg)
    assert by_key["envdrift/agent-1/state"] == [
        {"t": 0, "obs": [0.1, 0.2], "episode_start": True},
        {"t": 1, "obs": [0.3, 0.4], "reward": -0.5, "terminated": False, "truncated": True,
         "episode_start": False},
    ]
    assert by_key["envdrift/agent-1/action"] == [{"t": 0, "action": [1.5]}]
    assert by_key["envdrift/agent-1/step"] == [
        {"obs": [0.3, 0.4], "action": [1.0], "reward": 2.0, "next_obs": [0.5, 0.6],
         "terminated": True, "truncated": False, "t": 1}
    ]


def test_publisher_refuses_inconsistent_streams(port: int) -> None:
    with Publisher("agent-2", connect=[f"tcp/127.0.0.1:{port}"]) as pub:
        pub.state(5, [0.0, 0.0], episode_start=True)
        with pytest.raises(DimensionError, match="expected 2"):
            pub.state(6, [0.0], reward=1.0)
        with pytest.raises(OrderError, match="t=5"):
            pub.state(5, [0.0, 0.0], reward=1.0)
        pub.action(5, [0.0, 1.0, 2.0])
        with pytest.raises(DimensionError, match="expected 3"):
            pub.step([0.0, 0.0], [0.0], 0.0, [0.0, 0.0])
        assert pub.sent == {"state": 1, "action": 1, "step": 0}


def test_shared_session_is_not_closed_by_the_publisher(port: int, listener: zenoh.Session) -> None:
    session = zenoh.open(zenoh_config(f"tcp/127.0.0.1:{port}"))
    try:
        Publisher("a", session=session).close()
        Publisher("b", session=session).close()
        assert not session.is_closed()
    finally:
        session.close()


ALARM = {"seq": 0, "agent": "agent-3", "monitor": "gp", "kind": "gp-action", "detector": "adwin",
         "step": 12, "t": 13, "score": 3.5, "raw_score": 0.2, "time": "2026-12-12T13:00:00.000Z",
         "time_unix_ms": 1796994000000, "model_id": "3f2a9c0d1e4b"}


def daemon_side_publisher(listener: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher on the listener (the daemon's role), once our one subscriber is matched."""
    pub = listener.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pub.matching_status.matching
    return pub


def test_alarm_callback_gets_every_agent(port: int, listener: zenoh.Session) -> None:
    got: "queue.Queue[Alarm]" = queue.Queue()
    with subscribe_alarms(got.put, connect=[f"tcp/127.0.0.1:{port}"]) as sub:
        pub = daemon_side_publisher(listener, "envdrift/agent-3/alarm")
        pub.put(b"garbage")
        pub.put(json.dumps(ALARM).encode())
        other = daemon_side_publisher(listener, "envdrift/other/alarm")
        other.put(json.dumps({**ALARM, "agent": "other", "seq": 1}).encode())
        first, second = got.get(timeout=10), got.get(timeout=10)
        assert (first.agent, first.seq, second.agent, second.seq) == ("agent-3", 0, "other", 1)
        assert first == Alarm.from_dict(ALARM)
        assert sub.malformed == 1 and sub.received == 2
        pub.undeclare()
        other.undeclare()


def test_alarm_stream_filters_by_agent(port: int, listener: zenoh.Session) -> None:
    with alarm_stream(agent="agent-3", connect=[f"tcp/127.0.0.1:{port}"]) as stream:
        pub = daemon_side_publisher(listener, "envdrift/agent-3/alarm")
        listener.put("envdrift/other/alarm", json.dumps({**ALARM, "agent": "other"}).encode())
        pub.put(json.dumps(ALARM).encode())
        alarm = stream.get(timeout=10)
        assert alarm is not None and alarm.agent == "agent-3" and alarm.score == 3.5
        assert stream.get(timeout=0.3) is None  # the other agent's alarm is not in this stream
        assert stream.subscription.key_expr == "envdrift/agent-3/alarm"
        pub.undeclare()


INCIDENT = {"seq": 1, "id": 0, "state": "firing", "agent": "agent-3", "monitor": "gp",
            "kind": "gp-action", "detector": "adwin", "model_id": "3f2a9c0d1e4b",
            "first_step": 12, "first_t": 13, "first_score": 3.5,
            "opened": "2026-12-12T13:00:00.000Z", "opened_unix_ms": 1796994000000, "count": 1,
            "last_step": 12, "last_score": 3.5, "peak_score": 3.5, "resolved": None,
            "resolved_unix_ms": None, "how": None, "duration_steps": None, "duration_ms": None}


def test_incident_subscriber_gets_firing_then_resolved(port: int, listener: zenoh.Session) -> None:
    got: "queue.Queue[Incident]" = queue.Queue()
    alarms: "queue.Queue[Alarm]" = queue.Queue()
    connect = [f"tcp/127.0.0.1:{port}"]
    with subscribe_incidents(got.put, connect=connect) as sub, subscribe_alarms(alarms.put, connect=connect):
        pub = daemon_side_publisher(listener, "envdrift/agent-3/incident")
        pub.put(json.dumps({**INCIDENT, "state": "open"}).encode())
        pub.put(json.dumps(INCIDENT).encode())
        resolved = {**INCIDENT, "seq": 9, "state": "resolved", "count": 4, "how": "api",
                    "resolved": "2026-12-12T13:05:00.000Z", "duration_steps": 80}
        pub.put(json.dumps(resolved).encode())
        firing, done = got.get(timeout=10), got.get(timeout=10)
        assert firing == Incident.from_dict(INCIDENT) and firing.is_firing
        assert done.is_resolved and (done.id, done.count, done.how) == (0, 4, "api")
        assert sub.malformed == 1 and sub.received == 2
        assert sub.key_expr == "envdrift/*/incident"
        # Incidents are not alarms: the alarm subscriber saw none of them.
        assert alarms.empty()
        pub.undeclare()


def test_incident_stream_filters_by_agent(port: int, listener: zenoh.Session) -> None:
    with incident_stream(agent="agent-3", connect=[f"tcp/127.0.0.1:{port}"]) as stream:
        pub = daemon_side_publisher(listener, "envdrift/agent-3/incident")
        listener.put("envdrift/other/incident", json.dumps({**INCIDENT, "agent": "other"}).encode())
        pub.put(json.dumps(INCIDENT).encode())
        incident = stream.get(timeout=10)
        assert incident is not None and incident.agent == "agent-3" and incident.is_firing
        assert stream.get(timeout=0.3) is None
        assert stream.subscription.key_expr == "envdrift/agent-3/incident"
        pub.undeclare()


def test_gym_wrapper_publishes_every_step(port: int, inbox: "queue.Queue[Received]") -> None:
    env = EnvdriftMonitor(
        gymnasium.make("Pendulum-v1", max_episode_steps=5),
        agent="pendulum-1",
        connect=[f"tcp/127.0.0.1:{port}"],
        on_error="raise",
    )
    assert env.publisher.wait_for_subscriber()
    obs, _ = env.reset(seed=3)
    rewards = []
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(np.array([0.5], dtype=np.float32))
        rewards.append(float(reward))
    assert truncated and not terminated
    env.reset()
    env.close()
    got = drain(inbox, 12)
    states = [m for k, _, m in got if k == "envdrift/pendulum-1/state"]
    actions = [m for k, _, m in got if k == "envdrift/pendulum-1/action"]
    assert [s["t"] for s in states] == [0, 1, 2, 3, 4, 5, 6]
    assert [s["episode_start"] for s in states] == [True] + [False] * 5 + [True]
    assert [s["reward"] for s in states[1:6]] == rewards
    assert states[5]["truncated"] is True
    assert all(len(s["obs"]) == 3 for s in states)
    assert states[5]["obs"] == np.asarray(obs, dtype=np.float64).tolist()
    assert actions == [{"t": t, "action": [0.5]} for t in range(5)]


def test_step_batches_arrive_binary_or_json(port: int, listener: zenoh.Session) -> None:
    from envdrift_client.binary import BINARY_ENCODING, decode_step_batch

    got: "queue.Queue[Tuple[str, bytes]]" = queue.Queue()
    sub = listener.declare_subscriber(
        "envdrift/*/step", lambda s: got.put((str(s.encoding), s.payload.to_bytes()))
    )
    steps = [{"obs": [float(i), 1.0], "action": [0.5], "reward": -float(i),
              "next_obs": [float(i + 1), 1.0], "terminated": False, "truncated": i == 2, "t": i}
             for i in range(3)]
    try:
        with Publisher("agent-4", connect=[f"tcp/127.0.0.1:{port}"]) as pub:
            assert pub.wait_for_subscriber(("step",))
            pub.steps(steps)
            pub.steps([{**steps[0], "t": 3}], binary=False)
            with pytest.raises(OrderError, match="t=3"):
                pub.steps([{**steps[0], "t": 3}])
            with pytest.raises(OrderError, match="t=0"):
                pub.step([0.0, 1.0], [0.5], 0.0, [1.0, 1.0], t=0)
            enc, payload = got.get(timeout=10)
            assert enc == BINARY_ENCODING
            assert decode_step_batch(payload) == (2, 1, steps)
            enc, payload = got.get(timeout=10)
            assert enc.startswith("application/json")
            assert json.loads(payload) == [{**steps[0], "t": 3}]
            # A new episode may count t from 0 again, and says so on the wire.
            pub.step([0.0, 1.0], [0.5], 0.0, [1.0, 1.0], t=0, episode_start=True)
            pub.steps([{**steps[1], "t": 0, "episode_start": True}], binary=False)
            enc, payload = got.get(timeout=10)
            assert json.loads(payload)["episode_start"] is True
            enc, payload = got.get(timeout=10)
            assert json.loads(payload)[0]["episode_start"] is True
            assert pub.sent["step"] == 6
    finally:
        sub.undeclare()
