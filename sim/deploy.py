"""The simulated deployment: the emulated firmware answering the daemon's motor bus.

``build_motors(cfg, clock)`` is what the CLI's simulator commands give the daemon instead of
``tiltd.runtime.deploy.build_motors`` (which it calls when ``sim.enabled`` is false).

Simulated (``sim.enabled``, needs ``can.interface = "virtual"``): the emulated firmware
(:class:`tiltd_sim.firmware.EmulatedMotors`) answers in this process. On a VirtualClock
(``sim.lockstep``) the two sides are the ends of a :class:`LockstepLink` (one thread, no locks)
and the firmware's ``advance_to`` is the clock's advance hook (deterministic, as fast as
possible); on the wall clock in this process it answers on a second python-can ``virtual`` bus
on the same channel. On the wall clock ``sim.responder``
chooses: ``"process"`` (the default) runs the simulator in a child process, its frames on
shared-memory rings (or python-can's socketcand client on loopback TCP with ``can.interface =
"socketcand"``), its replies paced to the wire time of the bus; ``"inline"`` runs the firmware
on the event loop right after each frame the daemon sends; ``"thread"`` serves from the
firmware's own thread. The load is ``sim.plant``: ``"inertia"`` (plain inertia) or ``"palm"``
(the MuJoCo palm).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from tiltd.config import DaemonConfig
from tiltd.errors import BusError, ConfigError
from tiltd.motor.bus import MotorBus
from tiltd.motor.clock import Clock, VirtualClock
from tiltd.motor.state import MotorSpec
from tiltd.runtime import deploy as robot_deploy
from tiltd.runtime.budget import CpuExcluder
from tiltd.runtime.deploy import Deployment, bus_kwargs, motor_specs, open_bus

log = logging.getLogger(__name__)

# the simulator process's SCHED_FIFO priority when the daemon's loop is not real-time: above
# every ordinary process, as hardware would be (realtime.priority when realtime.sched_fifo)
SIM_PRIORITY = 1

__all__ = ["Deployment", "build_load", "build_motors", "motor_specs"]


def build_load(cfg: DaemonConfig, specs: list[MotorSpec]) -> Any:
    """The simulator's load for ``sim.plant``."""
    from tiltd_sim.loads import InertiaLoad

    if cfg.sim.plant == "palm":
        from tiltd_sim.plant import plant_from_config

        return plant_from_config(cfg)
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


class LockstepLink:
    """Two python-can bus ends joined in this process for lockstep runs: what one end sends,
    the other receives, in order. One thread, no locks: each end's inbox is a deque; ``send``
    on the daemon's end appends a copy of the frame (the motor bus refills its message
    objects), the simulator's end hands its messages over as they are (the emulated firmware
    builds a new one per frame); ``recv`` pops or returns None at once whatever the timeout:
    on virtual time nothing arrives while a caller waits (the firmware answers inside the
    clock's advance hook)."""

    def __init__(self, channel: str) -> None:
        self.daemon = _LockstepBus(channel, copy=True)
        self.sim = _LockstepBus(channel, copy=False)
        self.daemon.peer, self.sim.peer = self.sim, self.daemon


class _LockstepBus(can.BusABC):
    """One end of a :class:`LockstepLink` (``copy``: send a copy of each message)."""

    def __init__(self, channel: str, *, copy: bool, **kwargs: Any) -> None:
        self.channel = channel
        self.channel_info = f"lockstep link {channel!r}"
        self.inbox: deque[can.Message] = deque()
        self.peer: _LockstepBus | None = None
        self._copy = copy
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        peer = self.peer
        if self._is_shutdown or peer is None or peer._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: closed")
        if not self._copy:
            peer.inbox.append(msg)
            return
        peer.inbox.append(can.Message(
            timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, channel=self.channel, dlc=msg.dlc,
            data=bytes(msg.data), is_rx=True, check=False))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: closed")
        inbox = self.inbox
        return inbox.popleft() if inbox else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(0 if timeout is None else timeout), True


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


def _fault_hook(cfg: DaemonConfig, emu: Any, start_ns: int) -> Callable[[int], None] | None:
    """The config's faults (``[sim.faults]``, ``sim.fault_motor``) as a hook on the sim time
    (:class:`tiltd_sim.faults.FaultSchedule`, kept as ``emu.schedule``); None without any."""
    from tiltd_sim.faults import FaultSchedule

    schedule = FaultSchedule(cfg, emu, start_ns)
    emu.schedule = schedule
    return None if schedule.empty else schedule


