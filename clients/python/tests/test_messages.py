"""Message building and validation, no network."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from envdrift_client import (
    Alarm,
    AlarmDecodeError,
    Incident,
    DimensionError,
    NonFiniteError,
    ValidationError,
    action_message,
    encode_json,
    key_expr,
    state_message,
    step_message,
    validate_agent,
)
from envdrift_client.messages import as_vector, validate_prefix, validate_t


def decode(msg: dict) -> dict:
    return json.loads(encode_json(msg))


def test_state_message_carries_the_transition_fields() -> None:
    msg = decode(state_message(17, [0.5, -1.0, 2], reward=-0.3, terminated=True))
    assert msg == {
        "t": 17,
        "obs": [0.5, -1.0, 2.0],
        "reward": -0.3,
        "terminated": True,
        "truncated": False,
        "episode_start": False,
    }


def test_episode_start_state_has_no_reward() -> None:
    msg = decode(state_message(0, np.array([1.0, 2.0]), episode_start=True))
    assert msg == {"t": 0, "obs": [1.0, 2.0], "episode_start": True}


@pytest.mark.parametrize(
    "kwargs", [{"reward": 1.0}, {"terminated": True}, {"truncated": True}]
)
def test_episode_start_refuses_transition_fields(kwargs: dict) -> None:
    with pytest.raises(ValidationError, match="episode_start=True"):
        state_message(0, [1.0], episode_start=True, **kwargs)


def test_state_without_reward_needs_episode_start() -> None:
    with pytest.raises(ValidationError, match="reward is required"):
        state_message(5, [1.0])


def test_action_and_step_messages() -> None:
    assert decode(action_message(3, 0.25)) == {"t": 3, "action": [0.25]}
    step = decode(step_message([1, 2], [0.5], 1.5, [1.1, 2.2], truncated=True, t=9))
    assert step == {
        "obs": [1.0, 2.0],
        "action": [0.5],
        "reward": 1.5,
        "next_obs": [1.1, 2.2],
        "terminated": False,
        "truncated": True,
        "t": 9,
    }
    assert "t" not in decode(step_message([1.0], [0.5], 0.0, [1.0]))


def test_floats_round_trip_exactly() -> None:
    values = [0.1, 1 / 3, 1e-300, -2.5e300, 5e-324, float(np.float32(0.1))]
    assert decode(state_message(1, values, reward=math.pi))["obs"] == values
    assert decode(state_message(1, values, reward=math.pi))["reward"] == math.pi


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused_with_their_place(bad: float) -> None:
    with pytest.raises(NonFiniteError, match=r"obs\[1\]"):
        state_message(1, [0.0, bad], reward=0.0)
    with pytest.raises(NonFiniteError, match=r"action\[0\]"):
        action_message(1, np.array([bad]))
    with pytest.raises(NonFiniteError, match="reward"):
        state_message(1, [0.0], reward=bad)
    with pytest.raises(NonFiniteError, match=r"next_obs\[0\]"):
        step_message([0.0], [0.0], 0.0, [bad])


def test_dimensions() -> None:
    with pytest.raises(DimensionError, match="empty"):
        action_message(0, [])
    with pytest.raises(DimensionError, match="expected 3"):
        state_message(0, [1.0, 2.0], episode_start=True, obs_dim=3)
    with pytest.raises(DimensionError, match="expected 2"):
        step_message([1.0, 2.0], [0.0], 0.0, [1.0])
    with pytest.raises(DimensionError, match="shape"):
        as_vector(np.zeros((2, 2)), "obs")
    assert as_vector(np.float64(2.0), "action") == [2.0]
    assert as_vector(np.array(3.0), "action") == [3.0]
    assert as_vector(np.arange(3, dtype=np.int32), "obs") == [0.0, 1.0, 2.0]
    assert as_vector((x for x in (1.0, 2.0)), "obs") == [1.0, 2.0]


@pytest.mark.parametrize("bad", ["abc", b"ab", {"a": 1}, [1.0, "x"], [True], None, [None]])
def test_non_numbers_are_refused(bad: object) -> None:
    with pytest.raises(ValidationError):
        as_vector(bad, "obs")


@pytest.mark.parametrize("bad", [-1, 2**64, 1.0, "3", True, None])
def test_t_must_be_a_u64(bad: object) -> None:
    with pytest.raises(ValidationError, match="t"):
        validate_t(bad)


def test_t_accepts_numpy_integers() -> None:
    assert validate_t(np.int64(7)) == 7
    assert validate_t(2**64 - 1) == 2**64 - 1


def test_flags_must_be_bools() -> None:
    with pytest.raises(ValidationError, match="terminated"):
        state_message(1, [0.0], reward=0.0, terminated=1)  # type: ignore[arg-type]
    assert decode(state_message(1, [0.0], reward=0.0, truncated=np.bool_(True)))["truncated"]


@pytest.mark.parametrize("good", ["pendulum-1", "a", "A_b.c-9"])
def test_agent_names_accepted(good: str) -> None:
    assert validate_agent(good) == good


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "é", "a$b", "a?", "a#", 3])
def test_agent_names_refused(bad: object) -> None:
    with pytest.raises(ValidationError, match="agent name"):
        validate_agent(bad)  # type: ignore[arg-type]


def test_key_expressions() -> None:
    assert key_expr("envdrift", "a1", "state") == "envdrift/a1/state"
    assert key_expr("site/envdrift", "*", "alarm") == "site/envdrift/*/alarm"
    with pytest.raises(ValidationError, match="topic"):
        key_expr("envdrift", "a1", "states")
    for bad in ["", "/envdrift", "envdrift/", "a//b", "env/*", "env/**"]:
        with pytest.raises(ValidationError, match="prefix"):
            validate_prefix(bad)


ALARM = {
    "agent": "a1",
    "monitor": "gp",
    "detector": "adwin",
    "step": 3120,
    "t": 3121,
    "score": 2.5,
    "raw_score": 0.04,
    "time": "2026-12-12T13:00:00.123Z",
    "time_unix_ms": 1796994000123,
    "model_id": "sha256:ab",
}


def test_alarm_decodes_and_keeps_unknown_fields() -> None:
    alarm = Alarm.from_json(json.dumps({**ALARM, "new_field": [1]}).encode())
    assert alarm.agent == "a1" and alarm.step == 3120 and alarm.t == 3121
    assert alarm.score == 2.5 and alarm.model_id == "sha256:ab"
    assert alarm.extra == {"new_field": [1]}
    minimal = {k: ALARM[k] for k in ("agent", "monitor", "detector", "step", "score", "time")}
    assert Alarm.from_dict(minimal).t is None


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"not json", "not valid JSON"),
        (b"[1]", "JSON object"),
        (json.dumps({"agent": "a"}).encode(), "lacks"),
        (json.dumps({**ALARM, "step": "x"}).encode(), "wrong type"),
        (b"\xff\xfe", "not valid JSON"),
    ],
)
def test_bad_alarms_are_refused(payload: bytes, match: str) -> None:
    with pytest.raises(AlarmDecodeError, match=match):
        Alarm.from_json(payload)


def test_agent_names_are_at_most_128_characters() -> None:
    assert validate_agent("a" * 128)
    with pytest.raises(ValidationError, match="1 to 128"):
        validate_agent("a" * 129)


def test_alarm_has_seq_and_kind() -> None:
    alarm = Alarm.from_dict({**ALARM, "seq": 41, "kind": "gp-action"})
    assert alarm.seq == 41 and alarm.kind == "gp-action" and alarm.extra == {}


# An incident as the daemon publishes it when it resolves (docs/wire-protocol.md).
INCIDENT = {
    "seq": 155, "id": 3, "state": "resolved", "agent": "a1", "monitor": "gp",
    "kind": "gp-action", "detector": "adwin", "model_id": "3f2a9c0d1e4b",
    "first_step": 3011, "first_t": 3011, "first_score": 9.1,
    "opened": "2026-12-12T13:14:15.123Z", "opened_unix_ms": 1797081255123,
    "count": 14, "last_step": 5803, "last_score": 5.7, "peak_score": 11.6,
    "resolved": "2026-12-12T13:20:00.000Z", "resolved_unix_ms": 1797081600000, "how": "score",
    "duration_steps": 3493, "duration_ms": 344877,
}


def test_incident_decodes_firing_and_resolved() -> None:
    done = Incident.from_json(json.dumps({**INCIDENT, "later": True}))
    assert done.is_resolved and not done.is_firing
    assert (done.id, done.count, done.how, done.duration_steps) == (3, 14, "score", 3493)
    assert (done.first_step, done.peak_score, done.seq) == (3011, 11.6, 155)
    assert done.extra == {"later": True}
    firing = Incident.from_dict({**INCIDENT, "state": "firing", "count": 1, "resolved": None,
                                 "resolved_unix_ms": None, "how": None, "duration_steps": None,
                                 "duration_ms": None})
    assert firing.is_firing and firing.how is None and firing.duration_ms is None
    required = {k: INCIDENT[k] for k in Incident._REQUIRED}
    minimal = Incident.from_dict(required)
    assert minimal.kind is None and minimal.extra == {}


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"{", "not valid JSON"),
        (b"3", "JSON object"),
        (json.dumps({"id": 1}).encode(), "lacks"),
        (json.dumps({**INCIDENT, "state": "open"}).encode(), "not firing or resolved"),
        (json.dumps({**INCIDENT, "count": "many"}).encode(), "wrong type"),
        (json.dumps({**INCIDENT, "duration_ms": "long"}).encode(), "wrong type"),
    ],
)
def test_bad_incidents_are_refused(payload: bytes, match: str) -> None:
    with pytest.raises(AlarmDecodeError, match=match):
        Incident.from_json(payload)


def test_alarm_names_its_incident() -> None:
    assert Alarm.from_dict({**ALARM, "incident": 3}).incident == 3
    assert Alarm.from_dict(ALARM).incident is None
    assert key_expr("envdrift", "*", "incident") == "envdrift/*/incident"


# The attribution of a GP monitor's alarm (docs/wire-protocol.md).
ATTRIBUTION = {
    "window_steps": 100,
    "top_output": "action[1]",
    "outputs": [{"name": "action[1]", "share": 0.9}, {"name": "action[0]", "share": 0.1}],
    "top_input": "delta_obs[0]",
    "inputs": [{"name": "delta_obs[0]", "share": 0.7}, {"name": "obs[0]", "share": 0.3}],
}


def test_alarms_and_incidents_expose_their_attribution() -> None:
    alarm = Alarm.from_dict({**ALARM, "attribution": ATTRIBUTION})
    a = alarm.attribution
    assert a is not None and a.top_output == "action[1]" and a.window_steps == 100
    assert [s.name for s in a.outputs] == ["action[1]", "action[0]"]
    assert sum(s.share for s in a.outputs) == pytest.approx(1.0)
    assert a.top_input == "delta_obs[0]" and a.inputs[1].share == 0.3
    assert alarm.extra == {}
    # AveStepRew's alarms carry null; older daemons' none at all.
    assert Alarm.from_dict({**ALARM, "attribution": None}).attribution is None
    assert Alarm.from_dict(ALARM).attribution is None
    no_gradient = {**ATTRIBUTION, "top_input": None, "inputs": []}
    assert Alarm.from_dict({**ALARM, "attribution": no_gradient}).attribution.top_input is None
    incident = Incident.from_dict(
        {**INCIDENT, "attribution": ATTRIBUTION, "last_attribution": no_gradient}
    )
    assert incident.attribution == a and incident.last_attribution.inputs == []
    assert incident.extra == {}
    assert Incident.from_dict(INCIDENT).attribution is None
    # Without rise (older daemons, non-mse models): empty and None; with it, decoded.
    assert a.rise == [] and a.top_rise is None
    rising = {**ATTRIBUTION, "top_rise": "action[0]",
              "rise": [{"name": "action[0]", "share": 0.8}, {"name": "action[1]", "share": 0.2}]}
    r = Alarm.from_dict({**ALARM, "attribution": rising}).attribution
    assert r.top_rise == "action[0]" and [s.share for s in r.rise] == [0.8, 0.2]
    with pytest.raises(AlarmDecodeError, match="attribution"):
        Alarm.from_dict({**ALARM, "attribution": [1]})
    with pytest.raises(AlarmDecodeError, match="attribution"):
        Incident.from_dict({**INCIDENT, "attribution": {"outputs": []}})
