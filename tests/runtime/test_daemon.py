"""The daemon's life cycle in-process (lockstep, stand-in motors) and sd_notify to a fake socket."""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.runtime.fakes import FakeBus
from tiltd.config import load_config
from tiltd.motor.clock import VirtualClock
from tiltd.runtime.daemon import EXIT_FAILED, EXIT_OK, Daemon, Extras
from tiltd.runtime.sdnotify import Notifier


class FakeSystemd:
    """A NOTIFY_SOCKET: a thread collects every datagram sent to it, as systemd would."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self._got: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop.is_set():
            try:
                self._got.append(self.sock.recv(4096).decode())
            except TimeoutError:
                continue

    def messages(self) -> list[str]:
        time.sleep(0.1)                  # let the drain thread catch the last datagrams
        return list(self._got)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.sock.close()


@pytest.fixture
def systemd(tmp_path: Path) -> Iterator[FakeSystemd]:
    fake = FakeSystemd(tmp_path / "notify.sock")
    yield fake
    fake.close()


def lockstep_cfg(**sets: str):
    return load_config(environ={}, overrides=["sim.lockstep=true", "control.stop_ramp_s=0.05",
                                              *(f"{k}={v}" for k, v in sets.items())])


def run(daemon: Daemon, duration_s: float | None) -> int:
    return asyncio.run(asyncio.wait_for(daemon.run(duration_s), 30))


def test_clean_run_notifies_ready_watchdog_status_stopping(systemd: FakeSystemd) -> None:
    clock = VirtualClock()
    bus = FakeBus(clock, {1: 0.2, 2: 0.4})
    notifier = Notifier({"NOTIFY_SOCKET": systemd.path, "WATCHDOG_USEC": "20000"})
    cfg = lockstep_cfg(**{"control.watchdog_s": "0.005"})

    def pace(record: object) -> None:
        # Lockstep runs faster than the wall; hold each tick back a little so the
        # supervisor (wall-clock sleeps) gets to feed the watchdog during the run.
        time.sleep(0.0001)

    daemon = Daemon(cfg, motors=bus, clock=clock, notifier=notifier,
                    extras=Extras(sinks=[pace]), install_signals=False)
    assert run(daemon, 0.5) == EXIT_OK
    assert bus.calls == ["start", "stop"]
    msgs = systemd.messages()
    joined = "\n".join(msgs)
    ready = [m for m in msgs if "READY=1" in m]
    assert len(ready) == 1 and f"MAINPID={os.getpid()}" in ready[0]
    assert any(m == "WATCHDOG=1" for m in msgs)
    assert "STATUS=" in joined and "ticks=" in joined
    assert "STOPPING=1" in msgs[-1] or any("STOPPING=1" in m for m in msgs[-3:])
    # READY comes after the loop is steady: at least one STATUS before it says starting.
    assert msgs.index(ready[0]) > 0 and "starting" in msgs[0]
    assert daemon.loop is not None and daemon.loop.stats.ticks >= 500


def test_exception_in_the_loop_stops_motors_and_fails(systemd: FakeSystemd) -> None:
    clock = VirtualClock()
    bus = FakeBus(clock, {1: 0.0, 2: 0.0}, fail_at=50)
    daemon = Daemon(lockstep_cfg(), motors=bus, clock=clock,
                    notifier=Notifier({"NOTIFY_SOCKET": systemd.path}), install_signals=False)
    assert run(daemon, 5.0) == EXIT_FAILED
    assert isinstance(daemon.error, RuntimeError)
    assert bus.calls == ["start", "stop"]
    assert any("STOPPING=1" in m for m in systemd.messages())
    assert not any("READY=1" in m for m in systemd.messages())   # never steady


def test_exception_in_a_side_task_stops_safely() -> None:
    clock = VirtualClock()
    bus = FakeBus(clock, {1: 0.0, 2: 0.0})
    closed: list[str] = []

    async def broken(d: Daemon) -> None:
        await asyncio.sleep(0.01)
        raise ValueError("teleop died")

    daemon = Daemon(lockstep_cfg(), motors=bus, clock=clock, notifier=Notifier({}),
                    extras=Extras(tasks=[broken], closers=[lambda: closed.append("rec")]),
                    install_signals=False)
    assert run(daemon, None) == EXIT_FAILED
    assert isinstance(daemon.error, ValueError)
    assert bus.calls == ["start", "stop"] and closed == ["rec"]


def test_notifier_without_socket_is_a_no_op_and_abstract_names_work() -> None:
    n = Notifier({})
    assert not n.enabled and not n.ready() and not n.watchdog()
    name = f"tiltd-test-{os.getpid()}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(b"\0" + name.encode())
    try:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.status("hello")
        assert srv.recv(100) == b"STATUS=hello"
        n.close()
    finally:
        srv.close()
    gone = Notifier({"NOTIFY_SOCKET": "/nonexistent/notify"})
    assert not gone.watchdog() and gone.dropped == 1


def test_watchdog_pid_for_another_process_disables_watchdog() -> None:
    n = Notifier({"NOTIFY_SOCKET": "@x", "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"})
    assert n.watchdog_usec == 0
    n.close()


def test_parts_plug_sinks_tasks_closers_and_controller() -> None:

    from tiltd.runtime.controller import HoldController

    seen: dict[str, int] = {"ticks": 0, "task": 0, "closed": 0}

    class Stiffer(HoldController):
        pass

    def attach(d: Daemon) -> None:
        d.controller = Stiffer(50.0, 1.0)

        def sink(record: object) -> None:
            seen["ticks"] += 1

        async def task(daemon: Daemon) -> None:
            seen["task"] += 1
            await asyncio.sleep(3600)

        d.extras.sinks.append(sink)
        d.extras.tasks.append(task)
        d.extras.closers.append(lambda: seen.__setitem__("closed", 1))

    clock = VirtualClock()
    bus = FakeBus(clock, {1: 0.0, 2: 0.0})
    daemon = Daemon(lockstep_cfg(), motors=bus, clock=clock, notifier=Notifier({}),
                    install_signals=False, parts=(attach,))
    assert run(daemon, 0.1) == EXIT_OK
    assert isinstance(daemon.controller, Stiffer)
    assert bus.sent[5][1].kp == 50.0
    assert seen["ticks"] == daemon.loop.stats.ticks > 100
    assert seen["task"] == 1 and seen["closed"] == 1


def test_watchdog_health_follows_the_loop(systemd: FakeSystemd) -> None:
    """On the wall clock, a loop stuck in its exchange stops the watchdog being fed."""
    from tiltd.motor.clock import WallClock

    clock = WallClock()
    bus = FakeBus(clock, {1: 0.0, 2: 0.0})
    hang = asyncio.Event()
    original = bus.exchange

    async def exchange(commands, deadline_ns):  # type: ignore[no-untyped-def]
        if len(bus.sent) == 400:
            hang.set()
            await asyncio.sleep(0.6)             # the loop stalls; the event loop does not
        return await original(commands, deadline_ns)

    bus.exchange = exchange  # type: ignore[method-assign]
    cfg = load_config(environ={}, overrides=["control.watchdog_s=0.02",
                                             "control.stop_ramp_s=0.01"])
    notifier = Notifier({"NOTIFY_SOCKET": systemd.path})
    daemon = Daemon(cfg, motors=bus, clock=clock, notifier=notifier, install_signals=False)
    health: list[tuple[float, bool]] = []

    async def probe(d: Daemon) -> None:
        await hang.wait()
        t0 = asyncio.get_running_loop().time()
        while True:
            health.append((asyncio.get_running_loop().time() - t0, d.healthy()))
            await asyncio.sleep(0.05)

    daemon.extras.tasks.append(probe)
    assert run(daemon, 2.0) == EXIT_OK
    stalled = [ok for t, ok in health if 0.2 < t < 0.5]
    after = [ok for t, ok in health if t > 0.75]
    assert stalled and not any(stalled)
    assert after and all(after[:3])
    assert daemon.healthy() is False                  # stopped loops are never healthy


def test_signals_during_start_up() -> None:
    """One signal while the motors start: stop as soon as the loop runs. Two: abort the start,
    still calling stop() on the motors."""
    import signal as sig

    for count, expected in ((1, EXIT_OK), (2, 2)):
        clock = VirtualClock()
        bus = FakeBus(clock, {1: 0.0, 2: 0.0})
        daemon = Daemon(lockstep_cfg(), motors=bus, clock=clock, notifier=Notifier({}),
                        install_signals=False)
        original_start = bus.start

        async def start(n: int = count, d: Daemon = daemon,
                        first: Any = original_start) -> None:
            await first()
            for _ in range(n):
                d.on_signal(sig.SIGTERM)
            await asyncio.sleep(0.01)

        bus.start = start  # type: ignore[method-assign]
        assert run(daemon, 60.0) == expected
        assert bus.calls == ["start", "stop"]
        if count == 1:
            assert daemon.loop is not None and daemon.loop.stats.ticks <= 60   # the ramp only
        else:
            assert daemon.loop is None
