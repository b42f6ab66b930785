"""A loopback rig for the motor tests: MotorBus and EmulatedMotors on one virtual channel."""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Coroutine, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import can

from tiltd.motor.bus import MotorBus
from tiltd.motor.clock import VirtualClock, WallClock
from tiltd.motor.profiles import FirmwareProfile, load_profile
from tiltd.motor.state import MotorSpec
from tiltd_sim.faults import FaultConfig
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad

T = TypeVar("T")
_channels = itertools.count()
TICK_NS = 1_000_000


def run(coro: Coroutine[Any, Any, T], timeout_s: float = 30.0) -> T:
    """Run a coroutine on a fresh loop under a timeout."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@dataclass
class Rig:
    bus: MotorBus
    sim: EmulatedMotors
    load: InertiaLoad
    clock: VirtualClock | WallClock

    @property
    def vclock(self) -> VirtualClock:
        assert isinstance(self.clock, VirtualClock)
        return self.clock

    async def tick(self, commands: Mapping[int, Any], n: int = 1) -> Any:
        """n control ticks: exchange, then sleep to the next 1 ms boundary."""
        states = None
        for _ in range(n):
            t_next = self.clock.now_ns() + TICK_NS
            states = await asyncio.wait_for(self.bus.exchange(commands), 5.0)
            await asyncio.wait_for(self.clock.sleep_until(t_next), 5.0)
        return states


@contextmanager
def rig(profile: str | FirmwareProfile = "ht8108-j6-mit", *, lockstep: bool = True,
        faults: FaultConfig | None = None, seed: int = 0, specs: list[MotorSpec] | None = None,
        q0_rad: Mapping[int, float] | None = None, **bus_kw: Any) -> Iterator[Rig]:
    prof = load_profile(profile) if isinstance(profile, str) else profile
    specs = specs or [MotorSpec(1, prof), MotorSpec(2, prof)]
    channel = f"tiltd-test-{next(_channels)}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    load = InertiaLoad({s.motor_id: s.profile.mechanics for s in specs}, 0.01, q0_rad)
    sim = EmulatedMotors(sim_bus, {s.motor_id: s.profile for s in specs}, load, faults, seed)
    clock: VirtualClock | WallClock
    if lockstep:
        clock = VirtualClock()
        clock.add_advance_hook(sim.advance_to)
    else:
        clock = WallClock()
        sim.start()
    bus_kw.setdefault("reply_timeout_ns", 700_000 if lockstep else 5_000_000)
    bus = MotorBus(host_bus, specs, clock, **bus_kw)
    try:
        yield Rig(bus, sim, load, clock)
    finally:
        sim.stop()
        if bus._notifier is not None:
            bus._notifier.stop(timeout=1.0)
        host_bus.shutdown()
        sim_bus.shutdown()
