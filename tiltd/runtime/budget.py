"""The tick's CPU budget: thread CPU time of the core's own work, without the simulator's.

The loop reads ``time.thread_time_ns()`` (the CPU time of the loop's thread) at the start and
the end of each tick's work. Work done on that thread that is not the core's (the emulated
firmware and the plant stepping inside the lockstep clock's advance hook, or inside the
inline responder's send hook) runs through :meth:`CpuExcluder.wrap`, which adds its own thread
CPU time to :attr:`CpuExcluder.excluded_ns`; the loop subtracts what was added during the
tick. What is left: bus encode and decode, checks, the controller step, the hand-off to sinks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class CpuExcluder:
    """Counts the loop thread's CPU time spent in wrapped callables (not the core's work)."""

    __slots__ = ("excluded_ns",)

    def __init__(self) -> None:
        self.excluded_ns = 0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` with its thread CPU time added to :attr:`excluded_ns` on every call."""
        cpu = time.thread_time_ns

        def excluded(*args: Any, **kwargs: Any) -> Any:
            t0 = cpu()
            try:
                return fn(*args, **kwargs)
            finally:
                self.excluded_ns += cpu() - t0

        return excluded

    def now_ns(self) -> int:
        """The cumulative excluded CPU time (what the loop reads at both ends of a tick)."""
        return self.excluded_ns
