"""Emulated firmware details: temperature and its error code, torque-protocol watchdog,
encoder quantization, fault determinism, and serving a channel from a thread."""

from __future__ import annotations

import itertools
import math
import threading
import time
import tomllib
from pathlib import Path

import can
import pytest
from conftest import needs_af_can

from tiltd.errors import ConfigError, MotorFault
from tiltd.motor.codec import Frame, MotorCommand, codec_for
from tiltd.motor.profiles import load_profile, parse_profile
from tiltd.motor.state import MotorSpec
from tiltd_sim.faults import FaultConfig, FaultInjector
from tiltd_sim.motor_model import quantize_encoder, step_joint
from tiltd_sim.serve import serve

from .rig import rig, run

PROFILES = Path(__file__).resolve().parents[2] / "firmware_profiles"


def _hot_t8() -> object:
    d = tomllib.loads((PROFILES / "ht8108-j6-mit-t8.toml").read_text())
    d["thermal"].update(time_constant_s=0.5, limit_c=30.0)
    return parse_profile(d, "hot-t8")


def test_temperature_rises_then_error_code() -> None:
    prof = _hot_t8()

    async def go() -> None:
        with rig(prof, specs=[MotorSpec(1, prof)]) as r:  # type: ignore[arg-type]
            s = await r.bus.start()
            temps = [s[1].temperature_c]
            with pytest.raises(MotorFault, match="over-temperature"):
                for _ in range(2000):
                    s = await r.tick({1: MotorCommand(t_ff_nm=10.0)})
                    temps.append(s[1].temperature_c)
            assert temps[0] == 25.0 and temps[-1] is not None and temps[-1] > 29.0
            assert all(b >= a for a, b in itertools.pairwise(temps))  # type: ignore[operator]
            r.vclock.advance(2_000_000)
            assert r.sim.motor(1).error_code == 1 and r.sim.motor(1).tau_nm == 0.0
            await r.bus.stop()
    run(go())


def test_nc_duration_is_the_watchdog() -> None:
    prof = load_profile("ht8108-j6-nc")
    codec = codec_for(prof)

    async def go() -> None:
        with rig(prof, specs=[MotorSpec(1, prof)]) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(t_ff_nm=2.0)}, 3)
            assert r.sim.motor(1).tau_nm == pytest.approx(2.0, abs=1e-6)
            # a 5 ms command by hand: limp 5 ms later
            r.bus.can_bus.send(can.Message(arbitration_id=1, is_extended_id=False,
                                           data=codec.encode_torque(1, 2.0, 0.005).data))
            r.vclock.advance(4_000_000)
            assert not r.sim.motor(1).limp
            r.vclock.advance(3_000_000)
            assert r.sim.motor(1).limp and r.sim.motor(1).tau_nm == 0.0
            await r.bus.stop()
    run(go())


def test_commands_ignored_out_of_motor_mode_and_malformed_counted() -> None:
    async def go() -> None:
        with rig() as r:
            r.bus.can_bus.send(can.Message(arbitration_id=1, is_extended_id=False,
                                           data=bytes.fromhex("7FFF7FF000000954")))
            r.bus.can_bus.send(can.Message(arbitration_id=1, is_extended_id=False,
                                           data=b"\x01\x02"))
            r.vclock.advance(5_000_000)
            fw = r.sim.motor(1)
            assert not fw.motor_mode and fw.tau_nm == 0.0 and fw.frames_malformed == 1
            assert fw.replies_sent == 1  # the well-formed frame is answered even so
    run(go())


def test_encoder_quantization() -> None:
    mech = load_profile("ht8108-j6-mit").mechanics
    step = mech.encoder_step_rad
    assert step == pytest.approx(2 * 3.141592653589793 / (16384 * 6))
    assert quantize_encoder(0.4 * step, mech) == 0.0
    assert quantize_encoder(0.6 * step, mech) == pytest.approx(step)


def test_coulomb_friction_sticks() -> None:
    mech = load_profile("ht8108-j6-mit").mechanics
    q, dq = step_joint(0.0, 0.0, 0.5 * mech.coulomb_nm, 0.01, mech, 0.001)
    assert (q, dq) == (0.0, 0.0)
    q, dq = step_joint(0.0, 0.0, 1.0, 0.01, mech, 0.001)
    assert dq > 0 and q > 0


def test_fault_injection_is_seeded() -> None:
    cfg = FaultConfig(drop_reply_p=0.3, corrupt_reply_p=0.3, drop_command_p=0.1)
    def draws(seed: int) -> list[object]:
        f = FaultInjector(cfg, seed)
        return [(f.drop_command(1), f.reply_fate(1), f.corrupt(bytes(6))) for _ in range(200)]
    assert draws(5) == draws(5)
    assert draws(5) != draws(6)
    with pytest.raises(ConfigError, match="drop_reply_p"):
        FaultConfig(drop_reply_p=1.5)


def test_serve_virtual_channel_from_thread() -> None:
    stop = threading.Event()
    th = threading.Thread(target=serve, args=("virtual", "tiltd-serve-test", "ht8108-j6-mit",
                                              [1, 2]), kwargs={"stop": stop}, daemon=True)
    th.start()
    codec = codec_for(load_profile("ht8108-j6-mit"))
    with can.Bus(interface="virtual", channel="tiltd-serve-test") as bus:
        try:
            reply = None
            for _ in range(100):  # the server thread may not be listening yet
                bus.send(can.Message(arbitration_id=2, is_extended_id=False,
                                     data=codec.encode_special(2, "enter").data))
                msg = bus.recv(timeout=0.05)
                if msg is not None:
                    reply = codec.decode_reply(Frame(msg.arbitration_id, bytes(msg.data)))
                    break
            assert reply is not None and reply.motor_id == 2
        finally:
            stop.set()
            th.join(timeout=5.0)
    assert not th.is_alive()


@needs_af_can
def test_sim_serve_on_vcan0() -> None:  # pragma: no cover - needs a kernel with AF_CAN
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "tiltd", "sim", "serve", "--interface",
                             "socketcan", "--channel", "vcan0", "--duration", "10"])
    try:
        codec = codec_for(load_profile("ht8108-j6-mit"))
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            deadline = time.monotonic() + 8
            got = None
            while got is None and time.monotonic() < deadline:
                bus.send(can.Message(arbitration_id=1, is_extended_id=False,
                                     data=codec.encode_special(1, "enter").data))
                got = bus.recv(timeout=0.2)
            assert got is not None and got.arbitration_id == 0 and got.data[0] == 1
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_inertia_load_follows_the_protocol() -> None:
    from tiltd_sim.loads import InertiaLoad, Load

    mech = load_profile("ht8108-j6-mit").mechanics
    load = InertiaLoad({1: mech, 2: mech}, {1: 0.01})
    assert isinstance(load, Load) and load.motor_ids == (1, 2)
    assert load.inertia_kg_m2(1) == pytest.approx(0.01 + mech.reflected_inertia_kg_m2)
    assert load.inertia_kg_m2(2) == pytest.approx(mech.reflected_inertia_kg_m2)
    for _ in range(1000):  # 1 s at 1 Nm from rest
        load.step({1: 1.0}, 0.001)
    q, dq = load.joint_state(1)
    j, b, c = load.inertia_kg_m2(1), mech.viscous_nm_s_rad, mech.coulomb_nm
    expected = (1.0 - c) / b * (1.0 - math.exp(-b * 1.0 / j))  # first-order analytic speed
    assert dq == pytest.approx(expected, rel=0.02)
    assert 0.0 < q < dq * 1.0
    assert load.joint_state(2) == (0.0, 0.0)
