"""The tick in fixed-layout bytes: what the core writes into the recorder's ring.

:class:`TickPacker` (the core's side, on the tick) writes one record per tick into a
:class:`tiltd.runtime.shm.ByteRing` with ``struct.pack_into``, in place: the tick's numbers
(tick, deadline, wake, loop mode), the motor states of this tick's exchange, the commands it
sent, the controller's inputs and outputs and the raw CAN frames since the previous tick. The
types the daemon's controllers use (``tiltd.control.types``, ``tiltd.control.manual``,
``tiltd.runtime.controller``, ``tiltd.motor.state.MotorState``) have fixed layouts here; one
``struct.Struct`` per combination of counts is built once and cached, so a tick is one
``pack_into`` of a flat tuple, plus a few bytes per controller event. Floats go as IEEE
doubles, bit for bit, so the recorder writes exactly what a log written in the core's process
holds and ``tiltd replay --check`` stays bit-exact.

Off the fixed layouts, and rare: the controller's state (a snapshot once every
``record.snapshot_interval_s`` and when the recorder asks for one), the simulator's ground
truth (50 Hz, simulated runs only) and inputs or outputs of types this module does not know
(another controller) go as JSON (``orjson``) inside the same record.

:class:`TickUnpacker` (the recorder process) rebuilds the same objects from a record, so that
``tiltd.record.convert.TickConverter`` turns them into the same messages as in the core.
Other records: a loop event, a message for any topic as JSON (teleop, telemetry, faults: side
tasks, never the tick), and the run's outcome at close.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import orjson

from tiltd.control.manual import ManualOutputs, ManualState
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
from tiltd.record.convert import to_jsonable
from tiltd.runtime.controller import HoldInputs, HoldOutputs
from tiltd.runtime.shm import ByteRing

# record kinds (first byte)
R_TICK, R_EVENT, R_MESSAGE, R_OUTCOME = 1, 2, 3, 4

# inputs / outputs kinds
IN_NONE, IN_PICK, IN_HOLD, IN_JSON = 0, 1, 2, 9
OUT_NONE, OUT_PICK, OUT_MANUAL, OUT_HOLD, OUT_JSON = 0, 1, 2, 3, 9
# flags
F_STATE, F_TRUTH, F_COMMAND, F_GENERIC_MOTORS = 1, 2, 4, 8
F_EST_VALID = 16

MAX_FRAMES = 64

_HEAD = "<BqqqBBBBHBBHq16s"   # kind, tick, deadline, wake, n motors, n sent, n in, n out,
#                              flags, in kind, out kind, n frames, inputs' t_ns, loop mode
_MOTOR = "qddddqqqB"      # id, q, dq, tau, temperature, error code, t_ns, missed, nulls
_CMD = "qddddd"           # id, p, v, kp, kd, t_ff
_SAMPLE = "qddd"          # id, q, dq, tau
_OUT = "16s16sdd"         # phase, jog mode, theta, delta
_COMMAND = "24s16sd16s"   # operator command: name, axis, delta, mode
_FRAME = "BqIB8s"         # dir (0 tx, 1 rx), t_ns, arbitration id, length, data
_BLOB = struct.Struct("<I")
_EVENT_HEAD = struct.Struct("<qHHHH")
_N_NULL_TEMP, _N_NULL_ERR = 1, 2
_HEAD_ST = struct.Struct(_HEAD)
_NATIVE_STATES = (ManualState, ControllerState)
_OPTS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY
_N_HEAD = 14

EVENT = struct.Struct("<BqH")          # kind, t_ns, len(kind) then kind and detail utf-8
MESSAGE = struct.Struct("<BqH")        # kind, t_ns, len(topic) then topic and JSON


def _enc(text: str, cache: dict[str, bytes]) -> bytes:
    b = cache.get(text)
    if b is None:
        b = text.encode("utf-8", "replace")
        if len(cache) < 256:
            cache[text] = b
    return b


def _dec(raw: bytes) -> str:
    return raw.rstrip(b"\0").decode("utf-8", "replace")


def _cmd_flat(m_id: int, c: MotorCommand) -> tuple[Any, ...]:
    return (m_id, c.p_rad, c.v_rad_s, c.kp, c.kd, c.t_ff_nm)


class TickPacker:
    """The core's end: one record per tick, packed in place into ``ring``."""

    def __init__(self, ring: ByteRing) -> None:
        self.ring = ring
        self._structs: dict[tuple[int, ...], struct.Struct] = {}
        self._text: dict[str, bytes] = {}
        self.ticks = 0
        self.refused = 0          # records the full ring refused

    def _struct(self, key: tuple[int, ...]) -> struct.Struct:
        st = self._structs.get(key)
        if st is None:
            n_m, n_s, n_i, n_o, has_out, has_cmd, n_f = key
            st = struct.Struct(_HEAD + _MOTOR * n_m + _CMD * n_s + _SAMPLE * n_i + _CMD * n_o
                               + (_OUT if has_out else "") + (_COMMAND if has_cmd else "")
                               + _FRAME * n_f)
            self._structs[key] = st
        return st

    def pack(self, record: Any, state: Any = None, frames: list[Any] | None = None,
             truth: Any = None) -> bool:
        """One tick (a ``TickRecord``), with the controller ``state`` before the step (or
        None), the raw ``frames`` as ``(dir, t_ns, Frame)`` and the simulator's ``truth``
        (``(truth dict, object pose)`` or None). False when the ring was full."""
        text = self._text
        flat: list[Any] = []
        flags = 0
        blobs: list[bytes] = []
        motors = record.motors
        generic_motors = False
        for m_id, m in motors.items():
            if type(m) is not MotorState:
                generic_motors = True
                break
            temp, err = m.temperature_c, m.error_code
            flat += (m_id, m.q_rad, m.dq_rad_s, m.tau_nm, 0.0 if temp is None else temp,
                     0 if err is None else err, m.t_ns, m.missed,
                     (_N_NULL_TEMP if temp is None else 0) | (_N_NULL_ERR if err is None else 0))
        if generic_motors:
            flat = []
            flags |= F_GENERIC_MOTORS
            blobs.append(orjson.dumps({str(k): to_jsonable(v) for k, v in motors.items()},
                                      option=_OPTS))
            n_m = 0
        else:
            n_m = len(motors)
        sent = record.sent
        for m_id, c in sent.items():
            flat += _cmd_flat(m_id, c)
        # inputs
        inputs = record.inputs
        command = getattr(inputs, "command", None)
        n_i = 0
        in_kind = IN_JSON
        in_t = type(inputs)
        if in_t is ControllerInputs:
            in_kind = IN_PICK
        elif in_t is HoldInputs and inputs.motors is motors and not generic_motors:
            in_kind = IN_HOLD
        elif inputs is None:
            in_kind = IN_NONE
        if command is not None and in_kind != IN_JSON:
            if type(command) is OperatorCommand:
                flags |= F_COMMAND
            else:
                in_kind = IN_JSON
        if in_kind == IN_PICK:
            for m_id, s in inputs.motors.items():
                flat += (m_id, s.q_rad, s.dq_rad_s, s.tau_nm)
            n_i = len(inputs.motors)
        elif in_kind == IN_JSON:
            blobs.append(orjson.dumps(to_jsonable(inputs), option=_OPTS))
        # outputs
        outputs = record.outputs
        out_t = type(outputs)
        n_o = 0
        has_out = 0
        events: tuple[Any, ...] = ()
        if out_t is ControllerOutputs or out_t is ManualOutputs:
            out_kind = OUT_MANUAL if out_t is ManualOutputs else OUT_PICK
            events = outputs.events
            if any(type(e) is not Event for e in events):
                out_kind = OUT_JSON
        elif out_t is HoldOutputs:
            out_kind = OUT_HOLD
        elif outputs is None:
            out_kind = OUT_NONE
        else:
            out_kind = OUT_JSON
        if out_kind in (OUT_PICK, OUT_MANUAL, OUT_HOLD):
            for m_id, c in outputs.commands.items():
                flat += _cmd_flat(m_id, c)
            n_o = len(outputs.commands)
            has_out = 1
            if out_kind == OUT_HOLD:
                flat += (_enc(outputs.phase, text), b"", math.nan, math.nan)
            else:
                if outputs.estimate_valid:
                    flags |= F_EST_VALID
                flat += (_enc(outputs.phase, text),
                         _enc(outputs.jog_mode, text) if out_kind == OUT_MANUAL else b"",
                         outputs.theta_rad, outputs.delta_m)
        elif out_kind == OUT_JSON:
            blobs.append(orjson.dumps(to_jsonable(outputs), option=_OPTS))
        if flags & F_COMMAND:
            flat += (_enc(command.name, text), _enc(command.axis, text), command.delta,
                     _enc(command.mode, text))
        n_f = 0
        if frames:
            for d, t_ns, f in frames[:MAX_FRAMES]:
                data = f.data
                flat += (0 if d == "tx" else 1, t_ns, f.arbitration_id, len(data), data)
            n_f = min(len(frames), MAX_FRAMES)
        if state is not None:
            flags |= F_STATE
            # the pick's states: orjson's own dataclass encoding is their to_dict() (about
            # 4 us); other states through to_jsonable
            blobs.append(orjson.dumps(state, option=orjson.OPT_SERIALIZE_NUMPY)
                         if type(state) in _NATIVE_STATES
                         else orjson.dumps(to_jsonable(state), option=_OPTS))
        if truth is not None:
            flags |= F_TRUTH
            blobs.append(orjson.dumps(to_jsonable(truth), option=_OPTS))
        ev_bytes: list[bytes] = []
        for e in events if out_kind in (OUT_PICK, OUT_MANUAL) else ():
            k, a, b, r = (_enc(e.kind, text), _enc(e.from_phase, text),
                          _enc(e.to_phase, text), e.reason.encode("utf-8", "replace"))
            ev_bytes.append(_EVENT_HEAD.pack(e.t_ns, len(k), len(a), len(b), len(r))
                            + k + a + b + r)
        st = self._struct((n_m, len(sent), n_i, n_o, has_out, 1 if flags & F_COMMAND else 0,
                           n_f))
        extra = 2 + sum(4 + len(b) for b in blobs) + sum(len(b) for b in ev_bytes)
        ring = self.ring
        off = ring.reserve(st.size + extra)
        if off < 0:
            self.refused += 1
            return False
        buf = ring.buf
        st.pack_into(buf, off, R_TICK, record.tick, record.deadline_ns, record.wake_ns, n_m,
                     len(sent), n_i, n_o, flags, in_kind, out_kind, n_f,
                     getattr(inputs, "t_ns", 0) if in_kind in (IN_PICK, IN_HOLD) else 0,
                     _enc(record.mode, text), *flat)
        pos = off + st.size
        buf[pos] = len(ev_bytes)
        buf[pos + 1] = len(blobs)
        pos += 2
        for b in ev_bytes:
            buf[pos:pos + len(b)] = b
            pos += len(b)
        for b in blobs:
            _BLOB.pack_into(buf, pos, len(b))
            buf[pos + 4:pos + 4 + len(b)] = b
            pos += 4 + len(b)
        ring.commit()
        self.ticks += 1
        return True


