"""Build the motor interface a config describes: the real CAN bus, or the simulated deployment.

Simulated (``sim.enabled``, needs ``can.interface = "virtual"``): the emulated firmware
(``tiltd_sim.firmware.EmulatedMotors``) answers on a second python-can ``virtual`` bus on the
same channel, in this process. On a VirtualClock (``sim.lockstep``) its ``advance_to`` is the
clock's advance hook (deterministic, as fast as possible). On the wall clock ``sim.responder``
chooses: ``"inline"`` (default) runs the firmware on the event loop right after each frame the
daemon sends (the daemon's bus is a ``virtual`` bus whose ``send`` then calls
``advance_to(now)``): the replies are in the queue before the bus looks, with no thread hop, so
the exchange costs what the firmware emulation costs; ``"thread"`` lets the firmware serve from
its own thread, as a separate device would (replies then cross two threads and the GIL: a few
hundred us on a 2-core machine, see README). The load is ``sim.plant``: ``"inertia"`` (plain inertia) or ``"palm"`` (the MuJoCo
palm from ``tiltd_sim.plant.plant_from_config(cfg)``, falling back to the inertia with a
warning while that module is absent). This is the only place tiltd imports ``tiltd_sim``.
"""

from __future__ import annotations

import importlib
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
from can.interfaces.socketcand.socketcand import SocketCanDaemonBus
from can.interfaces.virtual import VirtualBus

from tiltd.bus import MotorBus
from tiltd.config import DaemonConfig
from tiltd.errors import BusError, ConfigError, TiltdError
from tiltd.motors import MotorSpec
from tiltd.profiles import load_profile
from tiltd.runtime.clock import Clock, VirtualClock

log = logging.getLogger(__name__)


def motor_specs(cfg: DaemonConfig) -> list[MotorSpec]:
    specs = []
    for m in cfg.motors:
        try:
            profile = load_profile(m.profile)
        except ConfigError:
            raise
        except (OSError, TiltdError) as exc:
            raise ConfigError("config", f"motors.{m.id}.profile", f"{m.profile!r}: {exc}") from exc
        specs.append(MotorSpec(m.id, profile, m.direction, m.zero_offset_rad, m.zero_on_start))
    return specs


def build_load(cfg: DaemonConfig, specs: list[MotorSpec]) -> Any:
    """The simulator's load for ``sim.plant``."""
    from tiltd_sim.loads import InertiaLoad

    if cfg.sim.plant == "palm":
        try:
            plant = importlib.import_module("tiltd_sim.plant")
        except ModuleNotFoundError as exc:
            if exc.name != "tiltd_sim.plant":
                raise
            plant = None
        factory = getattr(plant, "plant_from_config", None)
        if factory is not None:
            return factory(cfg)
        log.warning("sim.plant = palm, but tiltd_sim.plant.plant_from_config is not available; "
                    "driving a plain inertia instead")
    return InertiaLoad({s.motor_id: s.profile.mechanics for s in specs})


