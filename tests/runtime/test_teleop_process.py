"""Teleop served from its own process: commands through shared memory, acks after the
consuming tick, refusals, telemetry, and the teleop-loss policy when the service dies."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from tests.conftest import free_tcp_port
from tests.teleop.fakes import PhaseController, StillBus
from tests.teleop.harness import call, make_client, until
from tiltd.config import load_config
from tiltd.motor.clock import WallClock
from tiltd.runtime.daemon import Daemon
from tiltd.runtime.sdnotify import Notifier
from tiltd.teleop import process


class FakeRecorder:
    def __init__(self) -> None:
        self.records: list[tuple[str, int, dict[str, Any]]] = []

    def record(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        self.records.append((topic, t_ns, message))


def make_daemon(port: int, *extra: str) -> tuple[Daemon, PhaseController]:
    cfg = load_config(environ={}, overrides=[
        "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
        f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "teleop.deadman_s=1.0",
        "teleop.deadman_stop_s=2.0", "teleop.telemetry_hz=50", "robot.name=proc-palm",
        "control.stop_ramp_s=0.05", "teleop.service=process", *extra])
    controller = PhaseController()
    daemon = Daemon(cfg, motors=StillBus(), clock=WallClock(), controller=controller,
                    notifier=Notifier({}), install_signals=False)
    process.attach(daemon)
    return daemon, controller


def test_commands_cross_the_process_and_are_acked_after_their_tick() -> None:
    async def body() -> None:
        port = free_tcp_port()
        daemon, controller = make_daemon(port)
        recorder = FakeRecorder()
        daemon.recorder = recorder                       # type: ignore[attr-defined]
        run = asyncio.create_task(daemon.run(None))
        client = await call(make_client, f"tcp/127.0.0.1:{port}", "proc-palm")
        try:
            adapter = daemon.teleop                      # type: ignore[attr-defined]
            assert adapter.service is not None and adapter.service.pid != 0
            assert (await call(client.take)).ok
            r = await call(client.jog, "m1_pos", 1)
            assert r.ok, r
            r = await call(client.pick_start)
            assert r.ok and r.data["phase"] == "slam"   # the phase of the consuming tick
            r = await call(client.phase, "tuck")
            assert not r.ok and "tuck not allowed now" in r.reason
            assert controller.seen == ["jog:m1_pos:+0.04", "pick", "tuck"]
            await asyncio.sleep(0.3)
            t = await call(client.latest_telemetry)
            assert t is not None and t["phase"] == "slam"
            assert t["motors"]["2"]["q_rad"] == pytest.approx(0.2)
            assert t["timing"]["ticks"] > 0
            st = await call(client.query, "status")
            assert st["phase"] == "slam" and st["teleop"]["holder"] == client.client_id
            conf = await call(client.query, "config")
            assert conf["robot"]["name"] == "proc-palm"
            # the service's records reach the run's recorder through the records ring
            await until(lambda: len(recorder.records) >= 4, timeout=5.0)
            msgs = [m for topic, _t, m in recorder.records if topic == "/tiltd/teleop"]
            ops = [(m["command"].get("op"), m["reply"]["ok"]) for m in msgs]
            assert ("jog", True) in ops and ("pick_start", True) in ops
            assert ("phase", False) in ops
            # the holder goes silent: the service's deadman, through the ring, holds then stops
            client._stop.set()
            await until(lambda: daemon.loop is not None and daemon.loop.protective, timeout=5.0)
            code = await asyncio.wait_for(run, 10.0)
            assert code == 0 and "teleop deadman" in daemon.stop_reason
        finally:
            await call(client.close)
            if not run.done():
                daemon.loop.request_stop("test over")
                await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 60))


def test_a_dead_service_gets_the_teleop_loss_policy() -> None:
    async def body() -> None:
        port = free_tcp_port()
        daemon, _ = make_daemon(port)
        run = asyncio.create_task(daemon.run(None))
        try:
            await until(lambda: getattr(daemon, "teleop", None) is not None
                        and daemon.teleop.started, timeout=20.0)   # type: ignore[attr-defined]
            assert daemon.loop is not None and not daemon.loop.protective
            ticks = daemon.loop.stats.ticks
            daemon.teleop.service.kill()                 # type: ignore[attr-defined]
            await until(lambda: daemon.loop.protective, timeout=5.0)
            assert daemon.loop.stats.ticks > ticks       # the loop went on ticking
            code = await asyncio.wait_for(run, 10.0)     # then the controlled stop
            assert code == 0
            kinds = [e.kind for e in daemon.loop.events]
            assert kinds.index("protective_stop") < kinds.index("stopping")
            assert "teleop service: no heartbeat" in daemon.stop_reason
            assert daemon.teleop.stats["heartbeat_losses"] == 1   # type: ignore[attr-defined]
        finally:
            if not run.done():
                daemon.loop.request_stop("test over")
                await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 60))


class CountingBus(StillBus):
    """StillBus with the motor layer's counters."""

    def __init__(self) -> None:
        self.exchanges = 0

    async def exchange(self, commands: Any, deadline_ns: int) -> Any:
        self.exchanges += 1
        return await super().exchange(commands, deadline_ns)

    def counters(self) -> dict[str, Any]:
        return {"replies": 2 * self.exchanges, "missed": 0, "implausible": 0, "malformed": 0,
                "late": 0, "motors": {}}


