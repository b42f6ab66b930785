"""The motor bus against the emulated firmware on one virtual bus (lockstep unless named)."""

from __future__ import annotations

import math

import can
import pytest

from tiltd.errors import BusError, MotorFault
from tiltd.motor.codec import MotorCommand
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec
from tiltd_sim.faults import FaultConfig

from .rig import rig, run

HOLD = {"kp": 100.0, "kd": 2.4}


def test_enable_hold_move_read_back() -> None:
    async def go() -> None:
        with rig() as r:
            states = await r.bus.start()
            assert set(states) == {1, 2}
            assert all(r.sim.motor(m).motor_mode for m in (1, 2))
            s = await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 200)
            assert abs(s[1].q_rad) < 0.01 and abs(s[2].q_rad) < 0.01
            # steps the hold reaches within the rated torque (kp * 0.05 rad = 5 N m)
            s = await r.tick({1: MotorCommand(0.05, **HOLD), 2: MotorCommand(-0.05, **HOLD)}, 800)
            assert s[1].q_rad == pytest.approx(0.05, abs=0.008)
            assert s[2].q_rad == pytest.approx(-0.05, abs=0.008)
            assert r.load.joint_state(1)[0] == pytest.approx(s[1].q_rad, abs=0.005)
            assert s[1].missed == 0 and r.bus.stats()[1]["missed_total"] == 0
            await r.bus.stop()
            assert not any(r.sim.motor(m).motor_mode for m in (1, 2))
    run(go())


def test_watchdog_goes_limp_and_recovers() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.5, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 300)
            assert not r.sim.motor(1).limp
            trips = r.sim.motor(1).watchdog_trips  # it also tripped while start() waited
            assert r.bus.limp_after_ns == 25_000_000     # the profile's [watchdog]
            r.vclock.advance(20_000_000)  # 20 ms: still within the 25 ms watchdog
            assert not r.sim.motor(1).limp and r.sim.motor(1).tau_nm != 0.0
            r.vclock.advance(30_000_000)  # 50 ms without commands
            fw = r.sim.motor(1)
            assert fw.limp and fw.watchdog_trips == trips + 1 and fw.tau_nm == 0.0
            assert fw.command == MotorCommand()
            await r.tick({1: MotorCommand(0.5, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 5)
            assert not r.sim.motor(1).limp
            await r.bus.stop()
    run(go())


def test_torque_clamped_to_profile_limit() -> None:
    async def go() -> None:
        prof = load_profile("ht8108-j6-mit")
        bound = prof.torque_limit_nm                # the host's bound set to the firmware's
        specs = [MotorSpec(1, prof, torque_bound_nm=bound), MotorSpec(2, prof,
                                                                      torque_bound_nm=bound)]
        with rig(specs=specs) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(), 2: MotorCommand()}, 3)   # fresh states first
            s = await r.tick({1: MotorCommand(50.0, kp=500.0), 2: MotorCommand(t_ff_nm=-17.0)})
            # the host's bound (here the firmware's limit) leaves what truncation may add and,
            # at kp 500, what the reply's position resolution hides (one field step, one count)
            res = prof.reply.field("p_rad").step + prof.mechanics.encoder_step_rad
            assert bound - 500.0 * res - 2.0 < r.sim.motor(1).tau_nm <= bound
            s = await r.tick({1: MotorCommand(50.0, kp=500.0), 2: MotorCommand(t_ff_nm=-17.0)})
            assert s[2].tau_nm == pytest.approx(-17.0, abs=0.01)
            # a frame past every bound, sent around the host: the firmware clamps it
            codec = r.bus.trackers[1].codec
            frame = codec.encode_command(1, MotorCommand(50.0, kp=500.0))
            r.bus.can_bus.send(can.Message(arbitration_id=frame.arbitration_id,
                                           data=frame.data, is_extended_id=False))
            await r.vclock.sleep_until(r.clock.now_ns() + 2_000_000)
            assert r.sim.motor(1).tau_nm == pytest.approx(18.0)
            await r.bus.stop()
    run(go())


