"""Service processes beside the core: started, watched and stopped by the daemon.

:func:`start_service` starts a fresh interpreter (``python -c``, not a fork of the daemon and
its threads, and not ``multiprocessing`` spawn, which would re-import the caller's
``__main__``) that runs ``module.function(fd)``. Its arguments go pickled, once at start-up,
over a socket pair that then stays open as the hang-up line: the child sees EOF when the
daemon dies (even by SIGKILL) and the daemon sees EOF when the child dies. Everything on the
tick goes through shared memory (:mod:`tiltd.runtime.shm`), never through this socket.

A child calls :func:`child_handshake` to get its arguments and :func:`child_ready` (or
:func:`child_failed`) to answer; the parent's :func:`start_service` waits for that answer.
The child is in the daemon's process group, so systemd (one unit) stops both.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing.connection
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from tiltd.errors import TiltdError

log = logging.getLogger(__name__)

STOP_GRACE_S = 2.0


class ServiceError(TiltdError):
    """A service process failed to start or died."""


class ServiceProcess:
    """The parent's handle on one child: its pid, liveness, the hang-up line, stop()."""

    def __init__(self, name: str, proc: subprocess.Popen[bytes],
                 conn: multiprocessing.connection.Connection, info: Any) -> None:
        self.name = name
        self.proc = proc
        self.conn = conn
        self.info = info                 # what the child sent with "ready"
        self.started_mono_ns = time.monotonic_ns()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def stop(self, grace_s: float = STOP_GRACE_S) -> int | None:
        """Close the hang-up line (the child's cue to finish), SIGTERM after ``grace_s``,
        SIGKILL after as long again; returns the exit code."""
        with contextlib.suppress(OSError):
            self.conn.close()
        try:
            return self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            pass
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(grace_s)

    def kill(self) -> None:
        """SIGKILL (tests and benches: a service that dies)."""
        if self.alive():
            self.proc.kill()
            self.proc.wait(5.0)


def start_service(name: str, target: str, args: Sequence[Any], *,
                  start_timeout_s: float = 30.0, env: dict[str, str] | None = None
                  ) -> ServiceProcess:
    """Start ``target`` (``"package.module:function"``) in a child and wait for it to be ready.

    Raises:
        ServiceError: the child failed (its own message), died or was not ready in time.
    """
    module, _, func = target.partition(":")
    ours, theirs = socket.socketpair()
    code = f"from {module} import {func}; {func}({theirs.fileno()})"
    try:
        proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=[theirs.fileno()],
                                stdin=subprocess.DEVNULL, env=env)
    except BaseException:
        ours.close()
        raise
    finally:
        theirs.close()                  # so the parent sees EOF if the child dies
    conn = multiprocessing.connection.Connection(ours.detach())

    def fail(why: str) -> ServiceError:
        if proc.poll() is None:
            proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(2.0)
        conn.close()
        return ServiceError(f"{name} service process: {why}")

    try:
        conn.send(tuple(args))
        if not conn.poll(start_timeout_s):
            raise fail(f"not ready within {start_timeout_s:g} s")
        what, info = conn.recv()
    except (EOFError, OSError) as exc:
        raise fail(f"died during start-up (exit code {proc.poll()}): {exc}") from None
    if what != "ready":
        raise fail(str(info))
    log.info("%s service in process %d", name, proc.pid)
    return ServiceProcess(name, proc, conn, info)


def child_handshake(fd: int) -> tuple[multiprocessing.connection.Connection, tuple[Any, ...]]:
    """In the child: the connection to the parent and the arguments it sent."""
    conn = multiprocessing.connection.Connection(fd)
    args = conn.recv()
    return conn, tuple(args)


def child_ready(conn: multiprocessing.connection.Connection, info: Any = None) -> None:
    conn.send(("ready", info))


def child_failed(conn: multiprocessing.connection.Connection, why: str) -> None:
    with contextlib.suppress(OSError):
        conn.send(("failed", why))


def hang_up_seen(conn: multiprocessing.connection.Connection) -> bool:
    """In the child: the parent closed the line or died (never blocks)."""
    try:
        if conn.poll(0):
            conn.recv()                  # anything but EOF: ignored
        return False
    except (EOFError, OSError):
        return True


def parent_alive(ppid: int) -> bool:
    """In the child: the process that started us still exists (reparenting means it died)."""
    return os.getppid() == ppid
