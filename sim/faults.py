"""Seeded fault injection for the emulated firmware: dropped commands and replies, delayed and
corrupted replies, dead motors, forced error codes. Same seed, same faults, frame for frame.
:class:`FaultSchedule` applies the config's ``[sim.faults]`` table as the run goes.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import can

from tiltd.errors import ConfigError

log = logging.getLogger(__name__)

BUS_OFF_CLASS = 0x40        # CAN_ERR_BUSOFF (linux/can/error.h)


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """What goes wrong. Probabilities are per frame; ``motors`` limits the random faults to
    some motors (None: all). ``error_codes`` forces a code into a motor's state (and switches
    its output off, as a firmware fault does)."""

    drop_command_p: float = 0.0
    drop_reply_p: float = 0.0
    delay_reply_p: float = 0.0
    delay_reply_s: float = 0.0
    corrupt_reply_p: float = 0.0
    dead_motors: frozenset[int] = frozenset()
    error_codes: Mapping[int, int] = field(default_factory=dict)
    motors: frozenset[int] | None = None

    def __post_init__(self) -> None:
        for name in ("drop_command_p", "drop_reply_p", "delay_reply_p", "corrupt_reply_p"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ConfigError("FaultConfig", name, f"expected a probability in [0, 1], got {p}")
        if self.delay_reply_s < 0:
            raise ConfigError("FaultConfig", "delay_reply_s", "expected >= 0")


@dataclass(frozen=True, slots=True)
class ReplyFate:
    drop: bool
    delay_s: float
    corrupt: bool


class FaultInjector:
    """Draws every random decision from one seeded generator, in frame order."""

    def __init__(self, config: FaultConfig | None, seed: int) -> None:
        self.config = config or FaultConfig()
        self._rng = random.Random(seed)
        self.counts = {"commands_dropped": 0, "replies_dropped": 0, "replies_delayed": 0,
                       "replies_corrupted": 0}

    def _applies(self, motor_id: int) -> bool:
        return self.config.motors is None or motor_id in self.config.motors

    def is_dead(self, motor_id: int) -> bool:
        return motor_id in self.config.dead_motors

    def forced_error(self, motor_id: int) -> int | None:
        return self.config.error_codes.get(motor_id)

    def drop_command(self, motor_id: int) -> bool:
        c = self.config
        if c.drop_command_p and self._applies(motor_id) and self._rng.random() < c.drop_command_p:
            self.counts["commands_dropped"] += 1
            return True
        return False

    def reply_fate(self, motor_id: int) -> ReplyFate:
        c = self.config
        if not self._applies(motor_id) or not (c.drop_reply_p or c.delay_reply_p
                                               or c.corrupt_reply_p):
            return ReplyFate(False, 0.0, False)
        drop = self._rng.random() < c.drop_reply_p
        delay = c.delay_reply_s if self._rng.random() < c.delay_reply_p else 0.0
        corrupt = self._rng.random() < c.corrupt_reply_p
        self.counts["replies_dropped"] += drop
        self.counts["replies_delayed"] += (not drop) and delay > 0
        self.counts["replies_corrupted"] += (not drop) and corrupt
        return ReplyFate(drop, delay, corrupt)

    def corrupt(self, data: bytes) -> bytes:
        """Truncate the frame by one byte or flip one bit, chosen at random."""
        if len(data) > 1 and self._rng.random() < 0.5:
            return data[:-1]
        b = bytearray(data)
        i = self._rng.randrange(len(b))
        b[i] ^= 1 << self._rng.randrange(8)
        return bytes(b)


class FaultSchedule:
    """``[sim.faults]`` (``cfg.sim_faults``) and the older ``sim.fault_motor`` applied to the
    emulated firmware as the run goes: called with the sim time (a VirtualClock advance hook,
    or after each frame on the inline wall-clock firmware). ``fired`` records when each fault
    started (name -> t_ns).

    Bus-off: every motor goes silent, and the bus carries a SocketCAN bus-off error frame
    (class ``CAN_ERR_BUSOFF``, 0x40), as the host's CAN controller reports its own bus-off to
    its socket."""

    def __init__(self, cfg: Any, emu: Any, start_ns: int) -> None:
        f = cfg.sim_faults
        self._emu = emu
        self._random = FaultConfig(
            drop_command_p=f.drop_command_p, drop_reply_p=f.drop_reply_p,
            delay_reply_p=f.delay_reply_p, delay_reply_s=f.delay_reply_s,
            corrupt_reply_p=f.corrupt_reply_p, motors=frozenset(f.motors) or None)
        steps: list[tuple[int, str, Any]] = []
        if self._random != FaultConfig(motors=self._random.motors):
            steps.append((start_ns + round(f.after_s * 1e9), "random", None))
        if f.dead_motors:
            steps.append((start_ns + round(f.dead_after_s * 1e9), "dead", frozenset(f.dead_motors)))
        if cfg.sim.fault_motor:
            steps.append((start_ns + round(cfg.sim.fault_after_s * 1e9), "dead",
                          frozenset({cfg.sim.fault_motor})))
        if f.error_motor:
            steps.append((start_ns + round(f.error_after_s * 1e9), "error",
                          (f.error_motor, f.error_code)))
        if f.bus_off_after_s > 0:
            steps.append((start_ns + round(f.bus_off_after_s * 1e9), "bus_off",
                          frozenset(m.id for m in cfg.motors)))
        self._steps = sorted(steps, key=lambda s: s[0])
        self.fired: dict[str, int] = {}

    @property
    def empty(self) -> bool:
        return not self._steps

    def __call__(self, t_ns: int) -> None:
        if not self._steps or t_ns < self._steps[0][0]:
            return
        cur = self._emu.faults.config
        while self._steps and t_ns >= self._steps[0][0]:
            at, kind, arg = self._steps.pop(0)
            self.fired.setdefault(kind, at)
            if kind == "random":
                cur = replace(self._random, dead_motors=cur.dead_motors,
                              error_codes=cur.error_codes)
            elif kind in ("dead", "bus_off"):
                cur = replace(cur, dead_motors=cur.dead_motors | arg)
                log.warning("sim: motors %s die now (%.4f s)", sorted(arg), t_ns * 1e-9)
                if kind == "bus_off":
                    self._bus_off_frame()
            else:
                cur = replace(cur, error_codes={**cur.error_codes, arg[0]: arg[1]})
                log.warning("sim: motor %d reports error code %d now", *arg)
        self._emu.set_faults(cur)

    def _bus_off_frame(self) -> None:
        try:
            self._emu.bus.send(can.Message(arbitration_id=BUS_OFF_CLASS, is_error_frame=True,
                                           is_extended_id=True, data=bytes(8)))
        except can.CanError as exc:
            log.warning("sim: bus-off error frame not sent: %s", exc)


class TeleopLoss:
    """``[sim.faults] teleop_loss_after_s``, a daemon part: a simulated operator
    (:class:`tiltd.teleop.client.TeleopClient`, on the first ``zenoh.listen`` endpoint) takes
    control at the start, heartbeats every 0.1 s of wall clock (as the deadman counts), and
    goes silent ``after_s`` of the daemon's clock into the run, its session kept (silent, not
    vanished). ``fault_t`` is the daemon clock's time it went silent; ``note`` what went
    wrong on its side."""

    def __init__(self, cfg: Any) -> None:
        self.after_ns = round(cfg.sim_faults.teleop_loss_after_s * 1e9)
        self.endpoint = next((e for e in cfg.zenoh.listen if e.startswith("tcp/")),
                             cfg.zenoh.listen[0] if cfg.zenoh.listen else "")
        self.fault_t: int | None = None
        self.note = ""

    def __call__(self, daemon: Any) -> None:
        daemon.extras.tasks.append(self.task)

    async def task(self, daemon: Any) -> None:
        import asyncio

        from tiltd.teleop.client import TeleopClient
        from tiltd.teleop.link import safe_config

        client = await asyncio.to_thread(
            TeleopClient, safe_config("peer", [], [self.endpoint]), daemon.cfg.robot.name,
            client_id="sim-operator", heartbeat_s=0.0, timeout_s=5.0)
        try:
            # the teleop service is a process of its own: its queryables are known once its
            # liveliness token is (as `tiltd teleop` waits for it)
            if not await asyncio.to_thread(client.wait_for_daemon, 20.0):
                self.note = "the daemon's teleop service did not appear within 20 s"
                return
            reply = await asyncio.to_thread(client.take)
            if not reply.ok:
                self.note = f"control not taken: {reply.reason}"
                return
            start = daemon.clock.now_ns()
            while daemon.clock.now_ns() - start < self.after_ns:
                await asyncio.to_thread(client.heartbeat)
                await asyncio.sleep(0.1)
            self.fault_t = daemon.clock.now_ns()
            log.warning("sim: the operator holding control goes silent now")
            await asyncio.Event().wait()
        finally:
            await asyncio.to_thread(client.close)


class RecorderLoss:
    """``[sim.faults] recorder_loss_after_s``, a daemon part (after the recorder's): from
    ``after_s`` of the daemon's clock on, every write of the in-process recorder's file fails
    with ``ENOSPC``, as on a full disk. ``fault_t`` is when the first write failed."""

    def __init__(self, cfg: Any) -> None:
        self.after_ns = round(cfg.sim_faults.recorder_loss_after_s * 1e9)
        self.fault_t: int | None = None
        self.note = ""

    def __call__(self, daemon: Any) -> None:
        import errno

        f = getattr(getattr(daemon, "recorder", None), "_file", None)
        if f is None:
            self.note = "no in-process recorder"
            return
        clock = daemon.clock
        fault_ns = clock.now_ns() + self.after_ns
        add = f.add

        def failing(*args: Any, **kwargs: Any) -> Any:
            if clock.now_ns() >= fault_ns:
                if self.fault_t is None:
                    self.fault_t = fault_ns
                raise OSError(errno.ENOSPC, "No space left on device (sim.faults)")
            return add(*args, **kwargs)

        f.add = failing


def fault_parts(cfg: Any) -> tuple[Any, ...]:
    """The daemon parts ``[sim.faults]`` asks for beyond the emulated firmware (teleop loss,
    recorder loss), to attach after the daemon's own parts."""
    f = cfg.sim_faults
    parts: list[Any] = []
    if f.teleop_loss_after_s > 0:
        parts.append(TeleopLoss(cfg))
    if f.recorder_loss_after_s > 0:
        parts.append(RecorderLoss(cfg))
    return tuple(parts)
