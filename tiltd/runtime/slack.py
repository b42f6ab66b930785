"""Slack windows: helper threads run Python only while the control loop has nothing to do.

In CPython one thread runs Python at a time. A helper thread of the daemon (the recorder's
writer, which converts and encodes every tick's messages) that holds the GIL when the loop's
timer fires delays the wake by up to the GIL switch interval (5 ms by default, ``realtime.
switch_interval_us`` when set), and one that asks for the GIL during the loop's busy-wait tail
takes it from the spinning loop: with the recorder on, that is the difference between a loop
p99 of about 100 us and several hundred (docs/results/recording.md).

A :class:`SlackGate` schedules such a thread around the ticks instead: at the end of each tick
the loop opens the gate until ``guard`` before the next deadline; the helper calls
:meth:`SlackGate.wait_open` before each unit of work (one message) and so does its Python in
the tick's slack. The guard covers the waker's busy-wait tail plus one unit of the helper's
work. While the loop does not run (start-up, after its stop) the gate stays open; when the loop
leaves no slack for ``timeout_s`` the helper does one unit anyway, so it is slowed, never
starved into dropping everything.
"""

from __future__ import annotations

import threading
import time

_ALWAYS = 1 << 62


class SlackGate:
    """The loop's slack, as a gate for helper threads (wall clock only)."""

    __slots__ = ("_event", "_until_ns", "forced", "guard_ns", "waits", "windows")

    def __init__(self, guard_ns: int) -> None:
        if guard_ns < 0:
            raise ValueError(f"guard_ns must be >= 0, got {guard_ns}")
        self.guard_ns = guard_ns
        self._until_ns = _ALWAYS          # open until the loop arms it
        self._event = threading.Event()
        self._event.set()
        self.windows = 0                  # windows the loop opened
        self.waits = 0                    # times a helper found the gate shut and waited
        self.forced = 0                   # waits that timed out: the helper went on anyway

    # -- the loop's side ------------------------------------------------------------------
    def open_until(self, deadline_ns: int) -> None:
        """The tick is done; the next one is due at ``deadline_ns`` (``CLOCK_MONOTONIC``, the
        wall clock's time): open until ``guard_ns`` before it (a window already over, or
        shorter than nothing, stays shut)."""
        self._until_ns = deadline_ns - self.guard_ns
        self.windows += 1
        # Set (a lock and a notify) only when a helper cleared the event to wait; one that
        # clears it after this check re-reads _until_ns before it waits, and finds it open.
        if not self._event.is_set():
            self._event.set()

    def shut(self) -> None:
        """Shut now (the loop starts ticking)."""
        self._until_ns = 0

    def release(self) -> None:
        """Open for good (the loop has stopped)."""
        self._until_ns = _ALWAYS
        self._event.set()

    # -- a helper's side ------------------------------------------------------------------
    def is_open(self) -> bool:
        return time.monotonic_ns() < self._until_ns

    def wait_open(self, timeout_s: float) -> bool:
        """Block until the gate is open or ``timeout_s`` passed; True if it is open."""
        if time.monotonic_ns() < self._until_ns:
            return True
        self._event.clear()
        if time.monotonic_ns() < self._until_ns:   # opened between the check and the clear
            return True
        self.waits += 1
        self._event.wait(timeout_s)
        if time.monotonic_ns() < self._until_ns:
            return True
        self.forced += 1
        return False