def test_dropped_replies_counted_deterministically() -> None:
    def once() -> tuple[list[float], dict[int, dict[str, int]], int]:
        async def go() -> tuple[list[float], dict[int, dict[str, int]], int]:
            with rig(faults=FaultConfig(drop_reply_p=0.2), seed=7, max_missed=50) as r:
                await r.bus.start()
                qs = []
                for _ in range(300):
                    s = await r.tick({1: MotorCommand(1.0, **HOLD),
                                      2: MotorCommand(-1.0, **HOLD)})
                    qs.append(s[1].q_rad)
                stats = r.bus.stats()
                dropped = r.sim.faults.counts["replies_dropped"]
                await r.bus.stop()
                return qs, stats, dropped
        return run(go())
    qs, stats, dropped = once()
    # every dropped reply to a command is a missed reply (start/stop frames: none dropped
    # here because the bus retries enter, and stop does not count misses)
    missed = stats[1]["missed_total"] + stats[2]["missed_total"]
    assert 60 < missed <= dropped
    assert stats[1]["replies"] + stats[1]["missed_total"] >= 300
    assert once() == (qs, stats, dropped)  # same seed, same run


def test_dead_motor_becomes_fault_and_stop_still_exits() -> None:
    async def go() -> None:
        with rig(max_missed=5) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 10)
            r.sim.set_faults(FaultConfig(dead_motors=frozenset({2})))
            for _ in range(4):
                s = await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            assert s[2].missed == 4 and s[1].missed == 0
            with pytest.raises(MotorFault, match="motor 2 missed 5 consecutive"):
                await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            await r.bus.stop()
            assert not r.sim.motor(1).motor_mode
    run(go())


def test_dead_at_start_is_fault() -> None:
    async def go() -> None:
        with rig(faults=FaultConfig(dead_motors=frozenset({1}))) as r:
            with pytest.raises(MotorFault, match=r"\[1\] did not answer 'enter'"):
                await r.bus.start()
            await r.bus.stop()
            assert not r.sim.motor(2).motor_mode
    run(go())


def test_error_code_is_fault() -> None:
    async def go() -> None:
        with rig("ht8108-j6-mit-t8") as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 5)
            r.sim.set_faults(FaultConfig(error_codes={1: 2}))
            with pytest.raises(MotorFault, match=r"error code 2 \(over-current\)"):
                await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            r.vclock.advance(2_000_000)
            assert r.sim.motor(1).tau_nm == 0.0  # a faulted firmware switches off
            await r.bus.stop()
            assert not r.sim.motor(1).motor_mode
    run(go())


def test_corrupted_and_delayed_replies() -> None:
    async def go() -> None:
        faults = FaultConfig(corrupt_reply_p=0.3, delay_reply_p=0.2, delay_reply_s=0.0008)
        with rig(faults=faults, seed=3, max_missed=100, start_attempts=10) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.3, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 300)
            st = r.bus.stats()
            assert st[1]["malformed"] + st[2]["malformed"] > 0
            assert st[1]["late"] + st[2]["late"] > 0
            assert st[1]["implausible"] + st[2]["implausible"] > 0
            await r.bus.stop()
    run(go())


def test_zero_on_start_and_silence() -> None:
    async def go() -> None:
        prof = load_profile("ht8108-j6-mit")
        specs = [MotorSpec(1, prof, zero_on_start=True), MotorSpec(2, prof)]
        with rig(specs=specs, q0_rad={1: 2.0, 2: 2.0}) as r:
            t0 = r.clock.now_ns()
            s = await r.bus.start()
            assert r.clock.now_ns() - t0 >= 1_500_000_000  # zero delay honoured
            assert s[1].q_rad == pytest.approx(0.0, abs=0.005)
            assert s[2].q_rad == pytest.approx(2.0, abs=0.005)
            assert r.sim.motor(1).replies_sent == 1  # silent after zero: only enter answered
            await r.bus.stop()
    run(go())


