"""The client against the daemon's own encoder: tests/data/wire/golden.json is pinned by the
Rust wire module's tests (crates/core/src/wire), so a difference here is a difference from the daemon."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict

from envdrift_client import action_message, encode_json, state_message, step_message
from envdrift_client.binary import decode_step_batch, encode_step_batch

GOLDEN: Dict[str, Any] = json.loads(
    (Path(__file__).resolve().parents[3] / "tests" / "data" / "wire" / "golden.json").read_text()
)


def test_binary_batch_is_byte_for_byte_the_daemons() -> None:
    steps = GOLDEN["steps"]
    assert encode_step_batch(steps).hex() == GOLDEN["binary_hex"]
    _, _, back = decode_step_batch(bytes.fromhex(GOLDEN["binary_hex"]))
    assert back == steps


def test_json_messages_parse_to_the_daemons() -> None:
    s0 = GOLDEN["steps"][0]
    state = state_message(
        s0["t"] + 1, s0["next_obs"], reward=s0["reward"],
        terminated=s0["terminated"], truncated=s0["truncated"],
    )
    # Float spelling differs between languages (2.5e300 vs 2.5e+300); the values may not.
    assert json.loads(encode_json(state)) == json.loads(GOLDEN["state_json"]) == GOLDEN["state"]
    action = action_message(s0["t"], s0["action"])
    assert json.loads(encode_json(action)) == json.loads(GOLDEN["action_json"])
    step = step_message(
        s0["obs"], s0["action"], s0["reward"], s0["next_obs"],
        terminated=s0["terminated"], truncated=s0["truncated"], t=s0["t"],
    )
    assert json.loads(encode_json(step)) == json.loads(GOLDEN["step_json"])
