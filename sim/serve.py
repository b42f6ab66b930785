"""Serve emulated motors on a CAN channel from their own process (``tiltd sim serve``).

On a machine with SocketCAN: ``ip link add dev vcan0 type vcan && ip link set up vcan0``,
then ``tiltd sim serve --interface socketcan --channel vcan0`` and point the daemon (or
candump/cansend) at vcan0: the emulated firmware paces itself to the wall clock.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import can
from tiltd_sim.faults import FaultConfig
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad

from tiltd.errors import BusError
from tiltd.profiles import load_profile


def build(bus: can.BusABC, profile: str, motors: Sequence[int], seed: int = 0,
          load_inertia_kg_m2: float = 0.01, faults: FaultConfig | None = None
          ) -> EmulatedMotors:
    """Emulated motors with one profile on a plain-inertia load, on an open bus."""
    prof = load_profile(profile)
    profiles = {m: prof for m in motors}
    load = InertiaLoad({m: prof.mechanics for m in motors}, load_inertia_kg_m2)
    return EmulatedMotors(bus, profiles, load, faults, seed)


def serve(interface: str, channel: str, profile: str, motors: Sequence[int], seed: int = 0,
          bitrate: int = 1_000_000, duration_s: float | None = None,
          stop: threading.Event | None = None) -> None:
    """Open the channel and answer as the motors would until ``stop`` is set, ``duration_s``
    passes or KeyboardInterrupt."""
    try:
        bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open CAN bus {interface}:{channel}: {exc}") from exc
    sim = build(bus, profile, motors, seed)
    stop = stop or threading.Event()
    sim.start()
    try:
        stop.wait(duration_s)
    finally:
        sim.stop()
        bus.shutdown()