def _pack_record(ring: ByteRing, head: struct.Struct, kind: int, t_ns: int, name: bytes,
                 body: bytes) -> bool:
    """One record: ``head`` (kind, time, len(name)), then ``name`` and ``body``."""
    off = ring.reserve(head.size + len(name) + len(body))
    if off < 0:
        return False
    buf = ring.buf
    head.pack_into(buf, off, kind, t_ns, len(name))
    pos = off + head.size
    buf[pos:pos + len(name)] = name
    buf[pos + len(name):pos + len(name) + len(body)] = body
    ring.commit()
    return True


def pack_event(ring: ByteRing, t_ns: int, kind: str, detail: str) -> bool:
    """A loop event (``LoopEvent``) into the ring."""
    return _pack_record(ring, EVENT, R_EVENT, t_ns, kind.encode("utf-8", "replace"),
                        detail.encode("utf-8", "replace"))


def pack_message(ring: ByteRing, topic: str, t_ns: int, data: bytes, kind: int = R_MESSAGE
                 ) -> bool:
    """A message for ``topic`` as JSON bytes (or the outcome, ``kind = R_OUTCOME``)."""
    return _pack_record(ring, MESSAGE, kind, t_ns, topic.encode("utf-8", "replace"), data)


# ---------------------------------------------------------------------- the recorder's side