def _build_process(cfg: DaemonConfig, specs: list[MotorSpec], clock: Clock) -> Deployment:
    """``sim.responder = "process"``: the simulator in a child process. ``can.interface =
    "virtual"``: the frames cross two shared-memory rings (:mod:`tiltd_sim.shmcan`);
    ``"socketcand"``: python-can's socketcand client to the child's server over loopback TCP
    (the code a socketcand CAN gateway would get). The child paces its replies to the wire
    time of ``can.bitrate`` plus the profiles' ``reply_latency_s`` (``sim.wire_timing``) and
    runs the config's fault schedule."""
    from functools import partial

    from tiltd_sim.remote import start_sim_process

    if cfg.realtime.switch_interval_us == 0:
        # The loop gives the GIL up while it waits for the child's replies; a busy recorder
        # or zenoh thread may then keep it up to the default 5 ms switch interval.
        log.info("sim.responder = process: realtime.switch_interval_us (about 100) bounds how "
                 "long a reply may wait for the GIL behind the daemon's other threads")
    socketcand = cfg.can.interface == "socketcand"
    remote = start_sim_process({s.motor_id: s.profile for s in specs},
                               partial(build_load, cfg, specs), seed=cfg.sim.seed,
                               channel=cfg.can.channel,
                               transport="socketcand" if socketcand else "shm",
                               host="127.0.0.1", port=cfg.can.port if socketcand else 0,
                               rt_priority=(cfg.realtime.priority if cfg.realtime.sched_fifo
                                            else SIM_PRIORITY),
                               wire_bitrate=cfg.can.bitrate if cfg.sim.wire_timing else 0,
                               faults=(cfg, 0))
    try:
        if socketcand:
            bus = open_bus(cfg, specs, clock, host="127.0.0.1", port=remote.port)
        else:
            # the replies waited for in select on the link's eventfd (no event-loop round
            # per reply); can.reply_spin_us keeps the event loop's reader with a busy tail
            spin = cfg.can.reply_spin_us
            bus = MotorBus(remote.daemon_bus(cfg.can.channel), specs, clock,
                           receive="loop" if spin > 0 else "select", owns_bus=True,
                           reply_spin_ns=spin * 1000, **bus_kwargs(cfg))
    except BusError:
        remote.stop()
        raise
    where = (f"socketcand on 127.0.0.1:{remote.port}" if socketcand
             else "shared-memory rings")
    log.info("simulated motors %s in process %d, %s, channel %s%s",
             [s.motor_id for s in specs], remote.pid, where, cfg.can.channel,
             f", wire time at {cfg.can.bitrate} bit/s" if cfg.sim.wire_timing else "")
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

        link = LockstepLink(cfg.can.channel) if isinstance(clock, VirtualClock) else None
        sim_bus = link.sim if link is not None else _SimVirtualBus(channel=cfg.can.channel)
        emu = EmulatedMotors(sim_bus, {s.motor_id: s.profile for s in specs},
                             build_load(cfg, specs), seed=cfg.sim.seed, start_ns=clock.now_ns())
        kwargs = bus_kwargs(cfg)
        fault = _fault_hook(cfg, emu, clock.now_ns())
        # the simulator's CPU time on the loop's thread, left out of the tick's budget
        budget = CpuExcluder()
        if isinstance(clock, VirtualClock):
            if fault is not None:
                clock.add_advance_hook(fault)
            clock.add_advance_hook(budget.wrap(emu.advance_to))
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
                # With the default 5 ms GIL switch interval the firmware thread answers too
                # late and the motors fault within a second under load.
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
            return Deployment(bus, closers, emu)    # tick_cpu: lockstep only
    elif cfg.sim.lockstep:
        raise ConfigError("config", "sim.lockstep", "lockstep needs sim.enabled = true")
    if cfg.sim.enabled:
        # lockstep (the link's other end) or firmware thread (the simulator's virtual bus)
        bus = MotorBus(link.daemon if link is not None else _SimVirtualBus(
            channel=cfg.can.channel), specs, clock, owns_bus=True, **bus_kwargs(cfg))
        closers.insert(0, bus.close)
        return Deployment(bus, closers, emu,
                          budget if isinstance(clock, VirtualClock) else None)
    return robot_deploy.build_motors(cfg, clock)
