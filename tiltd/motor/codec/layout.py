"""Bit-field packing driven by a profile's :class:`~tiltd.motor.profiles.Layout`, and the codec base.

Fields sit at bit offsets counted from the most significant bit of data byte 0; fixed-point
fields clamp, then truncate or round as the profile says. Every failure is a CodecError.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any

from tiltd.errors import CodecError
from tiltd.motor.codec.types import FirmwareCommand, Frame, MotorCommand, MotorReply
from tiltd.motor.profiles import FieldSpec, FirmwareProfile, Layout


def _encode_field(f: FieldSpec, x: float, rounding: str) -> int:
    mask = (1 << f.bits) - 1
    if f.kind == "const":
        return f.value
    if not isinstance(x, (int, float)) or not math.isfinite(x):
        raise CodecError(f"field {f.name}: expected a finite number, got {x!r}")
    if f.kind == "float32":
        try:
            return int.from_bytes(struct.pack(">f", x), "big")
        except OverflowError as exc:
            raise CodecError(f"field {f.name}: {x!r} does not fit a float32") from exc
    if f.kind == "uint":
        u = round((x - f.offset) / f.scale)
        return min(max(u, 0), mask)
    v = min(max(x / f.scale, f.min), f.max)
    u_f = (v - f.min) * mask / (f.max - f.min)
    u = int(u_f) if rounding == "truncate" else int(u_f + 0.5)
    return min(max(u, 0), mask)


def _decode_field(f: FieldSpec, u: int) -> float:
    if f.kind == "fixed":
        return (u * (f.max - f.min) / ((1 << f.bits) - 1) + f.min) * f.scale
    if f.kind == "uint":
        return u * f.scale + f.offset
    if f.kind == "float32":
        x: float = struct.unpack(">f", u.to_bytes(4, "big"))[0]
        if not math.isfinite(x):
            raise CodecError(f"field {f.name}: not a finite float32 ({x!r})")
        return x
    if u != f.value:
        raise CodecError(f"field {f.name}: expected 0x{f.value:X}, got 0x{u:X}")
    return float(u)


class Packer:
    """A layout compiled once for speed: pack and unpack in one pass, no attribute lookups.

    Arithmetic is written exactly as in the reference firmware's float_to_uint/uint_to_float
    (``(x - min) * mask / (max - min)``), so rounding at exact boundaries is reproducible.

    ``pack_seq`` / ``unpack_seq`` are the tick's paths for layouts whose fields are all
    big-endian fixed point or unsigned integers (:attr:`simple`): values in field order, no
    dict, the same arithmetic (the same bytes and values as ``pack`` / ``unpack``).
    ``pack_seq`` keeps each field's last value and bits: a field whose value is the last one
    (most fields of most commands: gains, feed-forward, a position within one step) takes
    its bits again instead of computing them.
    """

    __slots__ = ("_fields", "_last_u", "_last_x", "_simple", "_truncate", "layout", "length",
                 "names", "simple")

    def __init__(self, layout: Layout, rounding: str = "truncate") -> None:
        self.layout = layout
        self.length = layout.length
        self._truncate = rounding == "truncate"
        total = 8 * layout.length
        self._fields = tuple(
            (f, f.name, f.kind, total - f.bit - f.bits, (1 << f.bits) - 1,
             f.bits // 8 if f.byte_order == "little" else 0, f.min, f.max, f.max - f.min,
             f.scale, f.offset)
            for f in layout.fields)
        self.names = tuple(f.name for f in layout.fields)
        self.simple = all(f.kind in ("fixed", "uint") and f.byte_order == "big"
                          for f in layout.fields)
        # (shift, mask, fixed?, lo, hi, span, scale, offset) per field
        self._simple = tuple(
            (total - f.bit - f.bits, (1 << f.bits) - 1, f.kind == "fixed", f.min, f.max,
             f.max - f.min, f.scale, f.offset)
            for f in layout.fields) if self.simple else ()
        self._last_x: list[object] = [None] * len(self._simple)   # pack_seq: last values ...
        self._last_u = [0] * len(self._simple)                    # ... and their bits

    def pack_seq(self, xs: tuple[float, ...]) -> bytes:
        """Pack values given in field order (a :attr:`simple` layout). Raises CodecError."""
        if len(xs) != len(self._simple):
            raise CodecError(f"expected {len(self._simple)} values, got {len(xs)}")
        n = 0
        trunc = self._truncate
        last_x, last_u, simple = self._last_x, self._last_u, self._simple
        try:
            for i, x in enumerate(xs):
                if x == last_x[i]:          # the field's last value (finite): its last bits
                    n |= last_u[i]
                    continue
                shift, mask, fixed, lo, hi, span, scale, offset = simple[i]
                if x - x != 0.0:            # inf or nan (a non-number raises TypeError)
                    raise ValueError
                if fixed:
                    v = x / scale if scale != 1.0 else x
                    v = lo if v < lo else (hi if v > hi else v)
                    u_f = (v - lo) * mask / span
                    u = int(u_f) if trunc else int(u_f + 0.5)
                    u = (mask if u > mask else u) << shift
                else:
                    u = round((x - offset) / scale)
                    u = (0 if u < 0 else (mask if u > mask else u)) << shift
                n |= u
                last_x[i], last_u[i] = x, u
        except (TypeError, ValueError):
            for name, x in zip(self.names, xs):
                try:
                    finite = math.isfinite(x)
                except TypeError:
                    finite = False
                if not finite:
                    raise CodecError(f"field {name}: expected a finite number, got {x!r}"
                                     ) from None
            raise
        return n.to_bytes(self.length, "big")

    def unpack_seq(self, data: bytes) -> list[float]:
        """Unpack into values in field order (a :attr:`simple` layout); the length must match."""
        if len(data) != self.length:
            raise CodecError(f"expected {self.length} data bytes, got {len(data)}")
        n = int.from_bytes(data, "big")
        out = []
        for shift, mask, fixed, lo, _hi, span, scale, offset in self._simple:
            u = (n >> shift) & mask
            if fixed:
                x = u * span / mask + lo
                out.append(x * scale if scale != 1.0 else x)
            else:
                out.append(u * scale + offset)
        return out

    def pack(self, values: Mapping[str, float]) -> bytes:
        """Pack named physical values into bytes (missing fields are 0). Raises CodecError."""
        n = 0
        get = values.get
        for f, name, kind, shift, mask, little, lo, hi, span, scale, offset in self._fields:
            if kind == "fixed":
                x = get(name, 0.0)
                if not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise CodecError(f"field {name}: expected a finite number, got {x!r}")
                v = x / scale if scale != 1.0 else x
                v = lo if v < lo else min(v, hi)
                u_f = (v - lo) * mask / span
                u = int(u_f) if self._truncate else int(u_f + 0.5)
                u = min(u, mask)
            else:
                u = _encode_field(f, get(name, 0.0), "round")
            if little:
                u = int.from_bytes(u.to_bytes(little, "big"), "little")
            n |= u << shift
        return n.to_bytes(self.length, "big")

    def unpack(self, data: bytes) -> dict[str, float]:
        """Unpack bytes into named physical values; the length must match exactly."""
        if len(data) != self.length:
            raise CodecError(f"expected {self.length} data bytes, got {len(data)}")
        n = int.from_bytes(data, "big")
        out: dict[str, float] = {}
        for f, name, kind, shift, mask, little, lo, _hi, span, scale, _off in self._fields:
            u = (n >> shift) & mask
            if little:
                u = int.from_bytes(u.to_bytes(little, "big"), "little")
            if kind == "fixed":
                x = u * span / mask + lo
                out[name] = x * scale if scale != 1.0 else x
            else:
                out[name] = _decode_field(f, u)
        return out


def pack(layout: Layout, values: Mapping[str, float], rounding: str) -> bytes:
    """Pack named physical values into the layout's bytes (missing fields are 0)."""
    return Packer(layout, rounding).pack(values)


