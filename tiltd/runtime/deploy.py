"""Build the motor interface a config describes on the robot: the CAN bus and its motors.

``build_motors(cfg, clock)`` opens ``can.interface`` (``socketcan`` on the robot's ``can0``,
``socketcand`` for a CAN gateway over TCP, ``virtual`` for tests) with the configured motors
and returns a :class:`Deployment` (the bus and what closes it). The simulated deployment
(``sim.enabled``) is built by ``tiltd_sim.deploy.build_motors``, which the CLI's simulator
commands hand to the daemon; this module never imports the simulator.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
from can.interfaces.socketcand.socketcand import SocketCanDaemonBus

from tiltd.config import DaemonConfig
from tiltd.errors import BusError, ConfigError, TiltdError
from tiltd.motor.bus import MotorBus
from tiltd.motor.clock import Clock
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec
from tiltd.runtime.budget import CpuExcluder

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
        specs.append(MotorSpec(m.id, profile, m.direction, m.zero_offset_rad, m.zero_on_start,
                               m.torque_bound_nm))
    return specs


@dataclass
class Deployment:
    """What :func:`build_motors` made: the bus, what closes it all, the simulator if any."""

    bus: MotorBus
    closers: list[Callable[[], Any]]
    sim: Any | None = None            # tiltd_sim.firmware.EmulatedMotors
    # the simulator's CPU time on the loop's thread, left out of the tick's budget
    cpu_budget: CpuExcluder | None = None

    def sim_motor_mode(self) -> dict[int, bool] | None:
        """The emulated firmware's own view: which motors are in motor mode now."""
        if self.sim is None:
            return None
        return {m: bool(st.motor_mode) for m, st in self.sim.motors.items()}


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


def bus_kwargs(cfg: DaemonConfig) -> dict[str, Any]:
    return {"reply_timeout_ns": cfg.can.reply_timeout_us * 1000,
            "max_missed": cfg.can.max_missed, "pipeline": cfg.can.pipeline}


def open_bus(cfg: DaemonConfig, specs: list[MotorSpec], clock: Clock,
             host: str | None = None, port: int | None = None) -> MotorBus:
    """The daemon's MotorBus on ``can.interface``; ``socketcand``: python-can's client to
    ``host``:``port`` (default ``can.host``/``can.port``), replies read on the event loop."""
    kwargs = bus_kwargs(cfg)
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


def build_motors(cfg: DaemonConfig, clock: Clock) -> Deployment:
    """The MotorBus on the configured CAN interface and what closes it.

    Raises:
        ConfigError: ``sim.enabled`` or ``sim.lockstep`` is set (the simulator builds those).
        BusError: the bus cannot be opened.
    """
    if cfg.sim.enabled or cfg.sim.lockstep:
        raise ConfigError("config", "sim.enabled",
                          "this config runs the simulator: start it with `tiltd run` or "
                          "`tiltd demo` (pip install \"tiltd[sim]\"), or set sim.enabled = "
                          "false on the robot")
    bus = open_bus(cfg, motor_specs(cfg), clock)
    return Deployment(bus, [bus.close], None)
