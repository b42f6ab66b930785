"""Crash safety (docs/safety.md): after the host dies without an exit frame only the firmware
watchdog protects (the motors go limp, still in motor mode); a new daemon's start takes the
motors from there: enter answered in motor mode, the first states where the motors are now,
and its first command, stiff at where they were before the crash, within the bound (truth)."""

from __future__ import annotations

import asyncio
import itertools

import can

from tiltd.motor.bus import MotorBus
from tiltd.motor.clock import VirtualClock
from tiltd.motor.codec import MotorCommand
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad

PROF = load_profile("ht8108-j6-mit")
BOUND = PROF.mechanics.rated_torque_nm
MS = 1_000_000
_channels = itertools.count()


def test_a_restart_with_the_motors_still_in_motor_mode_is_safe() -> None:
    channel = f"tiltd-crash-{next(_channels)}"
    specs = [MotorSpec(1, PROF), MotorSpec(2, PROF)]
    sim_bus = can.Bus(interface="virtual", channel=channel)
    load = InertiaLoad({s.motor_id: PROF.mechanics for s in specs}, 0.01)
    sim = EmulatedMotors(sim_bus, {s.motor_id: PROF for s in specs}, load)
    clock = VirtualClock()
    clock.add_advance_hook(sim.advance_to)
    peak = [0.0]
    step = sim.step

    def watched() -> None:
        step()
        peak[0] = max(peak[0], *(abs(m.tau_nm) for m in sim.motors.values()))

    sim.step = watched  # type: ignore[method-assign]
    hold = {1: MotorCommand(0.0, 0.0, 100.0, 2.4), 2: MotorCommand(0.0, 0.0, 100.0, 2.4)}

    async def ticks(bus: MotorBus, cmds: dict[int, MotorCommand], n: int) -> None:
        for _ in range(n):
            t_next = clock.now_ns() + MS
            await asyncio.wait_for(bus.exchange(cmds), 5.0)
            await asyncio.wait_for(clock.sleep_until(t_next), 5.0)

    async def body() -> None:
        first_bus = can.Bus(interface="virtual", channel=channel)
        first = MotorBus(first_bus, specs, clock, reply_timeout_ns=700_000)
        await first.start()
        await ticks(first, hold, 200)
        # the daemon is SIGKILLed: no exit frame, nothing more on the bus
        if first._notifier is not None:
            first._notifier.stop(timeout=1.0)
        first_bus.shutdown()
        trips = sim.motor(1).watchdog_trips
        await clock.sleep_until(clock.now_ns() + 20 * MS)
        assert not sim.motor(1).limp                   # within 25 ms: the last command holds
        await clock.sleep_until(clock.now_ns() + 10 * MS)
        for m in (1, 2):                               # 30 ms: limp, still in motor mode
            fw = sim.motor(m)
            assert fw.motor_mode and fw.limp and fw.tau_nm == 0.0
        assert sim.motor(1).watchdog_trips == trips + 1
        # limp is not braked: the palm moved under its load before the next start
        load._q[1], load._q[2] = 0.8, -0.5
        second_bus = can.Bus(interface="virtual", channel=channel)
        second = MotorBus(second_bus, specs, clock, reply_timeout_ns=700_000)
        try:
            peak[0] = 0.0
            states = await second.start()             # enter, answered in motor mode
            step = PROF.reply.field("p_rad").step        # the reply's position resolution
            for m in (1, 2):                           # where they are now, not before
                assert abs(states[m].q_rad - load.joint_state(m)[0]) <= step
            assert states[1].q_rad > 0.7 and states[2].q_rad < -0.4
            # a controller that still believed the old positions: stiff hold at 0 (100 N m
            # asked at 100 rad/N m x 0.8 rad): what the motors apply stays within the bound
            await ticks(second, hold, 300)
            assert all(sim.motor(m).motor_mode and not sim.motor(m).limp for m in (1, 2))
            assert peak[0] <= BOUND + 1e-9
            assert abs(load.joint_state(1)[0]) < 0.8 - 0.1     # on its way back, bounded
            assert second.counters()["bounded"] > 0
        finally:
            await second.stop()
            if second._notifier is not None:
                second._notifier.stop(timeout=1.0)
            second_bus.shutdown()
        assert not any(sim.motor(m).motor_mode for m in (1, 2))

    try:
        asyncio.run(asyncio.wait_for(body(), 60.0))
    finally:
        sim.stop()
        sim_bus.shutdown()