def unpack(layout: Layout, data: bytes) -> dict[str, float]:
    """Unpack bytes into named physical values; the length must match exactly."""
    return Packer(layout).unpack(data)


class MotorCodec:
    """Encode and decode every frame of one profile, host side and firmware side."""

    def __init__(self, profile: FirmwareProfile) -> None:
        self.profile = profile
        self._cmd = Packer(profile.command_layout, profile.rounding)
        self._reply = Packer(profile.reply, profile.rounding)
        self._specials = {f.data: name for name, f in profile.frames.items()}
        # the tick's paths: command fields by MotorCommand attribute order, reply fields by
        # MotorReply's (-1: not in the layout); None where the layout is not simple
        order = ("p_rad", "v_rad_s", "kp", "kd", "t_ff_nm")
        names = self._cmd.names
        self._cmd_index: tuple[int, ...] | None = (
            tuple(order.index(n) for n in names)
            if self._cmd.simple and set(names) <= set(order) else None)
        self._cmd_identity = self._cmd_index == tuple(range(len(order)))   # fields in order
        rnames = self._reply.names
        self._reply_index: tuple[int, ...] | None = (
            tuple(rnames.index(n) if n in rnames else -1
                  for n in ("motor_id", "p_rad", "v_rad_s", "tau_nm", "temperature_c",
                            "error_code", "voltage_v", "opcode"))
            if self._reply.simple and {"p_rad", "v_rad_s", "tau_nm"} <= set(rnames) else None)
        self._reply_pvt = self._straight_reply_plan()
        # the reply's motor id field (profiles with one reply id): bits to its end, mask
        f = profile.reply.field("motor_id")
        self._reply_id_end = (f.bit + f.bits, (1 << f.bits) - 1) if f is not None else None
        self._command_ids: dict[int, int] = {}    # motor id -> command id, checked once

    def _straight_reply_plan(self) -> tuple[Any, ...] | None:
        """For :meth:`reply_values` without the field loop: (id shift, id mask, then shift,
        mask, min, span of p, v and tau) when the reply holds no temperature or error code,
        p, v and tau are fixed point with scale 1 and the motor id (if any) an unsigned
        integer with scale 1 and offset 0 (the MIT layouts); else None."""
        ri = self._reply_index
        if ri is None or ri[4] >= 0 or ri[5] >= 0:
            return None
        simple = self._reply._simple   # (shift, mask, fixed?, lo, hi, span, scale, offset)
        plan: list[Any] = [0, 0]
        if ri[0] >= 0:
            shift, mask, fixed, _lo, _hi, _span, scale, offset = simple[ri[0]]
            if fixed or scale != 1.0 or offset != 0.0:
                return None
            plan = [shift, mask]
        for i in ri[1:4]:
            shift, mask, fixed, lo, _hi, span, scale, _offset = simple[i]
            if not fixed or scale != 1.0:
                return None
            plan += [shift, mask, lo, span]
        return tuple(plan)

    # ---- host side -----------------------------------------------------------------------
    def _check_id(self, motor_id: int) -> None:
        ids = self.profile.ids
        limit = (1 << 29) - 1 if ids.extended else 0x7FF
        if not isinstance(motor_id, int) or not 0 <= ids.command_id(motor_id) <= limit \
                or motor_id < 0 or motor_id > 0xFF:
            raise CodecError(f"motor id {motor_id!r} out of range for {self.profile.name}")

    def _command_id(self, motor_id: int) -> int:
        """The command frame's arbitration id; raises CodecError for an id out of range."""
        cid = self._command_ids.get(motor_id) if type(motor_id) is int else None
        if cid is None:
            self._check_id(motor_id)
            cid = self.profile.ids.command_id(motor_id)
            if type(motor_id) is int:
                self._command_ids[motor_id] = cid
        return cid

    def encode_command(self, motor_id: int, cmd: MotorCommand) -> Frame:
        raise NotImplementedError

    def encode_torque(self, motor_id: int, tau_nm: float, duration_s: float | None = None
                      ) -> Frame:
        """A pure-torque command (kp = kd = 0); ``duration_s`` only where the protocol has it."""
        return self.encode_command(motor_id, MotorCommand(t_ff_nm=tau_nm))

    def encode_special(self, motor_id: int, name: str) -> Frame:
        """A special frame by name: ``enter``, ``exit`` or ``zero``."""
        self._check_id(motor_id)
        frame = self.profile.frames.get(name)
        if frame is None:
            raise CodecError(f"profile {self.profile.name} has no {name!r} frame")
        return Frame(self.profile.ids.command_id(motor_id), frame.data)

    def reply_motor_id(self, frame: Frame) -> int | None:
        """The motor a frame is a reply from, or None if it is no reply of this profile."""
        ids = self.profile.ids
        if ids.reply_adds_motor_id:
            m = frame.arbitration_id - ids.reply_base
            return m if 0 <= m <= 0xFF else None
        if frame.arbitration_id != ids.reply_base:
            return None
        return self.payload_motor_id(frame.data)

    def payload_motor_id(self, data: bytes) -> int | None:
        """The motor id field of a reply's data (a profile with one reply id for all its
        motors), or None if the data is too short to hold it."""
        if not data:
            return None
        assert self._reply_id_end is not None  # validated by the loader
        end, mask = self._reply_id_end
        bits = 8 * len(data)
        return (int.from_bytes(data, "big") >> (bits - end)) & mask if bits >= end else None

    def decode_reply(self, frame: Frame, motor_id: int | None = None) -> MotorReply:
        """Decode a status reply (``motor_id``: what :meth:`reply_motor_id` said, when the
        caller asked already). Raises CodecError on a wrong id, length or value."""
        if motor_id is None:
            motor_id = self.reply_motor_id(frame)
        if motor_id is None:
            raise CodecError(f"id 0x{frame.arbitration_id:03X} is no reply of "
                             f"{self.profile.name}")
        ri = self._reply_index
        if ri is not None:
            vals = self._reply.unpack_seq(frame.data)
            i_id, i_p, i_v, i_t, i_temp, i_err, i_volt, i_op = ri
            if i_id >= 0 and int(vals[i_id]) != motor_id:
                raise CodecError(f"reply on id of motor {motor_id} names motor "
                                 f"{int(vals[i_id])}")
            return MotorReply(motor_id, vals[i_p], vals[i_v], vals[i_t],
                              vals[i_temp] if i_temp >= 0 else None,
                              int(vals[i_err]) if i_err >= 0 else None,
                              vals[i_volt] if i_volt >= 0 else None,
                              int(vals[i_op]) if i_op >= 0 else None)
        v = self._reply.unpack(frame.data)
        if "motor_id" in v and int(v["motor_id"]) != motor_id:
            raise CodecError(f"reply on id of motor {motor_id} names motor {int(v['motor_id'])}")
        temp = v.get("temperature_c")
        err = v.get("error_code")
        volt = v.get("voltage_v")
        op = v.get("opcode")
        return MotorReply(motor_id, v["p_rad"], v["v_rad_s"], v["tau_nm"], temp,
                          None if err is None else int(err), volt,
                          None if op is None else int(op))

    def reply_values(self, data: bytes, motor_id: int) -> tuple[
            float, float, float, float | None, int | None]:
        """What :meth:`decode_reply` gives of a reply from ``motor_id`` (its data bytes):
        position, velocity, torque, temperature and error code (None where the profile has
        none), without building a :class:`MotorReply` (the bus's tick path). The same values
        and the same CodecErrors."""
        plan = self._reply_pvt
        if plan is not None:    # unpack_seq's arithmetic for the three fields and the id
            if len(data) != self._reply.length:
                raise CodecError(f"expected {self._reply.length} data bytes, got {len(data)}")
            n = int.from_bytes(data, "big")
            i_s, i_m, p_s, p_m, p_lo, p_span, v_s, v_m, v_lo, v_span, t_s, t_m, t_lo, t_span \
                = plan
            if i_m and (n >> i_s) & i_m != motor_id:
                raise CodecError(f"reply on id of motor {motor_id} names motor "
                                 f"{(n >> i_s) & i_m}")
            return (((n >> p_s) & p_m) * p_span / p_m + p_lo,
                    ((n >> v_s) & v_m) * v_span / v_m + v_lo,
                    ((n >> t_s) & t_m) * t_span / t_m + t_lo, None, None)
        ri = self._reply_index
        if ri is None:
            r = self.decode_reply(Frame(self.profile.ids.reply_id(motor_id), data), motor_id)
            return r.p_rad, r.v_rad_s, r.tau_nm, r.temperature_c, r.error_code
        vals = self._reply.unpack_seq(data)
        i_id, i_p, i_v, i_t, i_temp, i_err, _i_volt, _i_op = ri
        if i_id >= 0 and int(vals[i_id]) != motor_id:
            raise CodecError(f"reply on id of motor {motor_id} names motor {int(vals[i_id])}")
        return (vals[i_p], vals[i_v], vals[i_t], vals[i_temp] if i_temp >= 0 else None,
                int(vals[i_err]) if i_err >= 0 else None)

    # ---- firmware side (the simulator) ---------------------------------------------------
    def command_motor_id(self, frame: Frame) -> int | None:
        """The motor a command frame is addressed to, or None if it is none of this profile's."""
        m = frame.arbitration_id - self.profile.ids.command_base
        return m if 0 <= m <= 0xFF else None

    def decode_command(self, frame: Frame) -> FirmwareCommand:
        """Decode a command frame as the firmware would. Raises CodecError if malformed."""
        motor_id = self.command_motor_id(frame)
        if motor_id is None:
            raise CodecError(f"id 0x{frame.arbitration_id:03X} is no command id")
        special = self._specials.get(bytes(frame.data))
        if special is not None:
            return FirmwareCommand(motor_id, special, opcode=frame.data[0])
        ci = self._cmd_index
        if ci is not None:
            vals = self._cmd.unpack_seq(frame.data)
            xs = [0.0] * 5
            for i, x in zip(ci, vals, strict=True):
                xs[i] = x
            return FirmwareCommand(motor_id, "command", MotorCommand(*xs))
        v = self._cmd.unpack(frame.data)
        cmd = MotorCommand(v.get("p_rad", 0.0), v.get("v_rad_s", 0.0), v.get("kp", 0.0),
                           v.get("kd", 0.0), v.get("t_ff_nm", 0.0))
        op = v.get("opcode")
        return FirmwareCommand(motor_id, "command", cmd, v.get("duration_s"),
                               None if op is None else int(op))

    def encode_reply(self, motor_id: int, reply: MotorReply, opcode: int = 0) -> Frame:
        """Encode a status reply as the firmware would (values clamped to the ranges)."""
        self._check_id(motor_id)
        values: dict[str, float] = {
            "motor_id": motor_id, "p_rad": reply.p_rad, "v_rad_s": reply.v_rad_s,
            "tau_nm": reply.tau_nm, "temperature_c": reply.temperature_c or 0.0,
            "error_code": reply.error_code or 0, "voltage_v": reply.voltage_v or 0.0,
            "opcode": opcode, "reserved": 0,
        }
        data = self._reply.pack(values)
        return Frame(self.profile.ids.reply_id(motor_id), data)
