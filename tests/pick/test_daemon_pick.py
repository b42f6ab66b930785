"""The pick through the daemon: real MotorBus on the virtual CAN bus, emulated firmware, the
MuJoCo palm as the firmware's load, lockstep virtual time; the pick starts on an operator
command and tilts the block to the end of tilt (found from encoders)."""

from __future__ import annotations

import asyncio
import math
from typing import Any

from tiltd.app import daemon_parts
from tiltd.config import load_config
from tiltd.runtime.daemon import EXIT_OK, Daemon, Extras
from tiltd.runtime.sdnotify import Notifier
from tiltd_sim.deploy import build_motors as sim_deploy


def test_daemon_slams_and_tilts_through_the_bus() -> None:
    cfg = load_config(environ={}, overrides=[
        "sim.lockstep=true", 'sim.plant="palm"', "record.enabled=false", "zenoh.enabled=false"])
    events: list[tuple[str, str]] = []
    peak = {1: 0.0, 2: 0.0}

    def sink(r: Any) -> None:
        for e in getattr(r.outputs, "events", ()) or ():
            events.append((e.to_phase, e.reason))
        for m, s in r.motors.items():
            peak[m] = max(peak[m], abs(s.tau_nm))

    async def kick(d: Daemon) -> None:
        while d.loop is None:
            await asyncio.sleep(0)
        d.loop.submit_command("pick")

    daemon = Daemon(cfg, notifier=Notifier({}), extras=Extras(sinks=[sink], tasks=[kick]),
                    install_signals=False, parts=daemon_parts(), deploy=sim_deploy)
    assert asyncio.run(asyncio.wait_for(daemon.run(8.8), 120)) == EXIT_OK
    phases = [p for p, _ in events]
    assert phases[:3] == ["slam", "tilt", "tuck"], events
    assert events[1][1].startswith("contact")
    assert events[2][1].startswith("end of tilt: delta")
    plant = daemon.deployment.sim.load
    assert math.degrees(plant.truth()["theta_rad"]) > 30.0
    assert max(peak.values()) <= 6.9
