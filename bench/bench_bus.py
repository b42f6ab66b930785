"""Benchmark: one batched exchange (2 motors) on the python-can virtual bus, and CAN bus load.

Prints, for two emulated motors:
- wall-clock mode (firmware in its own thread, replies via python-can Notifier): time of one
  ``MotorBus.exchange`` (send both commands, await both replies), median / p99 / max;
- lockstep mode (VirtualClock, poll receive): host CPU time of one exchange including the
  emulated firmware's work and one 1 ms physics step;
- the same on the lockstep link ``tiltd demo --lockstep`` runs on (``tiltd_sim.deploy
  .LockstepLink``): the core's own thread CPU of the exchange alone, the firmware's and the
  load's CPU in the clock's hook subtracted (what ``tick_cpu_parts_us.exchange`` measures);
- a baseline measured in the same run: a bare python-can virtual round trip (send one frame,
  a thread answers it, receive), no asyncio, no codec;
- bits per frame (CAN 2.0A, worst-case bit stuffing) and the bus load of that traffic at the
  control rate on a 1 Mbit/s bus.

Usage: python bench/bench_bus.py [--n 10000] [--profile ht8108-j6-mit] [--rate-hz 1000]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import threading
import time

import can

from tiltd.motor.bus import MotorBus, can_frame_bits, tick_bits
from tiltd.motor.clock import VirtualClock, WallClock
from tiltd.motor.codec import MotorCommand
from tiltd.motor.profiles import FirmwareProfile, load_profile
from tiltd.motor.state import MotorSpec
from tiltd.runtime.budget import CpuExcluder
from tiltd_sim.deploy import LockstepLink
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad


def pct(values: list[float], p: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(p / 100 * len(s)))]


def summary(name: str, us: list[float]) -> str:
    return (f"{name:44s} median {statistics.median(us):8.1f} us  p99 {pct(us, 99):8.1f} us  "
            f"max {max(us):8.1f} us  (n={len(us)})")


def _setup(prof: FirmwareProfile, channel: str) -> tuple[can.BusABC, can.BusABC, EmulatedMotors]:
    sim_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    load = InertiaLoad({1: prof.mechanics, 2: prof.mechanics}, 0.01)
    return sim_bus, host_bus, EmulatedMotors(sim_bus, {1: prof, 2: prof}, load, seed=0)


CMDS = {1: MotorCommand(0.2, 0.0, 100.0, 2.4, 0.0), 2: MotorCommand(t_ff_nm=0.5)}


async def wall(prof: FirmwareProfile, n: int, rate_hz: float) -> tuple[list[float], dict]:
    sim_bus, host_bus, sim = _setup(prof, "bench-wall")
    clock = WallClock()
    sim.start()
    bus = MotorBus(host_bus, [MotorSpec(1, prof), MotorSpec(2, prof)], clock,
                   reply_timeout_ns=2_000_000, max_missed=10**9)
    await bus.start()
    period = int(1e9 / rate_hz) if rate_hz > 0 else 0
    t_next = clock.now_ns()
    us = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        await bus.exchange(CMDS)
        us.append((time.perf_counter_ns() - t0) / 1e3)
        if period:
            t_next += period
            await clock.sleep_until(t_next)
    stats = bus.stats()
    await bus.stop()
    await bus.close()
    sim.stop()
    host_bus.shutdown()
    sim_bus.shutdown()
    return us, stats


async def lockstep(prof: FirmwareProfile, n: int, link: bool = False
                   ) -> tuple[list[float], list[float]]:
    """Per exchange: wall time with the firmware and a 1 ms step, and the core's thread CPU
    (the exchange alone, the simulator's CPU in the clock's hook subtracted). ``link``: on a
    LockstepLink instead of two python-can virtual buses."""
    if link:
        ends = LockstepLink("bench-link")
        sim_bus, host_bus = ends.sim, ends.daemon
        load = InertiaLoad({1: prof.mechanics, 2: prof.mechanics}, 0.01)
        sim = EmulatedMotors(sim_bus, {1: prof, 2: prof}, load, seed=0)
    else:
        sim_bus, host_bus, sim = _setup(prof, "bench-lockstep")
    clock = VirtualClock()
    budget = CpuExcluder()
    clock.add_advance_hook(budget.wrap(sim.advance_to))
    bus = MotorBus(host_bus, [MotorSpec(1, prof), MotorSpec(2, prof)], clock)
    await bus.start()
    cpu = time.thread_time_ns
    us, core_us = [], []
    for _ in range(n):
        t_next = clock.now_ns() + 1_000_000
        t0 = time.perf_counter_ns()
        c0, e0 = cpu(), budget.excluded_ns
        await bus.exchange(CMDS)
        c1, e1 = cpu(), budget.excluded_ns
        await clock.sleep_until(t_next)
        us.append((time.perf_counter_ns() - t0) / 1e3)
        core_us.append((c1 - c0 - (e1 - e0)) / 1e3)
    await bus.stop()
    host_bus.shutdown()
    sim_bus.shutdown()
    return us, core_us


def baseline(n: int) -> list[float]:
    """Bare python-can virtual round trip: send, a thread echoes, receive."""
    a = can.Bus(interface="virtual", channel="bench-base")
    b = can.Bus(interface="virtual", channel="bench-base")
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            m = b.recv(timeout=0.05)
            if m is not None:
                b.send(can.Message(arbitration_id=0, data=m.data[:6], is_extended_id=False))

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    msg = can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False)
    us = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        a.send(msg)
        a.recv(timeout=1.0)
        us.append((time.perf_counter_ns() - t0) / 1e3)
    stop.set()
    th.join()
    a.shutdown()
    b.shutdown()
    return us


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="exchanges per mode")
    ap.add_argument("--profile", default="ht8108-j6-mit")
    ap.add_argument("--rate-hz", type=float, default=1000.0,
                    help="pace wall-clock exchanges at this rate (0: back to back)")
    args = ap.parse_args()
    prof = load_profile(args.profile)

    base = baseline(args.n)
    w, stats = asyncio.run(wall(prof, args.n, args.rate_hz))
    ls, _ = asyncio.run(lockstep(prof, args.n))
    _, link_core = asyncio.run(lockstep(prof, args.n, link=True))
    print(f"profile {prof.name}, 2 motors, python-can virtual bus, {args.n} exchanges/mode")
    print(summary("baseline: bare virtual round trip (1 frame)", base))
    print(summary(f"wall clock: exchange (paced {args.rate_hz:g} Hz)", w))
    print(summary("lockstep: exchange + 1 ms sim step (CPU)", ls))
    print(summary("lockstep link: exchange, core CPU (no sim)", link_core))
    print(f"ratio wall exchange / baseline round trip (median): "
          f"{statistics.median(w) / statistics.median(base):.2f}")
    missed = sum(s["missed_total"] for s in stats.values())
    late = sum(s["late"] for s in stats.values())
    print(f"wall clock: replies missed at the 2 ms deadline {missed}, late {late}")

    ext = prof.ids.extended
    cmd_bits = can_frame_bits(prof.command_layout.length, ext)
    rep_bits = can_frame_bits(prof.reply.length, ext)
    per_tick = tick_bits([MotorSpec(1, prof), MotorSpec(2, prof)])
    rate = 1000.0
    print(f"CAN frame bits (worst-case stuffing, incl. IFS): command {prof.command_layout.length} "
          f"B = {cmd_bits} bit, reply {prof.reply.length} B = {rep_bits} bit")
    print(f"per tick (2 commands + 2 replies): {per_tick} bit = {per_tick:.0f} us at 1 Mbit/s; "
          f"bus load at {rate:.0f} Hz: {per_tick * rate / 1e6 * 100:.1f} % of 1 Mbit/s")


if __name__ == "__main__":
    main()
