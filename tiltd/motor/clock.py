"""Clocks: the single source of time (integer nanoseconds) for the loop, the bus and the simulator.

``WallClock`` reads ``CLOCK_MONOTONIC`` and sleeps on the event loop. ``VirtualClock`` is the
lockstep clock: ``sleep_until`` jumps time forward at once and calls the advance hooks (the
simulator steps its physics to the new time inside them), so a run on virtual time is
deterministic and goes as fast as the CPU allows. The motor layer's deadlines and the
simulator's physics both read the same clock object.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

AdvanceHook = Callable[[int], None]


@runtime_checkable
class Clock(Protocol):
    """What everything that needs the time reads."""

    def now_ns(self) -> int:
        """The current time, integer nanoseconds (monotonic; origin unspecified)."""
        ...

    async def sleep_until(self, t_ns: int) -> None:
        """Return once ``now_ns() >= t_ns`` (at once if already past)."""
        ...


class WallClock:
    """``CLOCK_MONOTONIC`` time; ``sleep_until`` sleeps on the running event loop.

    asyncio's selector rounds its timeout up to a whole millisecond, so ``sleep_until`` sleeps
    on the loop only until ``spin_ns`` before the target (default 1.5 ms) and then waits out the
    tail yielding to the loop on each pass (other tasks and callbacks keep running): deadlines
    inside a tick (a missing reply) end within a few us instead of up to 1 ms late, at the cost
    of CPU during the tail only. The control loop's own waking is ``tiltd.runtime.wake``.
    """

    __slots__ = ("_spin_ns",)

    def __init__(self, spin_ns: int = 1_500_000) -> None:
        if spin_ns < 0:
            raise ValueError("spin_ns must be >= 0")
        self._spin_ns = spin_ns

    def now_ns(self) -> int:
        return time.monotonic_ns()

    async def sleep_until(self, t_ns: int) -> None:
        remaining_ns = t_ns - time.monotonic_ns()
        coarse_ns = remaining_ns - self._spin_ns
        if coarse_ns > 0:
            await asyncio.sleep(coarse_ns * 1e-9)
        while time.monotonic_ns() < t_ns:
            # Yield so other tasks (CAN readers) still run while we wait out the tail.
            await asyncio.sleep(0)


class VirtualClock:
    """Lockstep virtual time: sleeping advances time at once and steps the simulator.

    ``sleep_until(t)`` with ``t`` in the future sets the time to ``t``, calls every advance
    hook with ``t`` (in registration order), then yields once to the event loop so that tasks
    woken by the hooks (replies arriving on a virtual bus) run before the sleeper resumes.
    Time never goes backwards; sleeping to a past time only yields.
    """

    __slots__ = ("_hooks", "_t_ns")

    def __init__(self, start_ns: int = 0) -> None:
        if start_ns < 0:
            raise ValueError("start_ns must be >= 0")
        self._t_ns = start_ns
        self._hooks: list[AdvanceHook] = []

    def now_ns(self) -> int:
        return self._t_ns

    def add_advance_hook(self, hook: AdvanceHook) -> None:
        """Call ``hook(t_ns)`` every time virtual time advances to ``t_ns``."""
        self._hooks.append(hook)

    def remove_advance_hook(self, hook: AdvanceHook) -> None:
        """Stop calling ``hook``; a hook not registered is ignored."""
        try:
            self._hooks.remove(hook)
        except ValueError:
            pass

    def advance_to(self, t_ns: int) -> None:
        """Jump to ``t_ns`` (if later than now) and run the hooks, without yielding."""
        if t_ns <= self._t_ns:
            return
        self._t_ns = t_ns
        for hook in tuple(self._hooks):
            hook(t_ns)

    def advance(self, dt_ns: int) -> None:
        """Advance by ``dt_ns`` nanoseconds (>= 0)."""
        if dt_ns < 0:
            raise ValueError("dt_ns must be >= 0")
        self.advance_to(self._t_ns + dt_ns)

    async def sleep_until(self, t_ns: int) -> None:
        self.advance_to(t_ns)
        await asyncio.sleep(0)
