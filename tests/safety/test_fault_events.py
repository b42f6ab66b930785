"""Faults that say what happened: the motor_fault event on the log, the bus counters in the
report, motors_stopped only when every motor left motor mode; a dead motor stops the run
within max_missed periods."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from tiltd import names
from tiltd.app import build_daemon
from tiltd.config import load_config
from tiltd.errors import MotorFault
from tiltd.record import service as record_service
from tiltd.record.reader import read_log
from tiltd.runtime.scheduler import LoopEvent
from tiltd_sim.deploy import build_motors as sim_deploy


def _run(tmp_path: Path, *extra: str, duration_s: float = 1.0) -> tuple[Any, int,
                                                                         list[LoopEvent]]:
    cfg = load_config(None, environ={}, overrides=[
        "sim.lockstep=true", 'sim.plant="inertia"', "zenoh.enabled=false",
        f'record.dir="{tmp_path / "logs"}"', *extra])
    d = build_daemon(cfg, install_signals=False, deploy=sim_deploy,
                     parts=(record_service.attach,))
    seen: list[LoopEvent] = []
    d.extras.event_sinks.append(seen.append)
    code = asyncio.run(asyncio.wait_for(d.run(duration_s), 60.0))
    return d, code, seen


def test_a_dead_motor_gives_a_motor_fault_event_and_motors_stopped_false(tmp_path: Path) -> None:
    d, code, seen = _run(tmp_path, "sim.fault_motor=2", "sim.fault_after_s=0.2")
    assert code == 1
    (ev,) = [e for e in seen if e.kind == "motor_fault"]
    assert ev.detail.startswith("motor=2 reason=missed tick=")
    tick = int(ev.detail.split("tick=")[1].split(":")[0])
    # motor 1 is ramped down after the fault (control.stop_ramp_s), then the run ends
    assert 5 < tick < d.loop.stats.ticks
    assert isinstance(d.error, MotorFault) and d.error.motor == 2
    rep = d.report()
    assert rep["exit"]["motors_stopped"] is False          # motor 2 cannot confirm its exit
    bus = rep["bus"]
    # the fault came on the 5th period without an answer (max_missed), not later
    assert bus["motors"]["2"]["missed"] == 5 and bus["replies"] > 0
    assert {"replies", "missed", "implausible", "malformed", "late"} <= set(bus)
    (path,) = (tmp_path / "logs").glob("tiltd-*.mcap")
    kinds = [m.message["kind"] for m in read_log(path).topic(names.TOPIC_EVENTS)]
    assert "motor_fault" in kinds


def test_a_clean_run_has_motors_stopped_and_counters(tmp_path: Path) -> None:
    d, code, seen = _run(tmp_path, duration_s=0.1)
    assert code == 0 and not [e for e in seen if e.kind == "motor_fault"]
    rep = d.report()
    assert rep["exit"]["motors_stopped"] is True
    assert rep["bus"]["missed"] == 0 and rep["bus"]["implausible"] == 0


def test_a_jog_during_a_protective_stop_is_refused_with_the_reason() -> None:
    from types import SimpleNamespace

    from tiltd.teleop.schemas import Command
    from tiltd.teleop.service import DaemonTeleop

    cfg = load_config(None, environ={}, overrides=["zenoh.enabled=false"])
    loop = SimpleNamespace(protective=True, stop_requested=False, submit_command=lambda c: None,
                           events=[LoopEvent(0, "protective_stop", "12 missed periods in a row")])
    daemon = SimpleNamespace(cfg=cfg, loop=loop, extras=None)
    t = DaemonTeleop(daemon)
    r = t.on_command(Command(client="a", seq=1, op="jog", axis="m1_pos", delta=0.04))
    assert not r.ok and "protective stop" in r.reason and "12 missed periods" in r.reason


class _FaultOnDemand:
    """Motors that stay where they are until ``armed``; then motor 2 faults (reason missed,
    motor 1 still commanded), as MotorBus reports a dead motor."""

    def __init__(self) -> None:
        self.armed = False
        self.faulted = False

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def exchange(self, commands: Any, deadline_ns: int) -> Any:
        from tests.teleop.fakes import State

        if self.armed and not self.faulted:
            self.faulted = True
            raise MotorFault("motor 2 missed 5 consecutive replies", motor=2, reason="missed",
                             healthy=(1,))
        return {i: State(i, 0.1 * i, 0.0, c.t_ff_nm, deadline_ns) for i, c in commands.items()
                if not (self.faulted and i == 2)}


@pytest.mark.parametrize("service", ["inline", "process"])
def test_a_motor_fault_is_published_on_the_robots_events_key(service: str) -> None:
    """``tiltd/<robot>/events`` carries the loop's motor_fault (motor, reason, tick) through
    either teleop adapter."""
    from tests.conftest import free_tcp_port
    from tests.teleop.fakes import PhaseController
    from tests.teleop.harness import call, make_client
    from tiltd.motor.clock import WallClock
    from tiltd.runtime.daemon import Daemon
    from tiltd.runtime.sdnotify import Notifier
    from tiltd.teleop import process
    from tiltd.teleop import service as inline

    async def body() -> None:
        port = free_tcp_port()
        cfg = load_config(environ={}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
            f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "robot.name=fault-palm",
            "control.stop_ramp_s=0.05", f"teleop.service={service}"])
        bus = _FaultOnDemand()
        daemon = Daemon(cfg, motors=bus, clock=WallClock(), controller=PhaseController(),
                        notifier=Notifier({}), install_signals=False)
        (process if service == "process" else inline).attach(daemon)
        run = asyncio.create_task(daemon.run(None))
        client = await call(make_client, f"tcp/127.0.0.1:{port}", "fault-palm")
        try:
            await asyncio.sleep(0.3)                  # the subscriber is matched by now
            bus.armed = True
            faults: list[dict[str, Any]] = []
            for _ in range(200):
                faults += [e for e in client.events() if e.get("event") == "loop_motor_fault"]
                if faults or run.done():
                    break
                await asyncio.sleep(0.05)
            await asyncio.wait_for(run, 20.0)
            faults += [e for e in client.events() if e.get("event") == "loop_motor_fault"]
            assert len(faults) == 1, faults
            assert faults[0]["detail"].startswith("motor=2 reason=missed tick=")
            assert "motor 2 missed 5 consecutive replies" in faults[0]["detail"]
        finally:
            await call(client.close)
            if not run.done():
                daemon.loop.request_stop("test over")
                await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 90.0))
