"""CAN frames between two processes over shared-memory rings, as a python-can bus.

The simulator process and the daemon exchange frames through a :class:`ShmCanLink`: two
:class:`tiltd.runtime.shm.SpscRing` (one per direction, fixed 24-byte slots: the sender's
``CLOCK_MONOTONIC`` time in ns, the arbitration id, flags, DLC and 8 data bytes) and two
``eventfd`` descriptors, one per direction, that the sender bumps after each frame. The
receiver waits on its eventfd (``select``, or the event loop's ``add_reader`` through
:meth:`ShmCanBus.fileno`), and takes frames from the ring without a lock; nothing is pickled,
no byte is formatted as text, and nothing waits for the other side except the receiver for
its next frame. The frame's send time travels with it (``Message.timestamp``, monotonic
seconds), so the receiver knows when it left however late it woke.

Each side is a :class:`ShmCanBus` (a ``can.BusABC``, constructed explicitly). ``recv(0)``
takes a frame or, when the ring is empty, clears the eventfd first and looks once more, so a
descriptor the event loop watches is readable exactly while frames wait. A full ring refuses
the frame (``can.CanOperationError``, as a full transmit buffer). ``shutdown`` of the daemon's
side sends a last "bye" frame: the other side's ``recv`` then raises :class:`LinkClosed`,
as it does when the optional ``hangup_fd`` (the simulator's line to its parent) becomes
readable, after the frames already in the ring have been taken.

The parent creates the link (the rings and eventfds) and owns it; the child attaches with
:meth:`ShmCanLink.attach` from :meth:`ShmCanLink.child_args` and the eventfds passed to it.
"""

from __future__ import annotations

import contextlib
import os
import select
import struct
import time
from collections.abc import Mapping
from typing import Any

import can

from tiltd.runtime.shm import SpscRing

FRAME = struct.Struct("<qIBB8s6x")    # t_ns, arbitration id, flags, dlc, data (24 bytes)
FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_BYE = 0x80
RING_SLOTS = 1024                     # per direction: 256 ticks of four frames


class LinkClosed(can.CanOperationError):
    """The other side closed the link (its "bye" frame), or the hang-up descriptor fired."""


