"""Precise waking for the control loop: sleep on the event loop until an absolute deadline.

Plain ``asyncio.sleep`` wakes late on Linux: the selector rounds its epoll timeout *up* to a
whole millisecond, so a 1 kHz loop wakes up to 1 ms late. The techniques here (chosen by
``control.wake``, the busy-wait tail by ``control.spin_us``):

``sleep``    ``asyncio.sleep`` to the deadline: the naive baseline, no tail.
``spin``     ``asyncio.sleep`` for the whole milliseconds before ``deadline - spin_us`` (so the
             epoll rounding cannot overshoot), then busy-wait: precise, but at 1 kHz nearly the
             whole period is spun.
``timerfd``  a kernel ``timerfd`` armed at ``deadline - spin_us`` (absolute, CLOCK_MONOTONIC,
             ns resolution) and watched by the loop with ``add_reader``; epoll wakes when it
             fires, then a short busy-wait to the deadline. Precise and cheap. Linux only.
``thread``   a helper thread sleeps with ``clock_nanosleep`` (``time.sleep``) to
             ``deadline - spin_us`` and wakes the loop with ``call_soon_threadsafe``; then the
             busy-wait. Portable, but pays a GIL hand-off.
``busy``     busy-wait the whole way: the precision bound, one full core.

The busy-wait does not yield to the loop (a yield could hand the CPU to a long callback).
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import threading
import time
from typing import Protocol

from tiltd.errors import TiltdError

_MS_NS = 1_000_000


class Waker(Protocol):
    async def wait_until(self, t_ns: int) -> None:
        """Return at or just after ``t_ns`` on ``CLOCK_MONOTONIC`` (never before)."""
        ...

    def close(self) -> None: ...


def _spin_until(t_ns: int) -> None:
    now = time.monotonic_ns
    while now() < t_ns:
        pass


class SleepWaker:
    """Naive: ``asyncio.sleep`` to the deadline (epoll rounds up to the next millisecond)."""

    def __init__(self, spin_ns: int = 0) -> None:
        self.spin_ns = spin_ns

    async def wait_until(self, t_ns: int) -> None:
        remaining_ns = t_ns - time.monotonic_ns()
        if remaining_ns > 0:
            await asyncio.sleep(remaining_ns * 1e-9)

    def close(self) -> None:
        pass


class SpinWaker:
    """Sleep the whole milliseconds that cannot overshoot, busy-wait the rest."""

    def __init__(self, spin_ns: int) -> None:
        self.spin_ns = spin_ns

    async def wait_until(self, t_ns: int) -> None:
        coarse_ns = t_ns - self.spin_ns - time.monotonic_ns()
        whole_ms = coarse_ns // _MS_NS - 1   # -1: asyncio's clock-resolution slack
        if whole_ms > 0:
            await asyncio.sleep(whole_ms * 1e-3)
        _spin_until(t_ns)

    def close(self) -> None:
        pass


class BusyWaker:
    """Busy-wait the whole way (one full core)."""

    def __init__(self, spin_ns: int = 0) -> None:
        self.spin_ns = spin_ns

    async def wait_until(self, t_ns: int) -> None:
        _spin_until(t_ns)
        await asyncio.sleep(0)   # still let the loop run its ready callbacks once per tick

    def close(self) -> None:
        pass


# timerfd through libc: Python 3.11 has no os.timerfd_create (3.13 has).
_CLOCK_MONOTONIC = 1
_TFD_CLOEXEC = 0o2000000
_TFD_NONBLOCK = 0o4000
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> ctypes.CDLL:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


class TimerfdWaker:
    """A one-shot absolute ``timerfd`` watched by the loop, then the busy-wait tail."""

    def __init__(self, spin_ns: int) -> None:
        self.spin_ns = spin_ns
        try:
            libc = _libc()
            self._settime = libc.timerfd_settime
        except (OSError, AttributeError) as exc:
            raise TiltdError(f"timerfd is not available here: {exc}") from exc
        self._settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec),
                                  ctypes.c_void_p]
        fd = libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_CLOEXEC | _TFD_NONBLOCK)
        if fd < 0:
            err = ctypes.get_errno()
            raise TiltdError(f"timerfd_create failed: {os.strerror(err)}")
        self._fd = fd
        self._spec = _Itimerspec()
        self._spec_ref = ctypes.byref(self._spec)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._future: asyncio.Future[None] | None = None

    def _on_readable(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return
        fut = self._future
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def wait_until(self, t_ns: int) -> None:
        fire_ns = t_ns - self.spin_ns
        if fire_ns > time.monotonic_ns():
            loop = asyncio.get_running_loop()
            if self._loop is not loop:
                if self._loop is not None:
                    self._loop.remove_reader(self._fd)
                loop.add_reader(self._fd, self._on_readable)
                self._loop = loop
            self._spec.it_value.tv_sec = fire_ns // 1_000_000_000
            self._spec.it_value.tv_nsec = fire_ns % 1_000_000_000
            self._future = loop.create_future()
            if self._settime(self._fd, _TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
                raise TiltdError(f"timerfd_settime failed: {os.strerror(ctypes.get_errno())}")
            try:
                await self._future
            finally:
                self._future = None
        _spin_until(t_ns)

    def close(self) -> None:
        if self._fd < 0:
            return
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._fd)
        self._loop = None
        os.close(self._fd)
        self._fd = -1


class ThreadWaker:
    """A helper thread sleeps with ``clock_nanosleep`` and wakes the loop; then the tail."""

    def __init__(self, spin_ns: int) -> None:
        self.spin_ns = spin_ns
        self._cv = threading.Condition()
        self._request: tuple[int, asyncio.AbstractEventLoop, asyncio.Future[None]] | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="tiltd-waker", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._request is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                assert self._request is not None
                fire_ns, loop, fut = self._request
                self._request = None
            delay_ns = fire_ns - time.monotonic_ns()
            if delay_ns > 0:
                time.sleep(delay_ns * 1e-9)   # clock_nanosleep(CLOCK_MONOTONIC) on Linux
            try:
                loop.call_soon_threadsafe(_resolve, fut)
            except RuntimeError:              # loop closed meanwhile
                pass

    async def wait_until(self, t_ns: int) -> None:
        fire_ns = t_ns - self.spin_ns
        if fire_ns > time.monotonic_ns():
            loop = asyncio.get_running_loop()
            fut: asyncio.Future[None] = loop.create_future()
            with self._cv:
                self._request = (fire_ns, loop, fut)
                self._cv.notify()
            await fut
        _spin_until(t_ns)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=1.0)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


def make_waker(mode: str, spin_us: int) -> Waker:
    """The waker for ``control.wake`` = ``mode`` with a ``spin_us`` busy-wait tail."""
    spin_ns = spin_us * 1000
    if mode == "sleep":
        return SleepWaker(spin_ns)
    if mode == "spin":
        return SpinWaker(spin_ns)
    if mode == "timerfd":
        return TimerfdWaker(spin_ns)
    if mode == "thread":
        return ThreadWaker(spin_ns)
    if mode == "busy":
        return BusyWaker(spin_ns)
    raise TiltdError(f"unknown wake mode {mode!r}")


