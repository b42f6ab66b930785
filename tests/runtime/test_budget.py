"""The tick's CPU budget: per-phase thread CPU of the core's work, the simulator's left out."""

from __future__ import annotations

import asyncio
import time

import pytest

from tests.runtime.fakes import FakeMotors
from tiltd.motor.clock import VirtualClock
from tiltd.runtime.budget import CpuExcluder
from tiltd.runtime.controller import HoldController
from tiltd.runtime.scheduler import ControlLoop, TickRecord

SIM_CPU_NS = 5_000_000      # what the fake simulator "burns" per advance
SINK_CPU_NS = 7_000         # what the fake sink "burns" per tick


class FakeCpu:
    """A thread CPU clock that moves only when told to."""

    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


def run_loop(monkeypatch: pytest.MonkeyPatch, *, exclude: bool) -> ControlLoop:
    cpu = FakeCpu()
    monkeypatch.setattr(time, "thread_time_ns", cpu)
    clock = VirtualClock()
    budget = CpuExcluder()

    def simulator(_t_ns: int) -> None:
        cpu.t += SIM_CPU_NS

    clock.add_advance_hook(budget.wrap(simulator) if exclude else simulator)
    # each exchange takes 100 us of virtual time: the simulator's hook runs inside the tick
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0}, exchange_cost_ns=100_000)

    def sink(_record: TickRecord) -> None:
        cpu.t += SINK_CPU_NS

    loop = ControlLoop(clock=clock, exchange=motors.exchange,
                       controller=HoldController(20.0, 0.5), motor_ids=(1, 2), rate_hz=1000,
                       reply_timeout_ns=700_000, max_consecutive_overruns=10,
                       stop_ramp_s=0.01, sinks=(sink,),
                       cpu_excluded=budget.now_ns if exclude else None)
    asyncio.run(asyncio.wait_for(loop.run(0.05), 20.0))
    return loop


def test_tick_cpu_leaves_out_the_simulators_hooks(monkeypatch: pytest.MonkeyPatch) -> None:
    loop = run_loop(monkeypatch, exclude=True)
    summary = loop.stats.tick_cpu_summary()
    assert summary, "no tick_cpu recorded"
    assert sum(s["n"] for s in summary.values()) == loop.stats.ticks
    for s in summary.values():
        assert s["max"] == pytest.approx(SINK_CPU_NS / 1e3)     # the sink's work only
        assert s["p99"] == pytest.approx(SINK_CPU_NS / 1e3)
    assert "tick_cpu_us" in loop.stats.to_dict()


def test_without_the_excluder_the_simulator_counts(monkeypatch: pytest.MonkeyPatch) -> None:
    loop = run_loop(monkeypatch, exclude=False)
    for s in loop.stats.tick_cpu_summary().values():
        assert s["max"] == pytest.approx((SIM_CPU_NS + SINK_CPU_NS) / 1e3)


def test_excluder_counts_and_returns() -> None:
    budget = CpuExcluder()
    f = budget.wrap(lambda x: x * 2)
    assert f(21) == 42
    assert budget.now_ns() >= 0
    with pytest.raises(ZeroDivisionError):
        budget.wrap(lambda: 1 / 0)()