def test_direction_and_offset() -> None:
    async def go() -> None:
        prof = load_profile("ht8108-j6-mit")
        specs = [MotorSpec(1, prof, direction=-1, zero_offset_rad=0.2), MotorSpec(2, prof)]
        with rig(specs=specs) as r:
            await r.bus.start()
            s = await r.tick({1: MotorCommand(0.5, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 800)
            assert s[1].q_rad == pytest.approx(0.5, abs=0.01)
            assert r.load.joint_state(1)[0] == pytest.approx(-0.5 + 0.2, abs=0.01)
            await r.bus.stop()
    run(go())


def test_nc_host_law_holds_position() -> None:
    async def go() -> None:
        with rig("ht8108-j6-nc") as r:
            s = await r.bus.start()
            assert s[1].temperature_c == 25.0
            s = await r.tick({1: MotorCommand(0.5, **HOLD), 2: MotorCommand(t_ff_nm=0.0)}, 800)
            assert s[1].q_rad == pytest.approx(0.5, abs=0.01)
            assert r.sim.motor(1).command.kp == 0.0  # the firmware only ever saw torque
            await r.bus.stop()
            assert not r.sim.motor(1).motor_mode
    run(go())


def test_nc_zero_on_start_is_host_side() -> None:
    async def go() -> None:
        prof = load_profile("ht8108-j6-nc")
        with rig(prof, specs=[MotorSpec(1, prof, zero_on_start=True)], q0_rad={1: 1.0}) as r:
            s = await r.bus.start()
            assert s[1].q_rad == 0.0
            s = await r.tick({1: MotorCommand(0.25, **HOLD)}, 800)
            assert r.load.joint_state(1)[0] == pytest.approx(1.25, abs=0.01)
            await r.bus.stop()
    run(go())


def test_multi_turn_unwrap() -> None:
    async def go() -> None:
        with rig("ht8108-j6-mit-t8", specs=None) as r:  # position wraps at +-12.5 rad
            await r.bus.start()
            s = await r.tick({1: MotorCommand(v_rad_s=20.0, kd=1.0), 2: MotorCommand()}, 1500)
            q_true = r.load.joint_state(1)[0]
            assert q_true > 20.0
            # the reply is from the start of the last tick: 1 ms at ~20 rad/s behind the truth
            assert s[1].q_rad == pytest.approx(q_true - 0.001 * s[1].dq_rad_s, abs=0.005)
            await r.bus.stop()
    run(go())


def test_send_failure_is_a_bus_fault() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            r.bus.can_bus.shutdown()
            with pytest.raises(MotorFault, match="CAN (send|receive) failed on Virtual bus") \
                    as err:
                await r.bus.exchange({1: MotorCommand()})
            assert err.value.motor == 0 and err.value.reason in ("bus_send", "bus_receive")
            assert not err.value.healthy
            with pytest.raises(BusError):
                await r.bus.stop()
    run(go())


def test_wall_clock_mode() -> None:
    async def go() -> None:
        with rig(lockstep=False, max_missed=1000) as r:
            assert r.bus.receive == "notify"
            await r.bus.start()
            s = await r.tick({1: MotorCommand(0.4, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 600)
            assert r.bus.stats()[1]["replies"] > 100
            assert s[1].q_rad == pytest.approx(0.4, abs=0.02)
            await r.bus.stop()
            assert not r.sim.motor(1).motor_mode
    run(go())


def test_unknown_motor_is_refused() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            with pytest.raises(MotorFault, match="no motor 9"):
                await r.bus.exchange({9: MotorCommand()})
            with pytest.raises(MotorFault, match="not encodable"):
                await r.bus.exchange({1: MotorCommand(p_rad=math.nan)})
            await r.bus.stop()
    run(go())


def test_mixed_profiles_on_one_bus() -> None:
    async def go() -> None:
        mit, nc = load_profile("ht8108-j6-mit"), load_profile("ht8108-j6-nc")
        with rig(mit, specs=[MotorSpec(1, mit), MotorSpec(2, nc)]) as r:
            s = await r.bus.start()
            assert s[1].temperature_c is None and s[2].temperature_c == 25.0
            s = await r.tick({1: MotorCommand(0.3, **HOLD), 2: MotorCommand(-0.3, **HOLD)}, 800)
            assert s[1].q_rad == pytest.approx(0.3, abs=0.01)
            assert s[2].q_rad == pytest.approx(-0.3, abs=0.01)
            await r.bus.stop()
    run(go())


def test_async_context_manager_stops_after_fault() -> None:
    async def go() -> None:
        with rig(max_missed=2) as r:
            with pytest.raises(MotorFault):
                async with r.bus:
                    r.sim.set_faults(FaultConfig(dead_motors=frozenset({1})))
                    await r.tick({1: MotorCommand(), 2: MotorCommand()}, 5)
            r.sim.set_faults(None)
            assert not r.sim.motor(2).motor_mode  # exit reached the live motor
    run(go())


def test_frame_hook_sees_raw_frames() -> None:
    seen: list[tuple[str, int, str]] = []

    async def go() -> None:
        with rig(frame_hook=lambda d, t, f: seen.append((d, t, f.cansend()))) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            await r.bus.stop()
    run(go())
    assert seen[0][0] == "tx" and seen[0][2] == "001#FFFFFFFFFFFFFFFC"
    # the first command after start() acts on the enter reply's state, 100 ms old: the bound
    # softens its gains (kp 100 -> about 0.1); decided on a fresh reply it is the full hold
    assert ("tx", 100_000_000, "001#7FFF7FF0010037FF") in seen
    rx = [s for s in seen if s[0] == "rx"]
    assert len(rx) == 6 and all(s[2].startswith("000#0") for s in rx)


def test_open_reports_interface_errors() -> None:
    from conftest import kernel_has_af_can

    from tiltd.motor.bus import MotorBus
    from tiltd.motor.clock import WallClock

    spec = [MotorSpec(1, load_profile("ht8108-j6-mit"))]
    with pytest.raises(BusError, match="cannot open CAN bus no-such:can0"):
        MotorBus.open("no-such", "can0", 1_000_000, spec, WallClock())
    if not kernel_has_af_can():  # the real socketcan code path, chosen by config
        with pytest.raises(BusError, match="socketcan:vcan-missing"):
            MotorBus.open("socketcan", "vcan-missing", 1_000_000, spec, WallClock())
    bus = MotorBus.open("virtual", "tiltd-open-test", 1_000_000, spec, WallClock())
    assert bus.receive == "notify"
    run(bus.close())


def test_bad_motor_specs_are_config_errors() -> None:
    from tiltd.errors import ConfigError
    from tiltd.motor.bus import MotorBus
    from tiltd.motor.clock import WallClock

    prof = load_profile("ht8108-j6-mit")
    with pytest.raises(ConfigError, match="direction"):
        MotorSpec(1, prof, direction=2)
    for specs, what in (([], "at least one"), ([MotorSpec(1, prof)] * 2, "given twice"),
                        ([MotorSpec(0, prof)], "also a reply id")):
        with pytest.raises(ConfigError, match=what):
            MotorBus(None, specs, WallClock())  # type: ignore[arg-type]


def test_frame_bits_worst_case_stuffing() -> None:
    from tiltd.motor.bus import can_frame_bits, tick_bits

    # 8 data bytes: 34 + 64 = 98 stuffable bits, 97 // 4 = 24 stuff bits, + 13 = 135
    assert can_frame_bits(8) == 135
    # 6 data bytes: 82 stuffable, 81 // 4 = 20, + 13 = 115
    assert can_frame_bits(6) == 115
    assert can_frame_bits(8, extended=True) == 54 + 64 + 117 // 4 + 13
    mit, nc = load_profile("ht8108-j6-mit"), load_profile("ht8108-j6-nc")
    assert tick_bits([MotorSpec(1, mit), MotorSpec(2, mit)]) == 500
    assert tick_bits([MotorSpec(1, nc), MotorSpec(2, nc)]) == 540


def test_pipeline_takes_replies_one_exchange_later() -> None:
    async def go() -> None:
        with rig(pipeline=True) as r:
            await r.bus.start()
            t_start = r.bus.states[1].t_ns
            s = await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            assert s[1].t_ns == t_start               # sent, not waited for: start()'s state
            assert r.bus._awaiting == {1, 2}
            for _ in range(600):    # a step the hold reaches within the rated torque
                s = await r.tick({1: MotorCommand(0.05, **HOLD), 2: MotorCommand(-0.05, **HOLD)})
            assert s[1].q_rad == pytest.approx(0.05, abs=0.008)
            assert s[2].q_rad == pytest.approx(-0.05, abs=0.008)
            # the state is the reply to the previous exchange's command: one tick old
            assert r.clock.now_ns() - s[1].t_ns >= 1_000_000
            stats = r.bus.stats()
            assert stats[1]["missed_total"] == 0 and stats[1]["late"] == 0
            await r.bus.stop()
            # stop() took the last replies first: the exit replies are not mistaken for them
            assert not any(r.sim.motor(m).motor_mode for m in (1, 2))
            assert r.bus.stats()[1]["late"] == 0
    run(go())


def test_pipeline_counts_a_reply_not_back_by_the_next_exchange_as_missed() -> None:
    async def go() -> None:
        with rig(pipeline=True, max_missed=3) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 5)
            r.sim.set_faults(FaultConfig(dead_motors=frozenset({2})))
            s = await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)}, 3)
            assert s[2].missed == 2 and s[1].missed == 0   # the first unanswered one is due
            with pytest.raises(MotorFault, match="motor 2 missed 3 consecutive"):
                await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.0, **HOLD)})
            await r.bus.stop()
            assert not r.sim.motor(1).motor_mode
    run(go())
