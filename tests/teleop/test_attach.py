"""Teleop attached to a real ``Daemon`` run (wall clock, a fake motor bus, zenoh on loopback)."""

from __future__ import annotations

import asyncio

import pytest

from tests.conftest import free_tcp_port
from tests.teleop.fakes import PhaseController, StillBus
from tests.teleop.harness import call, make_client, until
from tiltd.config import load_config
from tiltd.motor.clock import WallClock
from tiltd.runtime.daemon import Daemon
from tiltd.runtime.sdnotify import Notifier
from tiltd.teleop.commands import controller_command
from tiltd.teleop.schemas import Command
from tiltd.teleop.service import attach


def test_controller_commands_are_typed() -> None:
    from tiltd.control.types import OperatorCommand

    assert controller_command(Command("a", 1, "pick_start")) == OperatorCommand("pick")
    assert controller_command(Command("a", 1, "phase", phase="reset")) == OperatorCommand("reset")
    jog = controller_command(Command("a", 1, "jog", axis="m2_torque", delta=-0.1))
    assert jog == OperatorCommand("jog", axis="m2_torque", delta=-0.1)
    assert str(jog) == "jog:m2_torque:-0.1"
    assert controller_command(Command("a", 1, "mode")) == OperatorCommand("mode", mode="toggle")
    assert OperatorCommand.from_dict(jog.to_dict()) == jog
    assert OperatorCommand.from_dict("jog:m2_torque:-0.1") == jog     # logs of the text form


def test_daemon_serves_teleop_and_deadman_stops_the_run() -> None:
    async def body() -> None:
        port = free_tcp_port()
        cfg = load_config(environ={}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
            "teleop.service=inline",    # the in-process adapter (the process: tests/runtime)
            f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "teleop.deadman_s=1.0",
            "teleop.deadman_stop_s=2.0", "teleop.telemetry_hz=50", "robot.name=bench-palm",
            "control.stop_ramp_s=0.05"])
        controller = PhaseController()
        daemon = Daemon(cfg, motors=StillBus(), clock=WallClock(), controller=controller,
                        notifier=Notifier({}), install_signals=False)
        attach(daemon)
        run = asyncio.create_task(daemon.run(None))
        client = await call(make_client, f"tcp/127.0.0.1:{port}", "bench-palm")
        try:
            assert (await call(client.take)).ok
            r = await call(client.jog, "m1_pos", 1)
            assert r.ok, r
            r = await call(client.pick_start)
            assert r.ok and r.data["phase"] == "slam"
            r = await call(client.phase, "tuck")
            assert not r.ok and "tuck not allowed now" in r.reason
            assert controller.seen == ["jog:m1_pos:+0.04", "pick", "tuck"]
            await asyncio.sleep(0.2)
            t = await call(client.latest_telemetry)
            assert t is not None and t["phase"] == "slam" and t["motors"]["2"]["q_rad"] == \
                pytest.approx(0.2)
            assert t["timing"]["ticks"] > 0 and t["timing"]["overruns"] is not None
            st = await call(client.query, "status")
            assert st["phase"] == "slam" and st["teleop"]["holder"] == client.client_id
            conf = await call(client.query, "config")
            assert conf["robot"]["name"] == "bench-palm"
            # The holder goes silent: protective stop (hold), then the controlled stop ends the run.
            client._stop.set()
            await until(lambda: daemon.loop is not None and daemon.loop.protective, timeout=5.0)
            code = await asyncio.wait_for(run, 10.0)
            assert code == 0 and "teleop deadman" in daemon.stop_reason
            kinds = [e.kind for e in daemon.loop.events]
            assert kinds.index("protective_stop") < kinds.index("stopping")
        finally:
            await call(client.close)
            if not run.done():
                daemon.loop.request_stop("test over")
                await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 60))


def test_taken_port_degrades_on_the_simulator_and_fails_on_hardware() -> None:
    import types

    import zenoh

    from tiltd.teleop.link import LinkError, safe_config
    from tiltd.teleop.service import DaemonTeleop

    async def body() -> None:
        port = free_tcp_port()
        squatter = zenoh.open(safe_config("peer", [f"tcp/127.0.0.1:{port}"]))
        try:
            for sim in ("true", "false"):
                cfg = load_config(environ={}, overrides=[
                    f'zenoh.listen=["tcp/127.0.0.1:{port}"]', f"sim.enabled={sim}"])
                stub = types.SimpleNamespace(cfg=cfg, clock=WallClock(), loop=None)
                adapter = DaemonTeleop(stub)
                if sim == "true":
                    await asyncio.wait_for(adapter.serve(stub), 10)   # returns: no teleop
                    assert adapter.server is None
                else:
                    with pytest.raises(LinkError):
                        await asyncio.wait_for(adapter.serve(stub), 10)
        finally:
            squatter.close()
    asyncio.run(asyncio.wait_for(body(), 30))


