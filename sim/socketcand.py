"""The server side of the socketcand protocol as a python-can bus, on loopback TCP.

`socketcand <https://github.com/linux-can/socketcand>`_ serves a CAN bus over TCP in ASCII;
python-can's ``socketcand`` interface (``can.interfaces.socketcand.SocketCanDaemonBus``) is its
client. :class:`SocketcandServerBus` is the other end: the emulated firmware sends and receives
frames on it, and a daemon connects to it exactly as it would to a socketcand CAN gateway. The
raw-mode subset python-can's client speaks (every message is ``< ... >``):

- server ``< hi >``; client ``< open CHANNEL >``, server ``< ok >``; client ``< rawmode >``,
  server ``< ok >``;
- client to server: ``< send ID DLC B0 B1 ... >`` (ID 3 hex digits: standard, 8: extended;
  DLC and bytes in hex);
- server to client: ``< frame ID SECS.USECS HEXDATA >``.

One client at a time; it listens on a loopback address only (port 0 picks a free port:
:attr:`port`). ``TCP_NODELAY`` on the connection: a tick's frames are tiny and must not wait
for Nagle. A closed connection ends the bus: ``recv`` raises :class:`PeerGone`. An optional
``hangup_fd`` (the read end of a pipe whose writer is the parent process) is watched with the
socket: readable (the parent closed it or died) also raises :class:`PeerGone`, at no extra
cost per frame.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import time
from collections import deque
from typing import Any

import can

from tiltd.config import is_loopback

log = logging.getLogger(__name__)


class PeerGone(can.CanOperationError):
    """The client disconnected, or the watched hang-up descriptor fired."""


def format_frame(msg: can.Message, timestamp: float | None = None) -> bytes:
    """``< frame ID SECS.USECS HEXDATA >`` for one message (the server's direction)."""
    if msg.is_extended_id:
        ident = f"{msg.arbitration_id & 0x1FFFFFFF:08X}"
    else:
        ident = f"{msg.arbitration_id & 0x7FF:03X}"
    t = time.time() if timestamp is None else timestamp
    return f"< frame {ident} {t:.6f} {bytes(msg.data[:msg.dlc]).hex().upper()} >".encode("ascii")


def parse_send(body: str) -> can.Message:
    """The message of a ``send ID DLC B0 ...`` command (``body`` without ``< `` and `` >``),
    stamped with its arrival on the monotonic clock (the protocol carries no send time; the
    paced simulator's wire model starts from it).

    Raises:
        ValueError: not a well-formed send command.
    """
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send" or len(parts[1]) not in (3, 8):
        raise ValueError(f"not a send command: {body!r}")
    dlc = int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:])
    if not 0 <= dlc <= 8 or len(data) != dlc:
        raise ValueError(f"DLC {dlc} with {len(data)} data bytes: {body!r}")
    return can.Message(timestamp=time.monotonic(), arbitration_id=int(parts[1], 16),
                       is_extended_id=len(parts[1]) == 8, dlc=dlc, data=data, is_rx=True)


