"""Timing statistics of the control loop, kept at every tick at O(1) cost.

Durations go into :class:`Histogram`: 1 us bins up to 2 ms, then eight log-spaced bins per
octave up to about 70 s, so percentiles are exact to 1 us where it matters and the memory is
fixed however long the daemon runs. :class:`LoopStats` holds one histogram per measured
quantity plus the counters, and renders the ``--stats-json`` object.
"""

from __future__ import annotations

import bisect
import itertools
import math
import resource
import time
from dataclasses import dataclass, field
from typing import Any

_LINEAR_US = 2000
_PER_OCTAVE = 8
_OCTAVES = 16


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class Histogram:
    """Counts of durations (ns in, us out); exact max; percentiles to a bin's upper edge."""

    __slots__ = ("counts", "max_ns", "n", "sum_ns")

    def __init__(self) -> None:
        self.counts = [0] * (_LINEAR_US + _PER_OCTAVE * _OCTAVES + 1)
        self.n = 0
        self.max_ns = 0
        self.sum_ns = 0

    @staticmethod
    def bin_of(us: int) -> int:
        if us < _LINEAR_US:
            return max(0, us)
        k = _LINEAR_US + int(math.log2(us / _LINEAR_US) * _PER_OCTAVE)
        return min(k, _LINEAR_US + _PER_OCTAVE * _OCTAVES)

    @staticmethod
    def upper_us(index: int) -> float:
        """The upper edge of bin ``index`` in us (the value a percentile reports)."""
        if index < _LINEAR_US:
            return float(index + 1)
        return _LINEAR_US * 2.0 ** ((index - _LINEAR_US + 1) / _PER_OCTAVE)

    def add(self, ns: int) -> None:
        if ns < 0:
            ns = 0
        us = ns // 1000
        self.counts[us if us < _LINEAR_US else self.bin_of(us)] += 1
        self.n += 1
        self.sum_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    def percentile_us(self, q: float) -> float:
        """The ``q``-th percentile (0..100) in us; 0.0 when empty; never above the max."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(self.n * q / 100.0))
        # accumulate/bisect run in C: ~30 us for the 2129 bins, cheap enough for STATUS=.
        index = bisect.bisect_left(list(itertools.accumulate(self.counts)), rank)
        return min(self.upper_us(index), self.max_ns / 1000.0)

    def count_over_us(self, us: float) -> int:
        """How many samples are above ``us`` (exact for thresholds on 1 us bins below 2 ms)."""
        first = self.bin_of(int(us)) + 1 if us < _LINEAR_US else self.bin_of(int(us))
        return sum(self.counts[first:])

    def summary(self) -> dict[str, float]:
        return {
            "p50": self.percentile_us(50),
            "p99": self.percentile_us(99),
            "p999": self.percentile_us(99.9),
            "max": self.max_ns / 1000.0,
            "mean": (self.sum_ns / self.n / 1000.0) if self.n else 0.0,
        }

    def nonzero_bins(self) -> list[tuple[float, int]]:
        """(upper edge us, count) of every non-empty bin: the lateness histogram for JSON."""
        return [(self.upper_us(i), c) for i, c in enumerate(self.counts) if c]


@dataclass
class LoopStats:
    """Everything the loop counts. Times are from the loop's clock; CPU from getrusage."""

    rate_hz: int
    ticks: int = 0
    overruns: int = 0                 # ticks whose work ended after the next deadline
    max_consecutive_overruns: int = 0 # most missed periods in a row (overruns plus skipped slots)
    skipped_ticks: int = 0            # grid slots dropped after a long stall (never caught up)
    stale_exchanges: int = 0          # gaps after which zero commands were sent (stale_commands)
    exchange_errors: int = 0
    gc_collections: int = 0
    lateness: Histogram = field(default_factory=Histogram)   # wake time - deadline
    compute: Histogram = field(default_factory=Histogram)    # controller step + sinks
    exchange: Histogram = field(default_factory=Histogram)   # batched motor exchange
    tick: Histogram = field(default_factory=Histogram)       # wake to end of the tick's work
    # thread CPU time of the core's own work per tick, by controller phase (tiltd.runtime.budget)
    tick_cpu: dict[str, Histogram] = field(default_factory=dict)
    # the same, split: the exchange, inputs + controller step, the rest (stop logic, sinks)
    tick_cpu_parts: dict[str, Histogram] = field(default_factory=lambda: {
        "exchange": Histogram(), "step": Histogram(), "sinks": Histogram()})
    _wall0_ns: int = 0
    _cpu0_s: float = 0.0
    _wall1_ns: int = 0
    _cpu1_s: float = 0.0

    def add_tick_cpu(self, phase: str, ns: int) -> None:
        """One tick's CPU time of the core's own work, under the phase the tick ran in."""
        h = self.tick_cpu.get(phase)
        if h is None:
            h = self.tick_cpu[phase] = Histogram()
        h.add(ns)

    def add_tick_cpu_parts(self, exchange_ns: int, step_ns: int, sinks_ns: int) -> None:
        parts = self.tick_cpu_parts
        parts["exchange"].add(exchange_ns)
        parts["step"].add(step_ns)
        parts["sinks"].add(sinks_ns)

    def tick_cpu_summary(self) -> dict[str, dict[str, float]]:
        """``{phase: {"p50", "p99", "max", "n"}}`` in us (the ``tick_cpu_us`` object)."""
        return {ph: {"p50": h.percentile_us(50), "p99": h.percentile_us(99),
                     "max": h.max_ns / 1000.0, "n": h.n}
                for ph, h in self.tick_cpu.items()}

    def start(self) -> None:
        """Mark the start of the measured run (wall time and process CPU)."""
        self._wall0_ns = time.monotonic_ns()
        self._cpu0_s = _cpu_s()
        self._wall1_ns = 0

    def finish(self) -> None:
        """Mark the end of the measured run."""
        self._wall1_ns = time.monotonic_ns()
        self._cpu1_s = _cpu_s()

    def cpu_percent(self) -> float:
        """Process CPU time over wall time of the run, in percent of one core."""
        wall1 = self._wall1_ns or time.monotonic_ns()
        cpu1 = self._cpu1_s if self._wall1_ns else _cpu_s()
        wall_s = (wall1 - self._wall0_ns) * 1e-9
        return 100.0 * (cpu1 - self._cpu0_s) / wall_s if wall_s > 0 else 0.0

    def wall_s(self) -> float:
        wall1 = self._wall1_ns or time.monotonic_ns()
        return (wall1 - self._wall0_ns) * 1e-9

    def to_dict(self, histogram: bool = True) -> dict[str, Any]:
        """The ``--stats-json`` object."""
        out: dict[str, Any] = {
            "ticks": self.ticks,
            "rate_hz": self.rate_hz,
            "wall_s": round(self.wall_s(), 6),
            "lateness_us": self.lateness.summary(),
            "late_over_1ms": self.lateness.count_over_us(1000),
            "overruns": self.overruns,
            "max_consecutive_overruns": self.max_consecutive_overruns,
            "skipped_ticks": self.skipped_ticks,
            "stale_exchanges": self.stale_exchanges,
            "exchange_errors": self.exchange_errors,
            "compute_us": self.compute.summary(),
            "exchange_us": self.exchange.summary(),
            "tick_us": self.tick.summary(),
            "tick_cpu_us": self.tick_cpu_summary(),
            "tick_cpu_parts_us": {k: {"p50": h.percentile_us(50), "p99": h.percentile_us(99),
                                      "max": h.max_ns / 1000.0}
                                  for k, h in self.tick_cpu_parts.items()},
            "cpu_percent": round(self.cpu_percent(), 2),
            "gc_collections": self.gc_collections,
        }
        if histogram:
            out["lateness_histogram_us"] = [[edge, n] for edge, n in self.lateness.nonzero_bins()]
        return out

    def text(self) -> str:
        """A short human summary (the CLI prints it at exit)."""
        lat, comp, ex = self.lateness.summary(), self.compute.summary(), self.exchange.summary()
        return (
            f"ticks {self.ticks} at {self.rate_hz} Hz over {self.wall_s():.1f} s; "
            f"lateness us p50 {lat['p50']:.0f} p99 {lat['p99']:.0f} p99.9 {lat['p999']:.0f} "
            f"max {lat['max']:.0f}; >1 ms {self.lateness.count_over_us(1000)}; "
            f"overruns {self.overruns} (skipped {self.skipped_ticks}); "
            f"exchange us p50 {ex['p50']:.0f} p99 {ex['p99']:.0f}; "
            f"compute us p50 {comp['p50']:.0f} p99 {comp['p99']:.0f}; "
            f"cpu {self.cpu_percent():.0f}%"
        )
