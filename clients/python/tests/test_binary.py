"""The binary step batch: round trips and validation (bytes against the daemon's encoder:
test_golden.py)."""

from __future__ import annotations

import math
import struct
from typing import Any, Dict, List

import pytest

from envdrift_client import DimensionError, NonFiniteError, ValidationError
from envdrift_client.binary import (
    BINARY_ENCODING,
    NO_T,
    decode_step_batch,
    encode_step_batch,
)


STEPS = [
    {"obs": [0.1, -0.2, 3.0], "action": [0.7, -1.0], "reward": -0.3,
     "next_obs": [0.12, -0.1, 2.9], "terminated": False, "truncated": False, "t": 17},
    {"obs": [0.12, -0.1, 2.9], "action": [0.5, 0.0], "reward": 1e-300,
     "next_obs": [1 / 3, math.pi, -2.5e300], "terminated": True, "truncated": True},
]


def test_matches_the_reference_encoder_and_round_trips() -> None:
    payload = encode_step_batch(STEPS)
    assert len(payload) == 16 + 2 * (24 + 8 * (2 * 3 + 2))
    obs_dim, action_dim, steps = decode_step_batch(payload)
    assert (obs_dim, action_dim) == (3, 2)
    assert steps == STEPS
    assert BINARY_ENCODING == "application/octet-stream;envdrift-steps-v1"
    assert struct.unpack_from("<Q", payload, 16 + 24 + 8 * 8)[0] == NO_T


def test_episode_start_is_flag_bit_2() -> None:
    first = {**STEPS[0], "t": 0, "episode_start": True}
    payload = encode_step_batch([first, STEPS[1]])
    assert struct.unpack_from("<Q", payload, 16 + 8)[0] == 4
    assert decode_step_batch(payload)[2] == [first, STEPS[1]]
    # False is the default and is not written back, as the daemon's JSON leaves it out.
    payload = encode_step_batch([{**STEPS[0], "episode_start": False}])
    assert decode_step_batch(payload)[2] == [STEPS[0]]


def test_batches_are_validated_with_the_step_index() -> None:
    with pytest.raises(ValidationError, match="at least one"):
        encode_step_batch([])
    with pytest.raises(DimensionError, match=r"steps\[1\].*expected 3"):
        encode_step_batch([STEPS[0], {**STEPS[1], "obs": [0.0], "next_obs": [0.0]}])
    with pytest.raises(NonFiniteError, match=r"steps\[0\].*action\[1\]"):
        encode_step_batch([{**STEPS[0], "action": [0.0, math.nan]}])
    with pytest.raises(ValidationError, match=r"steps\[0\] lacks field 'reward'"):
        encode_step_batch([{k: v for k, v in STEPS[0].items() if k != "reward"}])
    with pytest.raises(ValidationError, match="mapping"):
        encode_step_batch([[1, 2, 3]])  # type: ignore[list-item]
    with pytest.raises(DimensionError, match="expected 4"):
        encode_step_batch(STEPS, obs_dim=4)


def test_decoder_checks_what_the_daemon_checks() -> None:
    payload = encode_step_batch(STEPS)
    with pytest.raises(ValidationError, match="bytes"):
        decode_step_batch(payload[:-1])
    with pytest.raises(ValidationError, match="header"):
        decode_step_batch(payload[:8])
    with pytest.raises(ValidationError, match="magic"):
        decode_step_batch(b"EDS2" + payload[4:])
    bad_flags = bytearray(payload)
    struct.pack_into("<Q", bad_flags, 16 + 8, 8)
    with pytest.raises(ValidationError, match="flag"):
        decode_step_batch(bytes(bad_flags))
