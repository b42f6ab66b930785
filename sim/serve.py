"""Serve emulated motors on a CAN channel from their own process.

``tiltd sim serve``: on a machine with SocketCAN, ``ip link add dev vcan0 type vcan && ip link
set up vcan0``, then ``tiltd sim serve --interface socketcan --channel vcan0`` and point the
daemon (or candump/cansend) at vcan0: the emulated firmware paces itself to the wall clock.

:func:`serve_process` is the main of the simulator process the daemon starts itself
(``sim.responder = "process"``, :mod:`tiltd_sim.remote`): firmware plus load (the MuJoCo
plant) behind shared-memory rings (or a socketcand server on loopback), paced to the wall
clock with the wire time of a 1 Mbit/s bus, ground truth to shared memory after every step.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from multiprocessing import resource_tracker, shared_memory
from multiprocessing.connection import Connection
from typing import Any

import can
import numpy as np

from tiltd.errors import BusError
from tiltd.motor.profiles import FirmwareProfile, load_profile
from tiltd_sim.faults import FaultConfig
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad

log = logging.getLogger(__name__)

PR_SET_TIMERSLACK = 29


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


class _SnapshotLoad:
    """The load, writing a ground-truth snapshot to shared memory after every physics step."""

    def __init__(self, load: Any, layout: Any, buf: Any) -> None:
        self.inner = load
        self.motor_ids = load.motor_ids
        self.layout = layout
        self.buf = buf
        self.motors: Mapping[int, Any] = {}       # EmulatedMotors.motors, set once built
        self._values = np.zeros(layout.size)
        self._truth = getattr(load, "truth", None)
        self._pose = getattr(load, "object_pose", None)

    def step(self, tau_nm: Mapping[int, float], dt_s: float) -> None:
        self.inner.step(tau_nm, dt_s)
        self.write()

    def joint_state(self, motor_id: int) -> tuple[float, float]:
        return self.inner.joint_state(motor_id)

    def write(self) -> None:
        self.layout.fill(self._values, self._truth() if self._truth else None,
                         self._pose() if self._pose else None,
                         {m: st.motor_mode for m, st in self.motors.items()})
        self.buf.write(self._values)


def _own_scheduling(rt_priority: int) -> None:
    """SCHED_FIFO at ``rt_priority`` (> 0): the emulated motors stand for hardware, which
    answers whatever else the machine runs; without the permission (or 0) the ordinary
    policy. Every CPU; a timer slack of 1 us (the default 50 us would make every paced reply
    up to 50 us late)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1000), 0, 0, 0)
    try:
        if rt_priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        log.info("sim process: no permission for SCHED_FIFO: ordinary scheduling (replies "
                 "may come late when the machine is busy)")
    except (AttributeError, OSError) as exc:
        log.warning("sim process: scheduling policy not set (%s)", exc)
    with contextlib.suppress(AttributeError, OSError, ValueError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def _open_transport(transport: Mapping[str, Any], channel: str,
                    hangup_fd: int) -> tuple[can.BusABC, Callable[[float], None], str]:
    """The simulator's side of the link: the bus, how to wait for the daemon, what it is."""
    if transport["kind"] == "shm":
        from tiltd_sim.shmcan import ShmCanLink

        bus = ShmCanLink.attach(transport, channel, hangup_fd=hangup_fd)
        return bus, lambda _timeout_s: None, "shared memory"
    from tiltd_sim.socketcand import SocketcandServerBus

    server = SocketcandServerBus(channel, transport["host"], transport["port"],
                                 hangup_fd=hangup_fd)
    return server, server.accept, f"socketcand port {server.port}"


def serve_process(conn: Connection, shm_name: str, profiles: Mapping[int, FirmwareProfile],
                  load_factory: Callable[[], Any], seed: int, channel: str,
                  transport: Mapping[str, Any], accept_timeout_s: float, rt_priority: int = 0,
                  wire_bitrate: int = 0, faults: tuple[Any, int] | None = None) -> None:
    """The simulator process's main (``tiltd_sim.remote.start_sim_process`` starts it).

    Builds the load and the emulated firmware on the transport (``{"kind": "shm", ...}``:
    the shared-memory rings of :class:`tiltd_sim.shmcan.ShmCanLink`; ``{"kind":
    "socketcand", "host", "port"}``: a socketcand server), reports ``("ready", {port, layout,
    obj, has_truth})`` (or ``("error", text)``) on ``conn``, waits for the daemon and serves
    paced to the wall clock until the daemon closes the link or ``conn`` hangs up (the parent
    closed it or died). ``wire_bitrate`` > 0: replies leave after the frames' wire time on a
    bus of that bitrate plus each profile's ``reply_latency_s`` (:mod:`tiltd_sim.wire`).
    ``faults``: ``(config, start_ns)`` for :class:`tiltd_sim.faults.FaultSchedule` (start_ns
    0: when this process starts serving, right after it reported ready).
    SIGINT/SIGTERM are ignored: a Ctrl-C or a systemd stop reaches the whole process group,
    and the daemon's controlled stop still needs the motors to answer; the parent ends this
    process.
    """
    from tiltd_sim.remote import SnapshotBuffer, TruthLayout
    from tiltd_sim.shmcan import LinkClosed
    from tiltd_sim.socketcand import PeerGone

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    shm = None
    bus = None
    hook = None
    try:
        load = load_factory()
        truth_fn = getattr(load, "truth", None)
        pose_fn = getattr(load, "object_pose", None)
        layout = TruthLayout.of(truth_fn() if callable(truth_fn) else None, callable(pose_fn),
                                sorted(profiles))
        shm = shared_memory.SharedMemory(name=shm_name)
        # the parent owns the block: this process's resource tracker must not unlink it
        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
        buf = SnapshotBuffer(shm, layout.size, owner=False)
        snap = _SnapshotLoad(load, layout, buf)
        bus, accept, what = _open_transport(transport, channel, conn.fileno())
        emu = EmulatedMotors(bus, profiles, snap, seed=seed)
        if wire_bitrate > 0:
            from tiltd_sim.wire import CanWire

            emu.wire = CanWire(wire_bitrate)
        if faults is not None:
            from tiltd_sim.faults import FaultSchedule

            # the run starts when this process serves (faults[1] = 0) or at a given time
            schedule = FaultSchedule(faults[0], emu, faults[1] or time.monotonic_ns())
            emu.schedule = schedule
            hook = None if schedule.empty else schedule
        snap.motors = emu.motors
        snap.write()
        conn.send(("ready", {"port": getattr(bus, "port", 0), "layout": layout.to_dict(),
                             "load_motor_ids": list(load.motor_ids),
                             "obj": getattr(load, "obj", None), "transport": what,
                             "has_truth": callable(truth_fn) and callable(pose_fn)}))
    except Exception as exc:  # reported to the parent, which raises
        log.exception("sim process: start-up failed")
        with contextlib.suppress(OSError):
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        if bus is not None:
            bus.shutdown()
        raise SystemExit(1) from None
    code = 0
    try:
        accept(accept_timeout_s)
        _own_scheduling(rt_priority)       # after the start-up's imports and the plant
        gc.collect()
        gc.freeze()               # the long-lived set-up objects leave the collector's scans
        emu.serve(hook=hook)
    except (PeerGone, LinkClosed) as exc:
        log.info("sim process: %s: stopping", exc)
    except TimeoutError as exc:
        log.error("sim process: %s", exc)
        code = 1
    except Exception:  # the exit code tells the parent
        log.exception("sim process: serving failed")
        code = 1
    finally:
        snap.write()              # the last state (motor modes after the exit frames)
        buf.close()
        bus.shutdown()
        conn.close()
        gc.unfreeze()             # collected here, not reported as leaked at shutdown
        gc.collect()              # (nanobind counts what is still alive then)
    raise SystemExit(code)


def child_main(fd: int) -> None:
    """Entry of the simulator process (``python -c``): its arguments come pickled on ``fd``
    (a socket pair with the parent, kept as the hang-up line)."""
    conn = Connection(fd)
    try:
        args = conn.recv()
    except (EOFError, OSError):
        raise SystemExit(1) from None
    serve_process(conn, *args)