def test_parity_with_inline_teleop_protective_refusal_live_queries_bus_counters() -> None:
    async def body() -> None:
        port = free_tcp_port()
        cfg = load_config(environ={}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
            f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "robot.name=proc-palm",
            "control.stop_ramp_s=0.05", "teleop.service=process"])
        controller = PhaseController()
        daemon = Daemon(cfg, motors=CountingBus(), clock=WallClock(), controller=controller,
                        notifier=Notifier({}), install_signals=False)
        process.attach(daemon)
        run = asyncio.create_task(daemon.run(None))
        client = await call(make_client, f"tcp/127.0.0.1:{port}", "proc-palm")
        try:
            assert (await call(client.take)).ok
            assert (await call(client.jog, "m1_pos", 1)).ok
            # a protective stop latched: jog, mode and pick refused with its reason
            daemon.loop.protective_stop("test hold")
            for send in (lambda: client.jog("m1_pos", 1), client.mode, client.pick_start):
                r = await call(send)
                assert not r.ok and "protective stop" in r.reason and "test hold" in r.reason
            assert controller.seen == ["jog:m1_pos:+0.04"]      # nothing reached the step
            assert daemon.loop.clear_protective_stop()
            assert (await call(client.jog, "m1_pos", 1)).ok
            # the bus counters in telemetry and status, from the core's latest
            seen: list[Any] = []
            await until(lambda: bool(seen.append(client.latest_telemetry())) or (
                seen[-1] or {}).get("bus") is not None, timeout=15.0)
            assert seen[-1]["bus"]["replies"] > 0
            st = await call(client.query, "status")
            assert st["bus"]["replies"] > 0
            # config and plan answered from what the core sent (a plan appears: served)
            controller.plan = {"tilt": [1, 2, 3]}                # type: ignore[attr-defined]
            for _ in range(50):
                if (await call(client.query, "plan")).get("plan") is not None:
                    break
                await asyncio.sleep(0.1)
            assert (await call(client.query, "plan"))["plan"] == {"tilt": [1, 2, 3]}
            assert (await call(client.query, "config"))["robot"]["name"] == "proc-palm"
        finally:
            await call(client.close)
            daemon.loop.request_stop("test over")
            await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 90))


def test_the_service_takes_the_daemons_switch_interval() -> None:
    import sys

    before = sys.getswitchinterval()
    try:
        process._switch_interval({"realtime": {"switch_interval_us": 100}})
        assert sys.getswitchinterval() == pytest.approx(100e-6, rel=0.05)
        process._switch_interval({"realtime": {"switch_interval_us": 0}})   # 0: left as is
        assert sys.getswitchinterval() == pytest.approx(100e-6, rel=0.05)
        process._switch_interval({})
        assert sys.getswitchinterval() == pytest.approx(100e-6, rel=0.05)
    finally:
        sys.setswitchinterval(before)


_SCHEDULING_CHILD = """
import json, os, sys, threading
from tiltd.teleop.process import service_scheduling
service_scheduling(json.loads(sys.argv[1]), int(sys.argv[2]))
seen = {}
def look():
    seen["later"] = os.sched_getscheduler(0)
t = threading.Thread(target=look)
t.start(); t.join()
print(json.dumps({"main": os.sched_getscheduler(0), "later": seen["later"],
                  "prio": os.sched_getparam(0).sched_priority}))
"""


@pytest.mark.parametrize(("sched_fifo", "rt_priority", "loop", "expect"),
                         [(True, 7, 80, 7), (True, 50, 10, 9), (True, 5, 1, 0), (False, 7, 80, 0),
                          (True, 0, 80, 0)])
def test_the_service_runs_sched_fifo_below_the_loop_only_when_the_loop_does(
        sched_fifo: bool, rt_priority: int, loop: int, expect: int) -> None:
    """realtime.sched_fifo with teleop.rt_priority > 0: the service's threads, and those it
    starts later (zenoh's), run SCHED_FIFO at that priority, at most the loop's - 1;
    otherwise the ordinary policy. Without the permission (an unprivileged CI user) the
    ordinary policy too."""
    import json
    import os
    import subprocess
    import sys

    config = json.dumps({"realtime": {"sched_fifo": sched_fifo, "priority": loop}})
    out = subprocess.run([sys.executable, "-c", _SCHEDULING_CHILD, config, str(rt_priority)],
                         capture_output=True, text=True, timeout=60, check=True)
    got = json.loads(out.stdout)
    try:                                   # may this user use SCHED_FIFO at all?
        probe = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                                "os.SCHED_FIFO, os.sched_param(1))"], capture_output=True,
                               timeout=60)
        permitted = probe.returncode == 0
    except OSError:
        permitted = False
    if expect and permitted:
        assert got == {"main": os.SCHED_FIFO, "later": os.SCHED_FIFO, "prio": expect}
    else:
        assert got == {"main": os.SCHED_OTHER, "later": os.SCHED_OTHER, "prio": 0}
