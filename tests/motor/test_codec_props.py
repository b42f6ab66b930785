"""Round trips within one quantization step (hypothesis) and fuzzed decoding."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltd.errors import CodecError, TiltdError
from tiltd.motor.codec import Frame, MotorCommand, MotorReply, codec_for
from tiltd.motor.profiles import list_profiles, load_profile

CODECS = {n: codec_for(load_profile(n)) for n in list_profiles()}
MIT_NAMES = [n for n, c in CODECS.items() if c.profile.family == "mit"]


def _in_range(draw: st.DrawFn, lo: float, hi: float) -> float:
    return draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))


@st.composite
def commands(draw: st.DrawFn, name: str) -> MotorCommand:
    p = CODECS[name].profile
    return MotorCommand(*(_in_range(draw, *p.range_of(k))
                          for k in ("p_rad", "v_rad_s", "kp", "kd", "t_ff_nm")))


def _step(name: str, field: str, layout: str) -> float:
    p = CODECS[name].profile
    lay = p.command_layout if layout == "command" else p.reply
    f = lay.field(field)
    assert f is not None
    return f.step


@pytest.mark.parametrize("name", MIT_NAMES)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_mit_command_round_trip(name: str, data: st.DataObject) -> None:
    codec = CODECS[name]
    cmd = data.draw(commands(name))
    back = codec.decode_command(codec.encode_command(3, cmd))
    assert back.motor_id == 3 and back.kind == "command" and back.command is not None
    for k in ("p_rad", "v_rad_s", "kp", "kd", "t_ff_nm"):
        step = _step(name, k, "command")
        assert abs(getattr(back.command, k) - getattr(cmd, k)) <= step * (1 + 1e-9), k


@pytest.mark.parametrize("name", list(CODECS))
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_reply_round_trip(name: str, data: st.DataObject) -> None:
    codec = CODECS[name]
    p = codec.profile
    vals = {k: data.draw(st.floats(*p.range_of(k), allow_nan=False))
            for k in ("p_rad", "v_rad_s", "tau_nm")}
    temp = float(data.draw(st.integers(0, 150)))
    err = data.draw(st.integers(0, 6))
    motor_id = data.draw(st.integers(1, 32))
    sent = MotorReply(motor_id, vals["p_rad"], vals["v_rad_s"], vals["tau_nm"], temp, err)
    back = codec.decode_reply(codec.encode_reply(motor_id, sent))
    assert back.motor_id == motor_id
    for k, v in vals.items():
        assert abs(getattr(back, k) - v) <= _step(name, k, "reply") * (1 + 1e-9), k
    if p.reply.field("temperature_c") is not None:
        assert back.temperature_c == temp
    if p.reply.field("error_code") is not None:
        assert back.error_code == err


@settings(max_examples=150, deadline=None)
@given(tau=st.floats(-18.0, 18.0, allow_nan=False))
def test_nc_torque_round_trip(tau: float) -> None:
    codec = CODECS["ht8108-j6-nc"]
    back = codec.decode_command(codec.encode_torque(1, tau))
    assert back.command is not None and back.duration_s == pytest.approx(0.025)
    assert back.command.t_ff_nm == pytest.approx(tau, rel=1e-6, abs=1e-6)  # float32


@pytest.mark.parametrize("name", list(CODECS))
@settings(max_examples=400, deadline=None)
@given(ident=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_fuzzed_decoding_raises_only_codec_error(name: str, ident: int, data: bytes) -> None:
    codec = CODECS[name]
    for decode in (codec.decode_reply, codec.decode_command):
        try:
            out = decode(Frame(ident, data))
        except CodecError:
            continue
        for v in out.to_dict().values() if hasattr(out, "to_dict") else ():
            assert v is None or math.isfinite(v)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_commands_rejected(bad: float) -> None:
    for codec in CODECS.values():
        with pytest.raises(CodecError):
            codec.encode_torque(1, bad)
    with pytest.raises(CodecError):
        CODECS["ht8108-j6-mit"].encode_command(1, MotorCommand(p_rad=bad))


def test_wrong_length_and_id() -> None:
    mit = CODECS["ht8108-j6-mit"]
    with pytest.raises(CodecError, match="expected 6 data bytes"):
        mit.decode_reply(Frame(0x000, bytes(7)))
    with pytest.raises(CodecError, match="no reply"):
        mit.decode_reply(Frame(0x123, bytes(6)))
    nc = CODECS["ht8108-j6-nc"]
    with pytest.raises(CodecError, match="expected 0x93"):
        nc.decode_command(Frame(0x001, bytes(8)))
    with pytest.raises(TiltdError):
        mit.encode_command(-1, MotorCommand())


def test_frame_parse() -> None:
    assert Frame.parse("001#7FFF") == Frame(1, b"\x7f\xff")
    assert Frame.parse("(1700000000.000001) can0 000#017FFF7FFABC") == \
        Frame(0, bytes.fromhex("017FFF7FFABC"))
    assert Frame.parse("  can0  002   [3]  0A 0B 0C") == Frame(2, b"\x0a\x0b\x0c")
    for bad in ("7FFF", "#12", "can0 001 [3] 0A", "zz#00", ""):
        with pytest.raises(CodecError):
            Frame.parse(bad)


@pytest.mark.parametrize("name", sorted(CODECS))
@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=8, max_size=8),
       raw=st.binary(min_size=8, max_size=8))
def test_the_ticks_fast_paths_give_the_same_bytes_and_values(
        name: str, values: list[float], raw: bytes) -> None:
    """pack_seq / unpack_seq (the tick's paths) agree with pack / unpack bit for bit, clamping
    out-of-range values included."""
    from tiltd.motor.codec.layout import Packer

    prof = CODECS[name].profile
    for layout in (prof.command_layout, prof.reply):
        pk = Packer(layout, prof.rounding)
        if not pk.simple:
            continue
        xs = tuple(values[:len(pk.names)])
        assert pk.pack_seq(xs) == pk.pack(dict(zip(pk.names, xs, strict=True)))
        data = raw[:pk.length]
        assert pk.unpack_seq(data) == list(pk.unpack(data).values())
    cmd = MotorCommand(*values[:5])
    codec = CODECS[name]
    if prof.family == "mit":
        slow = Frame(prof.ids.command_id(1), Packer(prof.command_layout, prof.rounding).pack(
            cmd.to_dict()))
        assert codec.encode_command(1, cmd) == slow
        fw = codec.decode_command(slow).command
        assert fw is not None
        assert fw.to_dict() == Packer(prof.command_layout).unpack(slow.data)