@dataclass(frozen=True, slots=True)
class UnpackedTick:
    """A ``TickRecord``'s fields as the converter reads them, and what came with the tick."""

    tick: int
    deadline_ns: int
    wake_ns: int
    motors: dict[int, Any]
    sent: dict[int, MotorCommand]
    inputs: Any
    outputs: Any
    mode: str
    state: Any = None
    frames: list[tuple[str, int, Frame]] | None = None
    truth: Any = None

    @property
    def lateness_ns(self) -> int:
        return self.wake_ns - self.deadline_ns


class _Attrs(dict):  # type: ignore[type-arg]
    """A motor state given as JSON: its keys as attributes too (the scene reads ``q_rad``)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as exc:
            raise AttributeError(name) from exc


class TickUnpacker:
    """Rebuilds ticks from records (the recorder process)."""

    def __init__(self) -> None:
        self._structs: dict[tuple[int, ...], struct.Struct] = {}
        self._mode_cache: dict[bytes, str] = {}

    def _struct(self, key: tuple[int, ...]) -> struct.Struct:
        st = self._structs.get(key)
        if st is None:
            n_m, n_s, n_i, n_o, has_out, has_cmd, n_f = key
            st = struct.Struct(_HEAD + _MOTOR * n_m + _CMD * n_s + _SAMPLE * n_i + _CMD * n_o
                               + (_OUT if has_out else "") + (_COMMAND if has_cmd else "")
                               + _FRAME * n_f)
            self._structs[key] = st
        return st

    def tick(self, raw: bytes) -> UnpackedTick:
        (_, tick, deadline, wake, n_m, n_s, n_i, n_o, flags, in_kind, out_kind,
         n_f, in_t_ns, mode_b) = _HEAD_ST.unpack_from(raw)
        has_out = 1 if out_kind in (OUT_PICK, OUT_MANUAL, OUT_HOLD) else 0
        st = self._struct((n_m, n_s, n_i, n_o, has_out, 1 if flags & F_COMMAND else 0, n_f))
        v = st.unpack_from(raw)
        i = _N_HEAD
        motors: dict[int, Any] = {}
        for _ in range(n_m):
            m_id, q, dq, tau, temp, err, t_ns, missed, nulls = v[i:i + 9]
            motors[m_id] = MotorState(m_id, q, dq, tau,
                                      None if nulls & _N_NULL_TEMP else temp,
                                      None if nulls & _N_NULL_ERR else err, t_ns, missed)
            i += 9
        sent: dict[int, MotorCommand] = {}
        for _ in range(n_s):
            sent[v[i]] = MotorCommand(*v[i + 1:i + 6])
            i += 6
        samples: dict[int, MotorSample] = {}
        for _ in range(n_i):
            samples[v[i]] = MotorSample(*v[i + 1:i + 4])
            i += 4
        commands: dict[int, MotorCommand] = {}
        for _ in range(n_o):
            commands[v[i]] = MotorCommand(*v[i + 1:i + 6])
            i += 6
        phase = jog = ""
        theta = delta = math.nan
        if has_out:
            phase, jog = _dec(v[i]), _dec(v[i + 1])
            theta, delta = v[i + 2], v[i + 3]
            i += 4
        command = None
        if flags & F_COMMAND:
            command = OperatorCommand(_dec(v[i]), _dec(v[i + 1]), v[i + 2], _dec(v[i + 3]))
            i += 4
        frames: list[tuple[str, int, Frame]] = []
        for _ in range(n_f):
            d, t_ns, arb, n, data = v[i:i + 5]
            frames.append(("tx" if d == 0 else "rx", t_ns, Frame(arb, bytes(data[:n]))))
            i += 5
        pos = st.size
        n_ev, n_blobs = raw[pos], raw[pos + 1]
        pos += 2
        events: list[Event] = []
        for _ in range(n_ev):
            t_ns, lk, la, lb, lr = _EVENT_HEAD.unpack_from(raw, pos)
            pos += _EVENT_HEAD.size
            parts = []
            for n in (lk, la, lb, lr):
                parts.append(raw[pos:pos + n].decode("utf-8", "replace"))
                pos += n
            events.append(Event(t_ns, *parts))
        blobs: list[Any] = []
        for _ in range(n_blobs):
            (n,) = _BLOB.unpack_from(raw, pos)
            blobs.append(orjson.loads(raw[pos + 4:pos + 4 + n]))
            pos += 4 + n
        b = iter(blobs)
        if flags & F_GENERIC_MOTORS:
            motors = {int(k): _Attrs(m) if isinstance(m, dict) else m
                      for k, m in next(b).items()}
        if in_kind == IN_PICK:
            inputs: Any = ControllerInputs(in_t_ns, samples, command)
        elif in_kind == IN_HOLD:
            inputs = HoldInputs(in_t_ns, motors, command)
        elif in_kind == IN_JSON:
            inputs = next(b)
        else:
            inputs = None
        if out_kind == OUT_HOLD:
            outputs: Any = HoldOutputs(commands, phase)
        elif out_kind == OUT_PICK:
            outputs = ControllerOutputs(commands, phase, theta, delta,
                                        bool(flags & F_EST_VALID), tuple(events))
        elif out_kind == OUT_MANUAL:
            outputs = ManualOutputs(commands, phase, theta, delta, bool(flags & F_EST_VALID),
                                    tuple(events), jog)
        elif out_kind == OUT_JSON:
            outputs = next(b)
        else:
            outputs = None
        state = next(b) if flags & F_STATE else None
        truth = None
        if flags & F_TRUTH:
            t = next(b)
            truth = (t[0], tuple(t[1]))
        mode = self._mode_cache.get(mode_b)
        if mode is None:
            mode = self._mode_cache.setdefault(mode_b, _dec(mode_b))
        return UnpackedTick(tick, deadline, wake, motors, sent, inputs, outputs, mode, state,
                            frames or None, truth)
