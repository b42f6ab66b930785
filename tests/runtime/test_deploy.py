"""The deployment wiring: the simulator in lockstep is deterministic; the real bus is chosen by
config; the config CLI."""

from __future__ import annotations

import asyncio
import json
from collections import deque
from typing import Any

import can
import pytest

from tests.conftest import needs_af_can
from tiltd.cli import main as cli_main
from tiltd.config import load_config
from tiltd.errors import BusError, ConfigError
from tiltd.motor.clock import VirtualClock, WallClock
from tiltd.runtime.daemon import EXIT_OK, Daemon, Extras
from tiltd.runtime.scheduler import TickRecord
from tiltd.runtime.sdnotify import Notifier
from tiltd_sim.deploy import build_motors


def lockstep_trace(seed: int) -> list[tuple[float, ...]]:
    cfg = load_config(environ={}, overrides=[
        "sim.lockstep=true", "sim.plant=\"inertia\"", f"sim.seed={seed}", "record.enabled=false",
        "control.stop_ramp_s=0.05", "control.hold_kp=5.0"])
    trace: list[tuple[float, ...]] = []

    def sink(r: TickRecord) -> None:
        trace.append(tuple(v for m in sorted(r.motors) for v in (
            r.motors[m].q_rad, r.motors[m].dq_rad_s, r.motors[m].tau_nm, float(r.motors[m].t_ns))))

    daemon = Daemon(cfg, notifier=Notifier({}), extras=Extras(sinks=[sink]),
                    install_signals=False, deploy=build_motors)
    assert asyncio.run(asyncio.wait_for(daemon.run(0.3), 60)) == EXIT_OK
    assert daemon.deployment.sim_motor_mode() == {1: False, 2: False}
    # the loop replaces commands decided before a gap longer than the firmware's watchdog
    assert daemon.loop is not None and daemon.loop.stale_command_ns == 25_000_000
    return trace


def test_lockstep_with_the_emulated_firmware_is_bit_for_bit_repeatable() -> None:
    a, b = lockstep_trace(0), lockstep_trace(0)
    assert len(a) >= 350                              # 0.3 s, then the 0.05 s ramp
    assert a == b
    assert len({row[3] for row in a}) == len(a)       # reply times advance every tick


def test_the_lockstep_link_delivers_in_order_copies_what_the_daemon_sends_and_closes() -> None:
    from tiltd_sim.deploy import LockstepLink

    link = LockstepLink("test-link")
    msg = can.Message(arbitration_id=0x001, data=b"\x01\x02", is_extended_id=False)
    link.daemon.send(msg)
    msg.data = bytearray(b"\x09")           # the motor bus refills its message objects
    link.daemon.send(msg)
    got = [link.sim.recv(timeout=0), link.sim.recv(timeout=0.5), link.sim.recv(timeout=0)]
    assert [bytes(m.data) for m in got[:2]] == [b"\x01\x02", b"\x09"] and got[2] is None
    assert got[0] is not msg and got[0].arbitration_id == 0x001 and not got[0].is_extended_id
    reply = can.Message(arbitration_id=0x000, data=b"\x01" * 6, is_extended_id=False)
    link.sim.send(reply)
    assert link.daemon.recv(timeout=0) is reply and link.daemon.recv(timeout=0) is None
    assert link.daemon.inbox == deque() and link.sim.inbox == deque()
    link.sim.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        link.daemon.send(msg)
    link.daemon.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        link.daemon.recv(timeout=0)


def test_lockstep_runs_on_the_lockstep_link() -> None:
    from tiltd_sim.deploy import LockstepLink

    cfg = load_config(environ={}, overrides=["sim.lockstep=true", 'sim.plant="inertia"'])
    dep = build_motors(cfg, VirtualClock())
    try:
        assert dep.bus.receive == "poll"
        assert type(dep.bus.can_bus).__name__ == "_LockstepBus"
        assert dep.bus.can_bus.peer is dep.sim.bus and dep.sim.bus.peer is dep.bus.can_bus
        assert isinstance(LockstepLink("x").daemon, can.BusABC)
    finally:
        for close in dep.closers:
            result = close()
            if asyncio.iscoroutine(result):
                asyncio.run(result)


def test_socketcan_is_chosen_by_config(monkeypatch: pytest.MonkeyPatch) -> None:
    opened: list[dict[str, Any]] = []
    real_bus = can.Bus

    def fake_bus(**kwargs: Any) -> can.BusABC:
        opened.append(kwargs)
        return real_bus(interface="virtual", channel="tiltd-test-socketcan")

    monkeypatch.setattr(can, "Bus", fake_bus)
    cfg = load_config(environ={}, overrides=[
        "sim.enabled=false", "can.interface=\"socketcan\"", "can.channel=\"can0\""])
    dep = build_motors(cfg, WallClock())
    assert opened == [{"interface": "socketcan", "channel": "can0", "bitrate": 1_000_000}]
    assert dep.sim is None and dep.sim_motor_mode() is None
    assert dep.bus.receive == "notify"
    asyncio.run(asyncio.wait_for(dep.bus.close(), 5))


@needs_af_can
def test_socketcan_opens_for_real_where_the_kernel_has_it() -> None:
    cfg = load_config(environ={}, overrides=[
        "sim.enabled=false", "can.interface=\"socketcan\"", "can.channel=\"vcan0\""])
    try:
        dep = build_motors(cfg, WallClock())
    except BusError as exc:            # AF_CAN exists but no vcan0 on this host
        assert "vcan0" in str(exc)
        return
    asyncio.run(asyncio.wait_for(dep.bus.close(), 5))


def test_simulator_needs_the_virtual_bus() -> None:
    cfg = load_config(environ={}, overrides=["can.interface=\"socketcan\""])
    with pytest.raises(ConfigError) as info:
        build_motors(cfg, VirtualClock())
    assert info.value.key == "sim.enabled"


def test_config_cli(tmp_path, capsys: pytest.CaptureFixture[str],
                    monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [k for k in __import__("os").environ if k.startswith("TILTD_")]:
        monkeypatch.delenv(name)
    assert cli_main(["config", "show", "--format", "json", "--set", "can.channel=can7"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["can"]["channel"] == "can7" and shown["control"]["rate_hz"] == 1000
    assert cli_main(["config", "show"]) == 0
    toml_text = capsys.readouterr().out
    good = tmp_path / "good.toml"
    good.write_text(toml_text)
    assert cli_main(["config", "check", str(good)]) == 0
    assert "ok" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[zenoh]\nlisten = \"tcp/127.0.0.1:1\"\n")
    assert cli_main(["config", "check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "zenoh.listen" in err and "list" in err
