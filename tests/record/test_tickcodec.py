"""The tick's fixed layout: what the recorder process rebuilds converts to the same messages."""

from __future__ import annotations

import math
from typing import Any

import orjson
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltd.control.manual import ManualOutputs
from tiltd.control.types import (
    ControllerInputs,
    ControllerOutputs,
    ControllerState,
    Event,
    MotorSample,
    OperatorCommand,
)
from tiltd.motor.codec.types import Frame, MotorCommand
from tiltd.motor.state import MotorState
from tiltd.record.convert import TickConverter
from tiltd.record.tickcodec import R_TICK, TickPacker, TickUnpacker
from tiltd.runtime.controller import HoldInputs, HoldOutputs
from tiltd.runtime.scheduler import TickRecord
from tiltd.runtime.shm import ByteRing

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _messages(rec: Any, state: Any = None, frames: Any = None, truth: Any = None) -> bytes:
    items = TickConverter().tick_messages(rec, state, frames, truth)
    return orjson.dumps(items, option=orjson.OPT_NON_STR_KEYS)


def _roundtrip(rec: TickRecord, state: Any = None, frames: Any = None, truth: Any = None
               ) -> Any:
    ring = ByteRing.create(1 << 16)
    try:
        assert TickPacker(ring).pack(rec, state, frames, truth)
        raw = ring.pop()
        assert raw is not None and raw[0] == R_TICK and ring.pop() is None
        return TickUnpacker().tick(raw)
    finally:
        ring.close()


def _motors(q: float, dq: float, tau: float) -> dict[int, MotorState]:
    return {1: MotorState(1, q, dq, tau, 31.5, 0, 123, 0),
            2: MotorState(2, -q, dq * 2, -tau, None, None, 124, 3)}


@settings(max_examples=60, deadline=None)
@given(q=floats, dq=floats, tau=floats, theta=floats, delta=st.floats(-1, 1),
       jog=st.booleans(), valid=st.booleans())
def test_pick_ticks_convert_to_the_same_messages(q: float, dq: float, tau: float,
                                                 theta: float, delta: float, jog: bool,
                                                 valid: bool) -> None:
    motors = _motors(q, dq, tau)
    command = OperatorCommand("jog", "m1_pos", delta) if jog else None
    inputs = ControllerInputs(1000, {i: MotorSample(m.q_rad, m.dq_rad_s, m.tau_nm)
                                     for i, m in motors.items()}, command)
    cmds = {1: MotorCommand(q, dq, 100.0, 2.4, tau), 2: MotorCommand(0.5, 0.0, 0.0, 0.0, -1.0)}
    events = (Event(1000, "transition", "slam", "tilt", "contact at ünïcode"),) if jog else ()
    outputs = ManualOutputs(cmds, "tilt", theta, delta, valid, events, "pos_pos")
    rec = TickRecord(7, 1000, 1010, motors, cmds, cmds, inputs, outputs, "running")
    frames = [("tx", 5, Frame(0x001, b"\x7f\xff\x80")), ("rx", 6, Frame(0x000, bytes(8)))]
    state = ControllerState(phase="tilt", sigma=q if math.isfinite(q) else 0.0)
    got = _roundtrip(rec, state, frames, ({"t_s": 1.0, "q_rad": [0.1, 0.2]}, (0.0, 1.0, 2.0)))
    assert repr(got.inputs) == repr(inputs)              # repr: NaN and -0.0 compare too
    assert repr(got.outputs) == repr(outputs) and repr(got.motors) == repr(motors)
    assert _messages(got, got.state, got.frames, got.truth) == _messages(
        rec, state, frames, ({"t_s": 1.0, "q_rad": [0.1, 0.2]}, (0.0, 1.0, 2.0)))


def test_hold_and_plain_outputs_and_unknown_types() -> None:
    motors = _motors(0.25, -1.0, 0.5)
    cmds = {1: MotorCommand(0.25, 0.0, 100.0, 2.4)}
    rec = TickRecord(0, 5, 6, motors, {}, cmds, HoldInputs(5, motors, None),
                     HoldOutputs(cmds, "protective_stop"), "protective_stop")
    assert _messages(_roundtrip(rec)) == _messages(rec)
    plain = ControllerOutputs(cmds, "slam", 0.0, 0.0, False, ())
    rec = TickRecord(1, 5, 6, motors, cmds, cmds,
                     ControllerInputs(5, {1: MotorSample(0.0, 0.0, 0.0)}, None), plain, "x")
    got = _roundtrip(rec)
    assert repr(got.outputs) == repr(plain) and _messages(got) == _messages(rec)

    class Other:                               # a controller's own types: JSON, same messages
        def to_dict(self) -> dict[str, Any]:
            return {"phase": "p", "commands": {}, "events": [{"kind": "k"}]}

    rec = TickRecord(2, 5, 6, motors, cmds, cmds, {"x": [1, 2]}, Other(), "running")
    assert _messages(_roundtrip(rec)) == _messages(rec)


def test_a_full_ring_refuses_and_counts() -> None:
    ring = ByteRing.create(4096)
    try:
        packer = TickPacker(ring)
        motors = _motors(0.0, 0.0, 0.0)
        rec = TickRecord(0, 5, 6, motors, {}, {}, HoldInputs(5, motors, None),
                         HoldOutputs({}, "hold"), "running")
        n = sum(packer.pack(rec) for _ in range(100))
        assert 0 < n < 100 and packer.refused == 100 - n and ring.drops == 100 - n
        assert ring.pop() is not None and packer.pack(rec)     # room again after a pop
    finally:
        ring.close()