class SocketcandServerBus(can.BusABC):
    """A socketcand server for one client, as a python-can bus (loopback only)."""

    def __init__(self, channel: str = "can0", host: str = "127.0.0.1", port: int = 0,
                 hangup_fd: int | None = None, **kwargs: Any) -> None:
        if not is_loopback(host):
            raise ValueError(f"socketcand server: {host!r} is not a loopback address "
                             "(the simulator only listens on loopback)")
        self._listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                       socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(1)
        self.port: int = self._listener.getsockname()[1]
        self.host = host
        self._hangup_fd = hangup_fd
        self._conn: socket.socket | None = None
        self._rx = b""
        self._messages: deque[can.Message] = deque()
        self._tx: list[bytes] = []      # replies held while received frames wait (send)
        self.frames_in = 0
        self.frames_out = 0
        self.malformed = 0
        self.channel_info = f"socketcand server {channel}@{host}:{self.port}"
        super().__init__(channel=channel, **kwargs)
        self.channel = channel

    # ---- connection ----------------------------------------------------------------------
    def accept(self, timeout_s: float) -> None:
        """Wait for the client and do the handshake (``hi``, ``open``, ``rawmode``).

        Raises:
            TimeoutError: no client, or no complete handshake, within ``timeout_s``.
            PeerGone: the hang-up descriptor fired, or the client left mid-handshake.
            can.CanOperationError: the client spoke something else than the handshake.
        """
        end = time.monotonic() + timeout_s
        while self._conn is None:
            if not self._wait_readable(self._listener, end - time.monotonic()):
                raise TimeoutError(f"{self.channel_info}: no client within {timeout_s:g} s")
            conn, peer = self._listener.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conn = conn
            log.info("%s: client %s", self.channel_info, peer)
        self._conn.sendall(b"< hi >")
        want = self._next_command(end)
        if want.split()[:1] != ["open"] or len(want.split()) != 2:
            raise can.CanOperationError(f"{self.channel_info}: expected '< open CH >', "
                                        f"got '< {want} >'")
        if want.split()[1] != self.channel:
            log.warning("%s: client opens %r (served anyway)", self.channel_info,
                        want.split()[1])
        self._conn.sendall(b"< ok >")
        want = self._next_command(end)
        if want != "rawmode":
            raise can.CanOperationError(f"{self.channel_info}: expected '< rawmode >', "
                                        f"got '< {want} >'")
        self._conn.sendall(b"< ok >")

    def _wait_readable(self, sock: socket.socket, timeout_s: float) -> bool:
        """Block until ``sock`` is readable (True) or the timeout (False); PeerGone on hang-up."""
        fds: list[Any] = [sock]
        if self._hangup_fd is not None:
            fds.append(self._hangup_fd)
        ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        if sock in ready:
            # frames first: the daemon's last frames (exit motor mode) are often in the
            # socket when its parent hangs up right after sending them
            return True
        if self._hangup_fd is not None and self._hangup_fd in ready:
            raise PeerGone(f"{self.channel_info}: hang-up (the parent closed or died)")
        return False

    def _read_some(self) -> None:
        assert self._conn is not None
        try:
            chunk = self._conn.recv(65536)
        except OSError as exc:
            raise PeerGone(f"{self.channel_info}: connection lost: {exc}") from exc
        if not chunk:
            raise PeerGone(f"{self.channel_info}: the client disconnected")
        self._rx += chunk

    def _take_commands(self) -> list[str]:
        """Complete ``< ... >`` commands in the receive buffer (bodies, stripped)."""
        out: list[str] = []
        while True:
            start = self._rx.find(b"<")
            if start < 0:
                self._rx = b""
                return out
            end = self._rx.find(b">", start)
            if end < 0:
                self._rx = self._rx[start:]
                return out
            out.append(self._rx[start + 1:end].decode("ascii", "replace").strip())
            self._rx = self._rx[end + 1:]

    def _next_command(self, end: float) -> str:
        while True:
            cmds = self._take_commands()
            if cmds:
                if len(cmds) > 1:  # the client waits for each ok: nothing else should follow
                    raise can.CanOperationError(f"{self.channel_info}: unexpected {cmds[1:]!r} "
                                                "during the handshake")
                return cmds[0]
            assert self._conn is not None
            if not self._wait_readable(self._conn, end - time.monotonic()):
                raise TimeoutError(f"{self.channel_info}: handshake timed out")
            self._read_some()

    # ---- python-can bus ------------------------------------------------------------------
    def _queue(self, commands: list[str]) -> None:
        for body in commands:
            try:
                self._messages.append(parse_send(body))
                self.frames_in += 1
            except ValueError as exc:
                self.malformed += 1
                log.warning("%s: ignored %s", self.channel_info, exc)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._messages:
            return self._messages.popleft(), False
        if self._conn is None:
            raise can.CanOperationError(f"{self.channel_info}: no client (call accept first)")
        self._flush()                   # held replies go out before this reader waits
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = 3600.0 if end is None else end - time.monotonic()
            if not self._wait_readable(self._conn, left):
                return None, False
            self._read_some()
            self._queue(self._take_commands())
            if self._messages:
                return self._messages.popleft(), False
            if end is not None and time.monotonic() >= end:
                return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame; while frames already received wait to be read (a tick's other
        commands), hold it and send the burst's replies in one write when the last is read:
        one TCP segment, one wake-up of the daemon instead of one per reply."""
        if self._conn is None:
            raise can.CanOperationError(f"{self.channel_info}: no client")
        self._tx.append(format_frame(msg))
        self.frames_out += 1
        if not self._messages:
            self._flush()

    def _flush(self) -> None:
        if not self._tx or self._conn is None:
            return
        data = b"".join(self._tx)
        self._tx.clear()
        try:
            self._conn.sendall(data)
        except OSError as exc:
            raise PeerGone(f"{self.channel_info}: send failed: {exc}") from exc

    def fileno(self) -> int:
        if self._conn is None:
            raise can.CanOperationError(f"{self.channel_info}: no client")
        return self._conn.fileno()

    def shutdown(self) -> None:
        with contextlib.suppress(PeerGone):
            self._flush()
        super().shutdown()
        for s in (self._conn, self._listener):
            if s is not None:
                s.close()
        self._conn = None
