"""The deadman: the control holder's heartbeats, and what happens when they stop.

State machine on integer-nanosecond times from the caller:
``IDLE`` (nobody holds control) -> ``ARMED`` (holder heartbeating) -> ``PROTECTIVE`` after
``timeout_s`` without a heartbeat, or at once when the holder's liveliness token vanishes
(the daemon holds in place) -> ``STOPPED`` after ``stop_s`` without a heartbeat (the daemon
makes a controlled stop; control is revoked). A heartbeat in ``PROTECTIVE`` re-arms it; the
protective stop itself stays in force until the daemon gets a new command.
Liveliness alone is not enough: a frozen process keeps its token for the whole transport
lease, so the heartbeat timeout is what catches SIGSTOP.
"""

from __future__ import annotations

import enum


class DeadmanState(enum.Enum):
    IDLE = "idle"
    ARMED = "armed"
    PROTECTIVE = "protective"
    STOPPED = "stopped"


class Deadman:
    """Heartbeat timeout with two levels. ``poll`` returns the new state when it changes."""

    def __init__(self, timeout_s: float, stop_s: float) -> None:
        if not 0 < timeout_s <= stop_s:
            raise ValueError("need 0 < timeout_s <= stop_s")
        self.timeout_ns = int(timeout_s * 1e9)
        self.stop_ns = int(stop_s * 1e9)
        self.state = DeadmanState.IDLE
        self.client: str | None = None
        self.last_beat_ns = 0
        self.trips = 0

    def arm(self, client: str, t_ns: int) -> None:
        """Start watching ``client`` (it just took control)."""
        self.client, self.last_beat_ns, self.state = client, t_ns, DeadmanState.ARMED

    def disarm(self) -> None:
        self.client, self.state = None, DeadmanState.IDLE

    def beat(self, client: str, t_ns: int) -> DeadmanState | None:
        """A heartbeat from ``client``; returns ARMED if this re-armed a protective stop."""
        if client != self.client or self.state in (DeadmanState.IDLE, DeadmanState.STOPPED):
            return None
        self.last_beat_ns = max(self.last_beat_ns, t_ns)
        if self.state is DeadmanState.PROTECTIVE:
            self.state = DeadmanState.ARMED
            return self.state
        return None

    def vanished(self, client: str) -> DeadmanState | None:
        """The holder's liveliness token went away: protective stop now."""
        if client == self.client and self.state is DeadmanState.ARMED:
            return self._trip()
        return None

    def poll(self, t_ns: int) -> DeadmanState | None:
        """Advance on time; returns PROTECTIVE or STOPPED when entering them."""
        silent_ns = t_ns - self.last_beat_ns
        if self.state is DeadmanState.ARMED and silent_ns > self.timeout_ns:
            return self._trip()
        if self.state is DeadmanState.PROTECTIVE and silent_ns > self.stop_ns:
            self.state = DeadmanState.STOPPED
            return self.state
        return None

    def _trip(self) -> DeadmanState:
        self.state = DeadmanState.PROTECTIVE
        self.trips += 1
        return self.state
