"""Golden bytes per profile, worked out by hand (arithmetic in the comments).

MIT fixed point: u = (x - min) * (2**bits - 1) / (max - min), truncated (ht8108-j6-mit) or
rounded (ht8108-j6-mit-t8). Bit 0 is the MSB of byte 0.
"""

from __future__ import annotations

import pytest

from tiltd.motor.codec import Frame, MotorCommand, codec_for
from tiltd.motor.profiles import load_profile

MIT = codec_for(load_profile("ht8108-j6-mit"))
T8 = codec_for(load_profile("ht8108-j6-mit-t8"))
NC = codec_for(load_profile("ht8108-j6-nc"))


def test_mit_hold_command() -> None:
    # p=0: 95.5*65535/191 = 32767.5 -> 32767 = 7FFF; v=0: 45*4095/90 = 2047.5 -> 7FF;
    # kp=100: 100*4095/500 = 819 = 333; kd=2.4: 2.4*4095/5 = 1965.6 -> 1965 = 7AD; t=0 -> 7FF
    # bytes: 7F FF | 7F | F3 | 33 | 7A | D7 | FF
    f = MIT.encode_command(1, MotorCommand(0.0, 0.0, 100.0, 2.4, 0.0))
    assert f == Frame(0x001, bytes.fromhex("7FFF7FF3337AD7FF"))
    assert f.cansend() == "001#7FFF7FF3337AD7FF"


def test_mit_torque_command() -> None:
    # t=3: 21*4095/36 = 2388.75 -> 2388 = 954; kp = kd = 0 -> 000
    f = MIT.encode_command(2, MotorCommand(t_ff_nm=3.0))
    assert f.cansend() == "002#7FFF7FF000000954"


def test_mit_clamps_to_ranges() -> None:
    # p=200 -> FFFF, v=-100 -> 000, kp=1000 -> FFF, kd=-1 -> 000, t=18 -> FFF
    f = MIT.encode_command(1, MotorCommand(200.0, -100.0, 1000.0, -1.0, 18.0))
    assert f.data == bytes.fromhex("FFFF000FFF000FFF")


def test_mit_special_frames() -> None:
    assert MIT.encode_special(1, "enter").cansend() == "001#FFFFFFFFFFFFFFFC"
    assert MIT.encode_special(2, "exit").cansend() == "002#FFFFFFFFFFFFFFFD"
    assert MIT.encode_special(1, "zero").cansend() == "001#FFFFFFFFFFFFFFFE"


def test_mit_reply_current_nibble() -> None:
    # 01 | 7FFF | 7F F | A BC: tau is ((d[4] & 0x0F) << 8) | d[5] = 0xABC = 2748
    # tau = 2748*36/4095 - 18 = 6.158241...; v = 0x7FF = 2047 -> 2047*90/4095 - 45
    r = MIT.decode_reply(Frame(0x000, bytes.fromhex("017FFF7FFABC")))
    assert r.motor_id == 1
    assert r.tau_nm == pytest.approx(2748 * 36 / 4095 - 18)
    assert r.v_rad_s == pytest.approx(2047 * 90 / 4095 - 45)
    assert r.p_rad == pytest.approx(32767 * 191 / 65535 - 95.5)
    assert r.temperature_c is None and r.error_code is None


def test_mit_reply_extremes() -> None:
    r = MIT.decode_reply(Frame(0x000, bytes.fromhex("02FFFFFFF000")))
    assert (r.motor_id, r.p_rad, r.v_rad_s, r.tau_nm) == (2, 95.5, 45.0, -18.0)


def test_t8_hold_command_rounds() -> None:
    # p=0: 12.5*65535/25 = 32767.5 -> 32768 = 8000; v: 65*4095/130 = 2047.5 -> 800;
    # kp=100 -> 333; kd=2.4: 1965.6 -> 1966 = 7AE; t: 40*4095/80 = 2047.5 -> 800
    # bytes: 80 00 | 80 | 03 | 33 | 7A | E8 | 00
    f = T8.encode_command(1, MotorCommand(0.0, 0.0, 100.0, 2.4, 0.0))
    assert f.cansend() == "001#80008003337AE800"


def test_t8_reply_temperature_and_error() -> None:
    # 01 | 8000 | 800 | 800 | 41 = 65 -> 65-40 = 25 C | 01 over-temperature
    r = T8.decode_reply(Frame(0x000, bytes.fromhex("0180008008004101")))
    assert r.p_rad == pytest.approx(32768 * 25 / 65535 - 12.5)
    assert r.v_rad_s == pytest.approx(2048 * 130 / 4095 - 65)
    assert r.tau_nm == pytest.approx(2048 * 80 / 4095 - 40)
    assert r.temperature_c == 25.0 and r.error_code == 1
    assert T8.profile.error_codes[1] == "over-temperature"


def test_nc_torque_command() -> None:
    # 93 | float32 1.5 = 0x3FC00000, little-endian 00 00 C0 3F | 25 ms = 0x000019 LE 19 00 00
    f = NC.encode_torque(2, 1.5)
    assert f.cansend() == "002#930000C03F190000"
    assert NC.encode_torque(1, 100.0).data[1:5] == bytes.fromhex("00009041")  # clamped to 18


def test_nc_start_stop() -> None:
    assert NC.encode_special(2, "enter").cansend() == "002#9100000000000000"
    assert NC.encode_special(2, "exit").cansend() == "002#9200000000000000"


def test_nc_reply_layout() -> None:
    # on 0x100 + 2 | 93 | 00 | 41 = 65 C | position LE 00 40 -> 0x4000 = 16384
    # -> 16384*25/65535 - 12.5 | speed 0x800 | torque 0x7FF -> (2047*2/4095 - 1)*18
    r = NC.decode_reply(Frame(0x102, bytes.fromhex("9300410040 8007FF".replace(" ", ""))))
    assert r.motor_id == 2 and r.opcode == 0x93 and r.temperature_c == 65.0
    assert r.p_rad == pytest.approx(16384 * 25 / 65535 - 12.5)
    assert r.v_rad_s == pytest.approx(2048 * 130 / 4095 - 65)
    assert r.tau_nm == pytest.approx((2047 * 2 / 4095 - 1) * 18)


def test_nc_rejects_gains() -> None:
    from tiltd.errors import CodecError

    with pytest.raises(CodecError, match="torque-only"):
        NC.encode_command(1, MotorCommand(kp=10.0))
    with pytest.raises(CodecError, match="no 'zero' frame"):
        NC.encode_special(1, "zero")