def test_estop_on_a_controller_without_one_stops_the_run() -> None:
    async def body() -> None:
        port = free_tcp_port()
        cfg = load_config(environ={}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
            "teleop.service=inline",    # the in-process adapter (the process: tests/runtime)
            f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "control.stop_ramp_s=0.05"])
        daemon = Daemon(cfg, motors=StillBus(), clock=WallClock(), notifier=Notifier({}),
                        install_signals=False)      # the plain hold controller
        attach(daemon)
        run = asyncio.create_task(daemon.run(None))
        client = await call(make_client, f"tcp/127.0.0.1:{port}")
        try:
            assert (await call(client.estop)).ok     # no control needed for the e-stop
            assert await asyncio.wait_for(run, 10.0) == 0
            assert "emergency stop from " + client.client_id in daemon.stop_reason
        finally:
            await call(client.close)
            if not run.done():
                daemon.loop.request_stop("test over")
                await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 60))


def test_a_pending_estop_is_never_overwritten() -> None:
    """The loop keeps one pending command: a jog right after an e-stop must not replace it."""
    import types

    from tiltd.teleop.schemas import Reply
    from tiltd.teleop.service import DaemonTeleop

    submitted: list[str] = []
    loop = types.SimpleNamespace(submit_command=submitted.append, stop_requested=False,
                                 protective=False)
    cfg = load_config(None, environ={})
    daemon = types.SimpleNamespace(cfg=cfg, loop=loop)
    adapter = DaemonTeleop(daemon)
    reply = adapter.on_command(Command("dash", 1, "estop"))
    assert isinstance(reply, Reply) and reply.ok
    jog = adapter.on_command(Command("op", 2, "jog", axis="m1_pos", delta=0.04))
    assert isinstance(jog, Reply) and not jog.ok and "emergency stop" in jog.reason
    assert [str(c) for c in submitted] == ["estop"]
    # once a tick consumed it, commands flow again
    record = types.SimpleNamespace(inputs=types.SimpleNamespace(command="estop"),
                                   outputs=types.SimpleNamespace(phase="estop", events=()),
                                   tick=1)
    adapter.on_tick(record)
    assert adapter._estop_from is None


def test_the_ack_carries_phase_and_jog_mode() -> None:
    import types

    from tiltd.teleop.service import DaemonTeleop

    async def body() -> None:
        loop = types.SimpleNamespace(submit_command=lambda _c: None, stop_requested=False,
                                     protective=False)
        daemon = types.SimpleNamespace(cfg=load_config(None, environ={}), loop=loop)
        adapter = DaemonTeleop(daemon)
        pending = adapter.on_command(Command("op", 1, "mode", mode="pos_pos"))
        record = types.SimpleNamespace(
            inputs=types.SimpleNamespace(command="mode:pos_pos"),
            outputs=types.SimpleNamespace(phase="teleop", jog_mode="pos_pos", events=()), tick=1)
        adapter.on_tick(record)
        reply = await asyncio.wait_for(pending, 2.0)  # type: ignore[arg-type]
        assert reply.ok and reply.data == {"phase": "teleop", "mode": "pos_pos"}
    asyncio.run(asyncio.wait_for(body(), 10))


def test_estop_key_reaches_the_daemons_controller_from_a_non_holder() -> None:
    async def body() -> None:
        port = free_tcp_port()
        cfg = load_config(environ={}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "record.enabled=false",
            "teleop.service=inline",    # the in-process adapter (the process: tests/runtime)
            f'zenoh.listen=["tcp/127.0.0.1:{port}"]', "robot.name=estop-palm"])
        controller = PhaseController()
        daemon = Daemon(cfg, motors=StillBus(), clock=WallClock(), controller=controller,
                        notifier=Notifier({}), install_signals=False)
        attach(daemon)
        run = asyncio.create_task(daemon.run(None))
        holder = await call(make_client, f"tcp/127.0.0.1:{port}", "estop-palm")
        dashboard = await call(make_client, f"tcp/127.0.0.1:{port}", "estop-palm")
        try:
            assert (await call(holder.take)).ok
            assert (await call(holder.pick_start)).ok
            assert not (await call(dashboard.pick_start)).ok        # not the holder
            r = await call(dashboard.estop, "dashboard button")
            assert r.ok and r.data == {"estop": True}
            await until(lambda: daemon.loop is not None and daemon.loop.phase == "estop")
            assert controller.seen == ["pick", "estop"]
            assert daemon.teleop.server.counters["estop_key"] == 1
        finally:
            await call(holder.close)
            await call(dashboard.close)
            if not run.done():
                daemon.loop.request_stop("test over")
            await asyncio.wait_for(run, 10.0)
    asyncio.run(asyncio.wait_for(body(), 60))
