"""Stops that do not wait: after a failure the motors leave motor mode before the services'
tasks are cancelled, the failure is logged and reported, and the closers run."""

from __future__ import annotations

import asyncio
import logging

import pytest

from tests.runtime.fakes import FakeBus
from tiltd.config import load_config
from tiltd.errors import MotorFault
from tiltd.motor.clock import VirtualClock
from tiltd.runtime.daemon import Daemon, Extras
from tiltd.runtime.sdnotify import Notifier


class FaultingBus(FakeBus):
    async def exchange(self, commands, deadline_ns):  # type: ignore[no-untyped-def]
        if len(self.sent) >= 50:
            raise MotorFault("motor 2 missed 5 consecutive replies")
        return await super().exchange(commands, deadline_ns)


def test_exit_frames_before_services_log_and_closers(caplog: pytest.LogCaptureFixture) -> None:
    order: list[str] = []
    clock = VirtualClock()
    bus = FaultingBus(clock, {1: 0.0, 2: 0.0})
    real_stop = bus.stop

    async def stop() -> None:
        order.append("exit frames")
        await real_stop()

    bus.stop = stop  # type: ignore[method-assign]

    async def service(_daemon: Daemon) -> None:
        try:
            await asyncio.Event().wait()
        finally:
            order.append("service cancelled")

    extras = Extras(tasks=[service],
                    event_sinks=[lambda e: order.append(f"event {e.kind}")
                                 if e.kind == "motor_fault" else None],
                    closers=[lambda: order.append("closer")])
    cfg = load_config(environ={}, overrides=["sim.lockstep=true", "zenoh.enabled=false",
                                             "record.enabled=false"])

    class Recorder(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if record.getMessage().startswith("daemon failed"):
                order.append("logged")

    handler = Recorder()
    logging.getLogger("tiltd.runtime.daemon").addHandler(handler)
    try:
        daemon = Daemon(cfg, motors=bus, clock=clock, notifier=Notifier({}), extras=extras,
                        install_signals=False)
        code = asyncio.run(asyncio.wait_for(daemon.run(5.0), 30))
    finally:
        logging.getLogger("tiltd.runtime.daemon").removeHandler(handler)
    assert code == 1 and isinstance(daemon.error, MotorFault)
    assert bus.calls == ["start", "stop"]
    assert order[0] == "exit frames", order
    assert order.index("event motor_fault") < order.index("closer")
    assert order.index("logged") < order.index("service cancelled") < order.index("closer")