class ShmCanBus(can.BusABC):
    """One side of a :class:`ShmCanLink`: sends on ``tx``, receives from ``rx``."""

    def __init__(self, tx: SpscRing, rx: SpscRing, tx_event: int, rx_event: int, *,
                 channel: str = "tiltd-sim", hangup_fd: int | None = None,
                 time_ns: Any = time.monotonic_ns, **kwargs: Any) -> None:
        self._tx = tx
        self._rx = rx
        self._tx_event = tx_event
        self._rx_event = rx_event
        self._hangup_fd = hangup_fd
        self._wait_fds = [rx_event] if hangup_fd is None else [rx_event, hangup_fd]
        self._time_ns = time_ns
        self._gone: str | None = None
        self._dropped = 0
        self.frames_in = 0
        self.frames_out = 0
        self.channel_info = f"shared-memory CAN link {channel}"
        super().__init__(channel=channel, **kwargs)
        self.channel = channel

    # ---- sending -------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = ((FLAG_EXTENDED if msg.is_extended_id else 0)
                 | (FLAG_REMOTE if msg.is_remote_frame else 0)
                 | (FLAG_ERROR if msg.is_error_frame else 0))
        self._push(flags, msg.arbitration_id, msg.dlc, bytes(msg.data[:8]))

    def _push(self, flags: int, ident: int, dlc: int, data: bytes) -> None:
        if not self._tx.push_struct(FRAME, self._time_ns(), ident, flags, dlc, data):
            raise can.CanOperationError(f"{self.channel_info}: transmit ring full "
                                        "(the other side does not read)")
        self.frames_out += 1
        with contextlib.suppress(BlockingIOError):   # the counter is saturated: still awake
            os.eventfd_write(self._tx_event, 1)

    # ---- receiving -----------------------------------------------------------------------
    def _pop(self) -> can.Message | None:
        got = self._rx.pop_struct(FRAME)
        if got is None:
            return None
        t_ns, ident, flags, dlc, data = got
        if flags & FLAG_BYE:  # type: ignore[operator]
            self._gone = "the other side closed the link"
            raise LinkClosed(f"{self.channel_info}: {self._gone}")
        self.frames_in += 1
        return can.Message(timestamp=t_ns * 1e-9, arbitration_id=ident,  # type: ignore[operator]
                           is_extended_id=bool(flags & FLAG_EXTENDED),  # type: ignore[operator]
                           is_remote_frame=bool(flags & FLAG_REMOTE),  # type: ignore[operator]
                           is_error_frame=bool(flags & FLAG_ERROR),  # type: ignore[operator]
                           dlc=dlc, data=data[:dlc], is_rx=True,  # type: ignore[index]
                           channel=self.channel)

    def _clear_event(self) -> None:
        with contextlib.suppress(BlockingIOError):
            os.eventfd_read(self._rx_event)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._gone is not None:
            raise LinkClosed(f"{self.channel_info}: {self._gone}")
        msg = self._pop()
        if msg is not None:
            return msg, False
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            self._clear_event()          # then look again: a frame pushed meanwhile is seen
            msg = self._pop()
            if msg is not None:
                return msg, False
            left = 3600.0 if end is None else end - time.monotonic()
            if left <= 0:
                return None, False
            ready, _, _ = select.select(self._wait_fds, [], [], left)
            if self._hangup_fd is not None and self._hangup_fd in ready:
                msg = self._pop()        # frames first: the last ones often come with it
                if msg is not None:
                    return msg, False
                self._gone = "hang-up (the parent closed or died)"
                raise LinkClosed(f"{self.channel_info}: {self._gone}")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``; ``recv(0)`` without filters straight from the ring (the
        daemon's exchange drains with it: no clock read, log call or filter pass per frame)."""
        if timeout == 0 and not self._filters:
            return self._recv_internal(0)[0]
        return super().recv(timeout)

    def fileno(self) -> int:
        """The receive eventfd: readable while frames wait (for ``loop.add_reader``)."""
        return self._rx_event

    @property
    def dropped(self) -> int:
        """Frames this side could not send (its transmit ring was full); kept after
        :meth:`shutdown`."""
        return self._dropped if self._is_shutdown else self._tx.drops

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._dropped = self._tx.drops
        super().shutdown()

    def say_bye(self) -> None:
        """Tell the other side the link is closed (it sees :class:`LinkClosed`)."""
        with contextlib.suppress(can.CanOperationError):
            self._push(FLAG_BYE, 0, 0, bytes(8))


class ShmCanLink:
    """The rings and eventfds of one link, created by the parent (the daemon's process)."""

    def __init__(self, n_slots: int = RING_SLOTS) -> None:
        self.down = SpscRing.create(n_slots, FRAME.size)     # daemon -> simulator
        try:
            self.up = SpscRing.create(n_slots, FRAME.size)   # simulator -> daemon
        except BaseException:
            self.down.close()
            raise
        self.down_fd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self.up_fd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._bus: ShmCanBus | None = None

    @property
    def fds(self) -> tuple[int, int]:
        """The eventfds the child needs (pass them with ``pass_fds``)."""
        return self.down_fd, self.up_fd

    def child_args(self) -> dict[str, Any]:
        """What :meth:`attach` needs in the child (names and descriptor numbers)."""
        return {"down": self.down.name, "up": self.up.name, "down_fd": self.down_fd,
                "up_fd": self.up_fd}

    def daemon_bus(self, channel: str = "tiltd-sim") -> ShmCanBus:
        """The daemon's side: sends down, receives up. Its ``shutdown`` says bye."""
        bus = _DaemonSide(self.down, self.up, self.down_fd, self.up_fd, channel=channel)
        self._bus = bus
        return bus

    @staticmethod
    def attach(args: Mapping[str, Any], channel: str = "tiltd-sim",
               hangup_fd: int | None = None) -> ShmCanBus:
        """The simulator's side in the child: receives down, sends up."""
        down = SpscRing.attach(args["down"])
        up = SpscRing.attach(args["up"])
        return _ChildSide(up, down, int(args["up_fd"]), int(args["down_fd"]), channel=channel,
                          hangup_fd=hangup_fd)

    def close(self) -> None:
        """Unlink the rings and close the eventfds (after the child has ended)."""
        for ring in (self.down, self.up):
            ring.close()
        for fd in (self.down_fd, self.up_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


class _DaemonSide(ShmCanBus):
    def shutdown(self) -> None:
        if not self._is_shutdown:
            self.say_bye()
        super().shutdown()


class _ChildSide(ShmCanBus):
    def shutdown(self) -> None:
        if not self._is_shutdown:
            super().shutdown()
            self._tx.close()
            self._rx.close()
