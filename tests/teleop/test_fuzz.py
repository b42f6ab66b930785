"""Fuzzed command decoding: anything in, only a Command or a Refusal out."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from tiltd.teleop import schemas
from tiltd.teleop.schemas import Command, Refusal, decode_command, decode_heartbeat

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12,
)
keys = st.sampled_from(["v", "client", "seq", "op", "phase", "axis", "dir", "steps", "mode",
                        "object", "extra"])
near_valid = st.fixed_dictionaries(
    {"v": st.sampled_from([1, 1, 1, 2, "1", None]),
     "client": st.sampled_from(["op-1", "", "x" * 70, "a/b", 3]),
     "seq": st.one_of(st.integers(-5, 2**60), st.floats(), st.booleans()),
     "op": st.sampled_from(list(schemas.OPS) + ["fly", "", 1])},
    optional={k: json_values | st.sampled_from(["m1_pos", "m2_torque", "pos_t", "tilt", 1, -1])
              for k in ("phase", "axis", "dir", "steps", "mode", "object", "extra")},
)


def _decode(payload: bytes) -> None:
    try:
        out: Any = decode_command(payload)
    except Refusal as r:
        assert r.code in {schemas.MALFORMED, schemas.VERSION, schemas.UNKNOWN_OP,
                          schemas.INVALID, schemas.OUT_OF_RANGE}
        assert r.reason
        return
    assert isinstance(out, Command) and out.op in schemas.OPS


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes(payload: bytes) -> None:
    _decode(payload)
    try:
        decode_heartbeat(payload)
    except Refusal:
        pass


@settings(max_examples=300, deadline=None)
@given(json_values)
def test_random_json(value: Any) -> None:
    _decode(json.dumps(value).encode())


@settings(max_examples=500, deadline=None)
@given(near_valid, st.dictionaries(keys, json_values, max_size=3))
def test_near_valid_commands(msg: dict[str, Any], more: dict[str, Any]) -> None:
    _decode(json.dumps({**msg, **more}).encode())


def test_deep_nesting_is_refused() -> None:
    _decode(b"[" * 100_000)
    _decode(b'{"a":' * 1000 + b"1" + b"}" * 1000)


@settings(max_examples=300, deadline=None)
@given(near_valid, st.integers(0, 2**53))
def test_memoized_validation_agrees_with_jsonschema(msg: dict[str, Any], seq2: int) -> None:
    """The shape cache never accepts what jsonschema alone would refuse (any seq)."""
    def accepted(m: dict[str, Any]) -> bool:
        try:
            decode_command(json.dumps(m).encode())
        except Refusal:
            return False
        return True
    first = accepted(msg)
    again = {**msg, "seq": seq2}
    assert first == schemas._COMMAND_VALIDATOR.is_valid(msg)
    assert accepted(again) == schemas._COMMAND_VALIDATOR.is_valid(again)
