"""Control arbitration: which teleop client holds control of the robot.

One client holds control at a time; anyone may watch. ``take`` succeeds when nobody holds
control, when the caller already holds it, or when the holder's lease has expired
(``expiry_s`` without a command from the holder). Only the holder's motion commands pass;
the emergency stop is accepted from everyone (the server does not ask the arbiter for it).
Pure logic on integer-nanosecond times given by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Holder:
    client: str
    since_ns: int
    last_ns: int     # last take or motion command from the holder


class Arbiter:
    """Who holds control, with timed expiry."""

    def __init__(self, expiry_s: float) -> None:
        self.expiry_ns = int(expiry_s * 1e9)
        self._holder: Holder | None = None

    def holder(self, t_ns: int) -> Holder | None:
        """The current holder at ``t_ns`` (None once the lease has expired)."""
        h = self._holder
        if h is not None and t_ns - h.last_ns > self.expiry_ns:
            self._holder = None
            return None
        return h

    def take(self, client: str, t_ns: int) -> tuple[bool, str]:
        """Try to take control. Returns (granted, reason)."""
        h = self.holder(t_ns)
        if h is not None and h.client != client:
            return False, f"control is held by {h.client}"
        since = h.since_ns if h is not None else t_ns
        self._holder = Holder(client, since, t_ns)
        return True, "already held" if h is not None else "control granted"

    def release(self, client: str, t_ns: int) -> tuple[bool, str]:
        """Give control back. Only the holder may release."""
        h = self.holder(t_ns)
        if h is None or h.client != client:
            return False, "not the holder"
        self._holder = None
        return True, "control released"

    def revoke(self) -> str | None:
        """Drop the holder at once (deadman). Returns who held control."""
        h, self._holder = self._holder, None
        return h.client if h is not None else None

    def check(self, client: str, t_ns: int) -> bool:
        """True if ``client`` holds control; refreshes the lease."""
        h = self.holder(t_ns)
        if h is None or h.client != client:
            return False
        self._holder = Holder(client, h.since_ns, t_ns)
        return True
