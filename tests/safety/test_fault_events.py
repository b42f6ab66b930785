"""Faults that say what happened: the motor_fault event on the log, the bus counters in the
report, motors_stopped only when every motor left motor mode; a dead motor stops the run
within max_missed periods."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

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
