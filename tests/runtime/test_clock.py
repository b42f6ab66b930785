"""The clocks: virtual time advances in lockstep with hooks; wall time sleeps for real."""

from __future__ import annotations

import asyncio
import time

import pytest

from tiltd.motor.clock import Clock, VirtualClock, WallClock


def test_virtual_clock_advances_and_calls_hooks_in_order() -> None:
    clock = VirtualClock(start_ns=100)
    seen: list[tuple[str, int]] = []
    clock.add_advance_hook(lambda t: seen.append(("a", t)))
    clock.add_advance_hook(lambda t: seen.append(("b", t)))

    async def main() -> None:
        await clock.sleep_until(1_000)
        await clock.sleep_until(500)      # past: time does not go back, hooks not called
        await clock.sleep_until(2_000)

    asyncio.run(asyncio.wait_for(main(), 5))
    assert clock.now_ns() == 2_000
    assert seen == [("a", 1_000), ("b", 1_000), ("a", 2_000), ("b", 2_000)]


def test_virtual_clock_hook_sees_new_time_and_can_be_removed() -> None:
    clock = VirtualClock()
    seen: list[int] = []

    def hook(t_ns: int) -> None:
        seen.append(clock.now_ns())
        assert t_ns == clock.now_ns()

    clock.add_advance_hook(hook)
    clock.advance(10)
    clock.remove_advance_hook(hook)
    clock.remove_advance_hook(hook)  # second removal is harmless
    clock.advance(10)
    assert seen == [10]
    assert clock.now_ns() == 20
    with pytest.raises(ValueError):
        clock.advance(-1)


def test_virtual_sleep_lets_other_tasks_run() -> None:
    clock = VirtualClock()
    order: list[str] = []

    async def other() -> None:
        order.append("other")

    async def main() -> None:
        task = asyncio.get_running_loop().create_task(other())
        await clock.sleep_until(1)
        order.append("sleeper")
        await task

    asyncio.run(asyncio.wait_for(main(), 5))
    assert order == ["other", "sleeper"]


@pytest.mark.parametrize("spin_ns", [0, 200_000])
def test_wall_clock_sleeps_at_least_until_target(spin_ns: int) -> None:
    clock = WallClock(spin_ns=spin_ns)
    assert isinstance(clock, Clock)
    assert isinstance(VirtualClock(), Clock)

    async def main() -> int:
        target = clock.now_ns() + 3_000_000
        await clock.sleep_until(target)
        return clock.now_ns() - target

    late_ns = asyncio.run(asyncio.wait_for(main(), 5))
    assert late_ns >= 0
    t0 = time.monotonic_ns()
    assert abs(clock.now_ns() - t0) < 1_000_000_000
