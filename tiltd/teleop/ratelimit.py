"""Per-sender rate limits for teleop commands: one token bucket per sender id.

A sender may send ``burst`` commands at once and ``rate_hz`` commands a second on average.
The table of senders is bounded (least recently seen forgotten first), so a flood of invented
sender ids costs memory once, not forever. Times are integer nanoseconds from the caller.
"""

from __future__ import annotations

from collections import OrderedDict


class RateLimiter:
    """Token buckets keyed by sender id."""

    def __init__(self, rate_hz: float, burst: float | None = None,
                 max_senders: int = 1024) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        self.rate_hz = float(rate_hz)
        self.burst = float(burst) if burst is not None else max(1.0, self.rate_hz / 4.0)
        self.max_senders = max_senders
        self._buckets: OrderedDict[str, tuple[float, int]] = OrderedDict()  # tokens, t_ns

    def allow(self, sender: str, t_ns: int) -> bool:
        """Take one token from ``sender``'s bucket at time ``t_ns``; False if it is empty."""
        tokens, last_ns = self._buckets.pop(sender, (self.burst, t_ns))
        tokens = min(self.burst, tokens + max(0, t_ns - last_ns) * 1e-9 * self.rate_hz)
        allowed = tokens >= 1.0
        if allowed:
            tokens -= 1.0
        self._buckets[sender] = (tokens, t_ns)
        while len(self._buckets) > self.max_senders:
            self._buckets.popitem(last=False)
        return allowed

    def __len__(self) -> int:
        return len(self._buckets)
