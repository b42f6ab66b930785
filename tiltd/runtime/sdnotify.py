"""sd_notify by hand: datagrams to ``$NOTIFY_SOCKET`` (READY, WATCHDOG, STATUS, STOPPING).

Without ``NOTIFY_SOCKET`` (not started by systemd) every call is a no-op. An abstract socket
name starts with ``@``. Sending never blocks: the socket is non-blocking and a full queue
drops the message (counted), as systemd itself tolerates.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """One ``AF_UNIX`` datagram socket to the service manager."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.address: str | None = env.get("NOTIFY_SOCKET") or None
        self.watchdog_usec = int(env.get("WATCHDOG_USEC", "0") or 0)
        watchdog_pid = env.get("WATCHDOG_PID")
        if watchdog_pid and watchdog_pid.isdigit() and int(watchdog_pid) != os.getpid():
            self.watchdog_usec = 0            # the watchdog is meant for another process
        self.dropped = 0
        self.sent = 0
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
            if self.address.startswith("@"):
                self._target: str | bytes = b"\0" + self.address[1:].encode()
            else:
                self._target = self.address

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send ``fields`` (``"KEY=value"``) as one message; False if not sent."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self._target)
        except (BlockingIOError, ConnectionRefusedError, FileNotFoundError, OSError) as exc:
            self.dropped += 1
            if self.dropped == 1:
                log.warning("sd_notify to %s failed: %s", self.address, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        fields = ["READY=1", f"MAINPID={os.getpid()}"]
        if status:
            fields.append(f"STATUS={status}")
        return self.notify(*fields)

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str = "") -> bool:
        fields = ["STOPPING=1"]
        if status:
            fields.append(f"STATUS={status}")
        return self.notify(*fields)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