class _SimVirtualBus(VirtualBus):
    """A ``virtual`` bus for the in-process simulator whose ``send`` copies a frame by its
    fields instead of ``copy.deepcopy`` (python-can's way: about 20 us a frame here, four
    frames a tick), and whose ``recv(timeout=0)`` on an empty queue returns at once instead of
    raising and catching ``queue.Empty`` under the queue's lock (both sides poll an empty queue
    several times a tick). Same semantics: each other bus on the channel gets its own copy."""

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if timeout == 0 and not self.queue.queue:   # the deque under queue.Queue's lock
            self._check_if_open()
            return None, False
        return super()._recv_internal(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            bus_queue.put(can.Message(
                timestamp=timestamp, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                data=bytes(msg.data), is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
            ), block=True, timeout=timeout)


class _InlineVirtualBus(_SimVirtualBus):
    """A ``virtual`` bus that, after each send, lets a hook run (the inline firmware)."""

    def __init__(self, channel: str, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.after_send: Callable[[], None] | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        super().send(msg, timeout)
        hook = self.after_send
        if hook is not None:
            hook()


@dataclass
class Deployment:
    """What :func:`build_motors` made: the bus, what closes it all, the simulator if any."""

    bus: MotorBus
    closers: list[Callable[[], Any]]
    sim: Any | None = None            # tiltd_sim.firmware.EmulatedMotors

    def sim_motor_mode(self) -> dict[int, bool] | None:
        """The emulated firmware's own view: which motors are in motor mode now."""
        if self.sim is None:
            return None
        return {m: bool(st.motor_mode) for m, st in self.sim.motors.items()}


def _fault_hook(cfg: DaemonConfig, emu: Any, start_ns: int) -> Callable[[int], None] | None:
    """``sim.fault_motor`` dies (stops answering) ``sim.fault_after_s`` into the run."""
    if cfg.sim.fault_motor == 0:
        return None
    from tiltd_sim.faults import FaultConfig

    at_ns = start_ns + round(cfg.sim.fault_after_s * 1e9)
    fired = False

    def hook(t_ns: int) -> None:
        nonlocal fired
        if not fired and t_ns >= at_ns:
            fired = True
            log.warning("sim: motor %d dies now (sim.fault_motor)", cfg.sim.fault_motor)
            emu.set_faults(FaultConfig(dead_motors=frozenset({cfg.sim.fault_motor})))

    return hook


class _SocketcandClient(SocketCanDaemonBus):
    """python-can's socketcand client, unchanged, plus its socket's descriptor (``fileno``)
    so the motor bus can wait for replies on the event loop (receive ``"loop"``) instead of
    through a Notifier thread, and a closed connection as an error instead of silence."""

    def fileno(self) -> int:
        return int(self._SocketCanDaemonBus__socket.fileno())  # type: ignore[attr-defined]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is None:
            sock: socket.socket = self._SocketCanDaemonBus__socket  # type: ignore[attr-defined]
            try:
                if sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"":
                    raise can.CanOperationError(f"{self.channel_info}: the server closed "
                                                "the connection")
            except (BlockingIOError, InterruptedError):
                pass                                  # no data yet: just nothing to read
            except OSError as exc:
                raise can.CanOperationError(f"{self.channel_info}: {exc}") from exc
        return msg, filtered


def _bus_kwargs(cfg: DaemonConfig) -> dict[str, Any]:
    return {"reply_timeout_ns": cfg.can.reply_timeout_us * 1000,
            "max_missed": cfg.can.max_missed, "pipeline": cfg.can.pipeline}


def _open_bus(cfg: DaemonConfig, specs: list[MotorSpec], clock: Clock,
              host: str | None = None, port: int | None = None) -> MotorBus:
    """The daemon's MotorBus on ``can.interface``; ``socketcand``: python-can's client to
    ``host``:``port`` (default ``can.host``/``can.port``), replies read on the event loop."""
    kwargs = _bus_kwargs(cfg)
    if host is None and cfg.can.interface != "socketcand":
        return MotorBus.open(cfg.can.interface, cfg.can.channel, cfg.can.bitrate, specs, clock,
                             **kwargs)
    host = host or cfg.can.host
    port = cfg.can.port if port is None else port
    try:
        # tcp_tune: TCP_NODELAY (and QUICKACK): a tick's commands must not wait for Nagle
        client = _SocketcandClient(channel=cfg.can.channel, host=host, port=port,
                                   tcp_tune=True)
    except (can.CanError, OSError, ValueError) as exc:
        raise BusError(f"cannot open CAN bus socketcand:{cfg.can.channel} at {host}:{port}: "
                       f"{exc}") from exc
    return MotorBus(client, specs, clock, receive="loop", owns_bus=True,
                    reply_spin_ns=cfg.can.reply_spin_us * 1000, **kwargs)


def _build_process(cfg: DaemonConfig, specs: list[MotorSpec], clock: Clock) -> Deployment:
    """``sim.responder = "process"``: the simulator in a child process, the daemon on python-can's
    socketcand client to it over loopback TCP (the code a socketcand CAN gateway would get)."""
    from functools import partial

    from tiltd_sim.remote import start_sim_process

    if cfg.sim.fault_motor:
        raise ConfigError("config", "sim.fault_motor",
                          "fault injection needs sim.responder = \"inline\" or lockstep")
    if cfg.realtime.switch_interval_us == 0:
        # The loop gives the GIL up while it waits for the child's replies; a busy recorder
        # or zenoh thread may then keep it up to the default 5 ms switch interval.
        log.warning("sim.responder = process: set realtime.switch_interval_us (about 100) or "
                    "replies may wait for the GIL behind the daemon's other threads")
    port = cfg.can.port if cfg.can.interface == "socketcand" else 0
    remote = start_sim_process({s.motor_id: s.profile for s in specs},
                               partial(build_load, cfg, specs), seed=cfg.sim.seed,
                               channel=cfg.can.channel, host="127.0.0.1", port=port,
                               rt_priority=(cfg.realtime.priority if cfg.realtime.sched_fifo
                                            else 0))
    try:
        bus = _open_bus(cfg, specs, clock, host="127.0.0.1", port=remote.port)
    except BusError:
        remote.stop()
        raise
    log.info("simulated motors %s in process %d, socketcand on 127.0.0.1:%d channel %s",
             [s.motor_id for s in specs], remote.pid, remote.port, cfg.can.channel)
    return Deployment(bus, [bus.close, remote.stop], remote)


def build_motors(cfg: DaemonConfig, clock: Clock) -> Deployment:
    """The MotorBus for ``cfg`` (plus the simulator when enabled) and what closes them."""
    specs = motor_specs(cfg)
    closers: list[Callable[[], Any]] = []
    emu: Any = None
    if cfg.sim.enabled:
        process = cfg.sim.responder == "process" and not isinstance(clock, VirtualClock)
        if cfg.can.interface != "virtual" and not (process and cfg.can.interface == "socketcand"):
            raise ConfigError("config", "sim.enabled",
                              f"the simulator needs can.interface = \"virtual\" (or "
                              f"\"socketcand\" with sim.responder = \"process\"), got "
                              f"{cfg.can.interface!r} (set sim.enabled = false on the robot)")
        if process:
            return _build_process(cfg, specs, clock)

        from tiltd_sim.firmware import EmulatedMotors

        sim_bus = _SimVirtualBus(channel=cfg.can.channel)
        emu = EmulatedMotors(sim_bus, {s.motor_id: s.profile for s in specs},
                             build_load(cfg, specs), seed=cfg.sim.seed, start_ns=clock.now_ns())
        kwargs = _bus_kwargs(cfg)
        fault = _fault_hook(cfg, emu, clock.now_ns())
        if isinstance(clock, VirtualClock):
            if fault is not None:
                clock.add_advance_hook(fault)
            clock.add_advance_hook(emu.advance_to)
            how = "lockstep"
        elif cfg.sim.responder == "inline":
            inline = _InlineVirtualBus(cfg.can.channel)
            now = clock.now_ns

            def after_send() -> None:
                t = now()
                if fault is not None:
                    fault(t)
                emu.advance_to(t)

            inline.after_send = after_send
            emu.t_ns = now()
            bus = MotorBus(inline, specs, clock, receive="poll", owns_bus=True, **kwargs)
            how = "wall clock, firmware inline on the loop"
        else:
            if fault is not None:
                raise ConfigError("config", "sim.fault_motor",
                                  "fault injection needs sim.responder = \"inline\" or lockstep")
            if cfg.realtime.switch_interval_us == 0:
                # Measured here: with the default 5 ms GIL switch interval the firmware thread
                # answers too late and the motors fault within a second under load.
                log.warning("sim.responder = thread: set realtime.switch_interval_us (about 100) "
                            "or replies may miss their deadline")
            emu.start()
            closers.append(emu.stop)
            how = "wall clock, firmware thread"
        closers.append(sim_bus.shutdown)
        log.info("simulated motors %s on virtual:%s (%s)", [s.motor_id for s in specs],
                 cfg.can.channel, how)
        if how.endswith("inline on the loop"):
            closers.insert(0, bus.close)
            return Deployment(bus, closers, emu)
    elif cfg.sim.lockstep:
        raise ConfigError("config", "sim.lockstep", "lockstep needs sim.enabled = true")
    if cfg.sim.enabled:
        # lockstep or firmware thread: the daemon's side of the simulator's virtual bus
        bus = MotorBus(_SimVirtualBus(channel=cfg.can.channel), specs, clock, owns_bus=True,
                       **_bus_kwargs(cfg))
        closers.insert(0, bus.close)
        return Deployment(bus, closers, emu)
    try:
        bus = _open_bus(cfg, specs, clock)
    except BusError:
        for close in reversed(closers):
            close()
        raise
    closers.insert(0, bus.close)          # the daemon's bus first, then the simulator
    return Deployment(bus, closers, emu if cfg.sim.enabled else None)
