"""Control arbitration: which teleop client holds control of the robot.

One client holds control at a time; anyone may watch. ``take`` succeeds when nobody holds
control, when the caller already holds it (proved by its token), or when the holder's lease
has expired (``expiry_s`` without a command from the holder). Only the holder's motion
commands pass; the emergency stop is accepted from everyone (the server does not ask the
arbiter for it). Pure logic on integer-nanosecond times given by the caller.

Identity: a client name is what the client says it is. A successful ``take`` issues a
session token (128 random bits, :func:`secrets.token_hex`) that only the taker sees (the
reply to its own query); the holder's commands must carry it (``check``, ``release`` and a
repeated ``take`` compare it in constant time). A client that copies the holder's name
without the token cannot act as the holder.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Holder:
    client: str
    since_ns: int
    last_ns: int     # last take or motion command from the holder
    token: str = ""  # the session token issued on take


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

    def take(self, client: str, t_ns: int, token: str | None = None) -> tuple[bool, str]:
        """Try to take control. Returns (granted, reason); the token is :meth:`token`."""
        h = self.holder(t_ns)
        if h is not None and not _same(h, client, token):
            return False, f"control is held by {h.client}"
        if h is not None:
            self._holder = Holder(client, h.since_ns, t_ns, h.token)
            return True, "already held"
        self._holder = Holder(client, t_ns, t_ns, secrets.token_hex(16))
        return True, "control granted"

    def token(self, t_ns: int) -> str | None:
        """The current holder's session token (for the reply to its take only)."""
        h = self.holder(t_ns)
        return h.token if h is not None else None

    def release(self, client: str, t_ns: int, token: str | None = None) -> tuple[bool, str]:
        """Give control back. Only the holder (with its token) may release."""
        h = self.holder(t_ns)
        if h is None or not _same(h, client, token):
            return False, "not the holder"
        self._holder = None
        return True, "control released"

    def revoke(self) -> str | None:
        """Drop the holder at once (deadman). Returns who held control."""
        h, self._holder = self._holder, None
        return h.client if h is not None else None

    def is_holder(self, client: str, t_ns: int, token: str | None) -> bool:
        """True if ``client`` holds control and ``token`` is its session token (the lease is
        not refreshed: heartbeats prove the holder lives, only its commands extend it)."""
        h = self.holder(t_ns)
        return h is not None and _same(h, client, token)

    def check(self, client: str, t_ns: int, token: str | None = None) -> bool:
        """True if ``client`` holds control and ``token`` is its session token; refreshes the
        lease."""
        h = self.holder(t_ns)
        if h is None or not _same(h, client, token):
            return False
        self._holder = Holder(client, h.since_ns, t_ns, h.token)
        return True


def _same(h: Holder, client: str, token: str | None) -> bool:
    return (h.client == client and token is not None
            and secrets.compare_digest(h.token.encode(), token.encode()))
