"""The async motor bus: one batched exchange per control tick over a python-can bus.

``exchange`` sends every motor's command, then awaits each reply up to a deadline inside the
tick, and folds the replies into per-motor state (:mod:`tiltd.motor.state`). A motor that
reports an error code, or misses too many replies in a row, raises :class:`MotorFault`.

The missed-reply rule (a reply that is implausible counts as missed): a motor faults after
``max_missed`` replies in a row missing while its link has been clean. Each motor keeps the
last 500 exchanges as a window; on a link that loses replies at rate ``r`` there (the current
run of misses left out), a run that long is no longer evidence of a dead motor, so the limit
becomes the shortest run as unlikely as 1e-7 at that rate, ``ceil(log(1e-7) / log(r))``, never
below ``max_missed`` and never above ``2 * max_missed``. With ``max_missed = 5``: a dead motor
on a link losing up to 4 % faults within 5 periods; at 10 % loss within 7; from 20 % within 10.
While replies are missing the torque bound shrinks the commands (``tiltd.motor.state``).
``start`` enters motor mode (with the profile's delays, optional zeroing); ``stop`` exits motor
mode on every motor and is safe to call after any error; ``exit_unconfirmed`` then names the
motors not known to have left motor mode (no answer to the exit frame).

How replies reach asyncio (``receive``):

- ``"notify"`` (wall clock): a python-can ``Notifier`` with the running loop feeds an
  ``AsyncBufferedReader``. On ``socketcan`` the Notifier uses ``loop.add_reader`` on the
  socket (no thread); on ``virtual`` it runs one reader thread that hands frames over with
  ``call_soon_threadsafe``. Waiting uses one ``asyncio.timeout`` to the deadline.
- ``"poll"`` (lockstep on a VirtualClock): no thread. After sending, the bus drains its
  receive queue without blocking, then advances the clock to the deadline
  (``clock.advance_to``, without yielding to the event loop: no other task runs inside the
  exchange): the clock's advance hook steps the emulated firmware, whose replies land
  synchronously in the bus's queue, and the bus drains again. Nothing depends on thread
  timing, so a lockstep run is deterministic for a seed. On a clock without ``advance_to``
  (the inline responder on the wall clock) it awaits ``clock.sleep_until(deadline)``.
- ``"loop"`` (wall clock, a bus with ``fileno()`` that buffers frames itself, such as the
  socketcand client the simulator process is reached with): the event loop watches the
  descriptor (``add_reader``, no thread) and drains ``recv(0)`` on each wake-up (a Notifier
  takes one frame per wake-up and would leave a tick's second reply in the client's buffer).
- ``"select"`` (wall clock, a bus with ``fileno()`` whose descriptor is readable while frames
  wait, such as the shared-memory link to the simulator's process): the exchange waits for
  the replies in ``select`` on the descriptor up to the deadline and takes them with
  ``recv(0)``, without returning to the event loop (no task switch, queue or timer handle per
  reply: the loop's other tasks run after the tick). Frames that come between exchanges stay
  in the bus until the next one takes them (late, still data).
- ``"auto"``: ``poll`` if the clock has ``add_advance_hook`` (a VirtualClock), else ``notify``.

``pipeline`` (``can.pipeline``): ``exchange`` sends the tick's commands and returns at once,
without waiting; the replies to them are taken at the next exchange (a motor whose reply has
not come by then counts a miss). The controller then sees states one period older, and the
tick no longer holds the CPU while a remote device (the simulator's process) answers.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import select
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol, Self

import can

from tiltd.errors import BusError, CodecError, ConfigError, MotorFault
from tiltd.motor.codec import Frame, MotorCommand
from tiltd.motor.state import WINDOW, MotorSpec, MotorState, MotorTracker

log = logging.getLogger(__name__)

LOG_EVERY_NS = 1_000_000_000     # implausible replies: one log line per motor per second
COUNTERS = ("replies", "missed", "implausible", "malformed", "late", "bounded")
# SocketCAN error classes (linux/can/error.h), in an error frame's arbitration id; python-can's
# socketcan and socketcand interfaces pass them on that way
CAN_ERR_BUSOFF = 0x40
CAN_ERR_CLASSES = ((0x001, "tx timeout"), (0x002, "lost arbitration"),
                   (0x004, "controller problem"), (0x008, "protocol violation"),
                   (0x010, "transceiver"), (0x020, "no ack"), (CAN_ERR_BUSOFF, "bus-off"),
                   (0x080, "bus error"), (0x100, "controller restarted"))

FrameHook = Callable[[str, int, Frame], None]  # ("tx" | "rx", t_ns, frame)


def can_frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Bits one classic CAN data frame takes on the wire, worst-case bit stuffing, with IFS.

    Stuffed region: SOF, arbitration, control, data, CRC: 34 + 8n bits (standard id) or
    54 + 8n (extended); worst case one stuff bit per 4 bits after the first: (L - 1) // 4.
    Unstuffed tail: CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF, 3-bit IFS = 13 bits.
    """
    stuffed = (54 if extended else 34) + 8 * n_bytes
    return stuffed + (stuffed - 1) // 4 + 13


def tick_bits(motors: Sequence[MotorSpec]) -> int:
    """Bits on the wire for one exchange: every motor's command and reply."""
    total = 0
    for s in motors:
        ext = s.profile.ids.extended
        total += can_frame_bits(s.profile.command_layout.length, ext)
        total += can_frame_bits(s.profile.reply.length, ext)
    return total


class Clock(Protocol):
    def now_ns(self) -> int: ...
    async def sleep_until(self, t_ns: int) -> None: ...


class MotorBus:
    """Motors on one CAN bus, driven one batched exchange per tick."""

    def __init__(self, can_bus: can.BusABC, motors: Sequence[MotorSpec], clock: Clock, *,
                 reply_timeout_ns: int = 700_000, max_missed: int = 5, receive: str = "auto",
                 fault_on_error_code: bool = True, start_attempts: int = 3,
                 frame_hook: FrameHook | None = None, owns_bus: bool = False,
                 reply_spin_ns: int = 0, pipeline: bool = False) -> None:
        if not motors:
            raise ConfigError("motor bus", "motors", "expected at least one motor")
        if receive == "auto":
            receive = "poll" if hasattr(clock, "add_advance_hook") else "notify"
        if receive not in ("poll", "notify", "loop", "select"):
            raise ConfigError("motor bus", "receive",
                              f"expected auto, poll, notify, loop or select, got {receive!r}")
        self.can_bus = can_bus
        self.clock = clock
        self.reply_timeout_ns = reply_timeout_ns
        self.max_missed = max_missed
        self.receive = receive
        # replies taken without awaiting: lockstep's poll (the clock advances in the hooks)
        # and select (blocking on the descriptor)
        self._sync_collect = receive == "select" or (
            receive == "poll" and hasattr(clock, "advance_to"))
        self.reply_spin_ns = reply_spin_ns        # receive "loop": busy-poll replies this long
        self.pipeline = pipeline                  # replies taken at the next exchange
        self._awaiting: set[int] = set()          # pipeline: sent to, reply not yet taken
        self.fault_on_error_code = fault_on_error_code
        self.start_attempts = start_attempts
        self.frame_hook = frame_hook
        self._owns_bus = owns_bus
        self.trackers: dict[int, MotorTracker] = {}
        for spec in motors:
            if spec.motor_id in self.trackers:
                raise ConfigError("motor bus", f"motors.{spec.motor_id}", "motor id given twice")
            self.trackers[spec.motor_id] = MotorTracker(spec, jitter_s=reply_timeout_ns * 1e-9)
        replies = {s.profile.ids.reply_id(s.motor_id) for s in motors}
        for spec in motors:
            if spec.profile.ids.command_id(spec.motor_id) in replies:
                raise ConfigError("motor bus", f"motors.{spec.motor_id}",
                                  f"command id 0x{spec.profile.ids.command_id(spec.motor_id):03X} "
                                  "is also a reply id on this bus")
        self._order = tuple(self.trackers.values())
        # replies routed without asking every tracker: by arbitration id (profiles that add
        # the motor id to the reply id), or by arbitration id then the payload's motor id
        # (profiles with one reply id) where every tracker on that id reads the same field
        self._route_id: dict[int, MotorTracker] = {}
        self._route_payload: dict[int, tuple[MotorTracker, dict[int, MotorTracker]]] = {}
        self._route_slow = False
        for t in self._order:
            ids = t.spec.profile.ids
            rid = ids.reply_id(t.motor_id)
            if ids.reply_adds_motor_id:
                self._route_id[rid] = t
                continue
            first, by_motor = self._route_payload.setdefault(rid, (t, {}))
            if first.spec.profile.reply.field("motor_id") != t.spec.profile.reply.field(
                    "motor_id"):
                self._route_slow = True
            by_motor[t.motor_id] = t
        if set(self._route_id) & set(self._route_payload):
            self._route_slow = True
        self._tx: dict[int, can.Message] = {}     # one message object per motor, reused ...
        self._tx_frame: dict[int, Frame] = {}     # ... and the frame it holds
        self._what_command = {m: f"command to motor {m}" for m in self.trackers}  # send errors
        self._notifier: can.Notifier | None = None
        self._reader_fd = -1                     # receive "loop": the watched descriptor
        self._reader_error: BaseException | None = None
        self._reader: can.AsyncBufferedReader | None = None
        self._logged_ns: dict[int, int] = {}
        self.disabled: set[int] = set()           # faulted motors: sent exit, not commanded
        self._stopping = False                    # in stop(): every motor's replies count
        self.error_frames = 0                     # CAN error frames the bus delivered
        self._bus_fault: tuple[str, str] | None = None   # (reason, message) from the bus
        self.exit_unconfirmed: set[int] = set()   # after stop(): motors not known out of mode
        self.exchanges = 0
        self.started = False

    @property
    def limp_after_ns(self) -> int:
        """The shortest firmware watchdog among the motors that go limp without commands
        (``[watchdog] behaviour = "limp"``), in ns; 0 when none does. After a gap this long
        the motors have let go and the commands decided before it are stale."""
        times = [t.spec.profile.watchdog.timeout_s for t in self._order
                 if t.spec.profile.watchdog.behaviour == "limp"
                 and t.spec.profile.watchdog.timeout_s > 0]
        return round(min(times) * 1e9) if times else 0

    @classmethod
    def open(cls, interface: str, channel: str, bitrate: int, motors: Sequence[MotorSpec],
             clock: Clock, **kwargs: Any) -> MotorBus:
        """Open the python-can bus (``socketcan``/``can0``, ``virtual``/any name, ...)."""
        try:
            bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise BusError(f"cannot open CAN bus {interface}:{channel} at {bitrate} bit/s: "
                           f"{exc}") from exc
        return cls(bus, motors, clock, owns_bus=True, **kwargs)

    # ---- state ---------------------------------------------------------------------------
    @property
    def states(self) -> dict[int, MotorState]:
        """The latest state of every motor that has answered at least once."""
        return {m: t.state for m, t in self.trackers.items() if t.state is not None}

    def stats(self) -> dict[int, dict[str, int]]:
        return {m: t.stats() for m, t in self.trackers.items()}

    def counters(self) -> dict[str, Any]:
        """The bus counters, summed over the motors and per motor: replies taken, missed
        (implausible ones included), implausible (by reason), malformed, late, and commands the
        torque bound changed."""
        per: dict[str, dict[str, Any]] = {}
        for m, t in self.trackers.items():
            per[str(m)] = {"replies": t.replies, "missed": t.missed_total,
                           "implausible": t.implausible, "malformed": t.malformed,
                           "late": t.late, "bounded": t.bounded,
                           "implausible_by": {k: v for k, v in t.implausible_by.items() if v}}
            if t.thermal is not None:
                per[str(m)]["i2t_fraction"] = round(t.thermal.fraction, 4)
        total = {k: sum(p[k] for p in per.values()) for k in COUNTERS}
        return {**total, "error_frames": self.error_frames, "disabled": sorted(self.disabled),
                "motors": per}

    # ---- frames --------------------------------------------------------------------------
    def _send(self, frame: Frame, what: str, t: MotorTracker) -> None:
        # python-can's send takes the frame's fields before it returns (socketcan, socketcand,
        # virtual), so one message object per motor is refilled instead of built each tick
        # (a frame that is the last one sent to this motor is in the message already)
        m = t.motor_id
        msg = self._tx.get(m)
        if msg is None:
            msg = self._tx[m] = can.Message(
                arbitration_id=frame.arbitration_id, data=frame.data,
                is_extended_id=t.spec.profile.ids.extended)
            self._tx_frame[m] = frame
        elif self._tx_frame.get(m) is not frame:
            msg.arbitration_id = frame.arbitration_id
            msg.data = bytearray(frame.data)
            msg.dlc = len(frame.data)
            self._tx_frame[m] = frame
        try:
            self.can_bus.send(msg)
        except (can.CanError, OSError) as exc:  # OSError: a TCP transport (socketcand) lost
            raise BusError(f"CAN send failed ({what}, {frame.cansend()}) on "
                           f"{self.can_bus.channel_info}: {exc}") from exc
        if self.frame_hook is not None:
            self.frame_hook("tx", self.clock.now_ns(), frame)

    def _on_error_frame(self, msg: can.Message) -> None:
        """A CAN error frame: counted; bus-off (its class, or the bus's state) faults the bus at
        the next check. Other classes are logged at most once a second."""
        self.error_frames += 1
        cls = msg.arbitration_id & 0x1FFFFFFF
        names = ", ".join(n for bit, n in CAN_ERR_CLASSES if cls & bit) or "unknown class"
        if cls & CAN_ERR_BUSOFF or self._state_is_error():
            if self._bus_fault is None:
                self._bus_fault = ("bus_off", (
                    f"CAN controller bus-off on {self.can_bus.channel_info} "
                    f"(error frame 0x{cls:03X}: {names})"))
            return
        now = self.clock.now_ns()
        if now - self._logged_ns.get(-1, -LOG_EVERY_NS) >= LOG_EVERY_NS:
            self._logged_ns[-1] = now
            log.warning("CAN error frame 0x%03X (%s) on %s, %d so far", cls, names,
                        self.can_bus.channel_info, self.error_frames)

    def _state_is_error(self) -> bool:
        """python-can's bus state says bus-off (``BusState.ERROR``); False if it cannot say."""
        try:
            return bool(self.can_bus.state == can.BusState.ERROR)
        except (can.CanError, OSError, NotImplementedError):
            return False

    def _bus_failure(self, exc: BusError) -> MotorFault:
        """A failed send or receive as the bus's fault (motor 0): bus-off when python-can's
        state says so."""
        reason = "bus_off" if self._state_is_error() else (
            "bus_send" if str(exc).startswith("CAN send") else "bus_receive")
        return MotorFault(f"CAN bus fault ({reason.replace('_', ' ')}): {exc}", motor=0,
                          reason=reason, t_ns=self.clock.now_ns())

    def _handle(self, msg: can.Message, pending: set[int] | None) -> None:
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return
        if msg.is_remote_frame:
            return
        arb = msg.arbitration_id
        data = bytes(msg.data)
        now = self.clock.now_ns()
        frame: Frame | None = None
        if self.frame_hook is not None:
            frame = Frame(arb, data)
            self.frame_hook("rx", now, frame)
        # _route without its calls: by reply id, else by reply id and the payload's motor id
        if self._route_slow:
            t = self._route(frame or Frame(arb, data))
        else:
            t = self._route_id.get(arb)
            if t is None:
                group = self._route_payload.get(arb)
                if group is not None:
                    m = group[0].codec.payload_motor_id(data)
                    t = None if m is None else group[1].get(m)
        if t is not None:
            m = t.motor_id
            if self.disabled and not self._stopping and m in self.disabled:
                return          # a faulted motor's replies are not used until stop()
            try:
                # decode_reply's values, no MotorReply built; then check_reply, on_reply
                p, v, tau, temp, err = t.codec.reply_values(data, m)
            except CodecError as exc:
                t.malformed += 1
                log.debug("motor %d: malformed reply %s: %s", m,
                          (frame or Frame(arb, data)).cansend(), exc)
                return
            reason = t.check_values(p, v, tau, now)
            if reason is not None:      # treated as missed: the motor stays pending
                t.on_implausible(reason)
                if now - self._logged_ns.get(m, -LOG_EVERY_NS) >= LOG_EVERY_NS:
                    self._logged_ns[m] = now
                    log.warning("motor %d: implausible reply (%s), %d so far; taken as missed",
                                m, reason, t.implausible)
                return
            t.take_values(p, v, tau, temp, err, now)
            if pending is None or m not in pending:
                t.late += 1
            else:
                pending.discard(m)

    def _route(self, frame: Frame) -> MotorTracker | None:
        """The tracker a received frame is a reply of (None: no motor's)."""
        if not self._route_slow:
            t = self._route_id.get(frame.arbitration_id)
            if t is not None:
                return t
            group = self._route_payload.get(frame.arbitration_id)
            if group is None:
                return None
            first, by_motor = group
            m = first.codec.reply_motor_id(frame)
            return None if m is None else by_motor.get(m)
        for t in self._order:
            if t.codec.reply_motor_id(frame) == t.motor_id:
                return t
        return None

    def _drain(self, pending: set[int] | None) -> None:
        if self.receive == "poll" or self.receive == "select":
            recv, handle = self.can_bus.recv, self._handle
            try:
                msg = recv(timeout=0)
                while msg is not None:
                    handle(msg, pending)
                    msg = recv(timeout=0)
            except can.CanError as exc:     # from recv: _handle raises no CanError
                raise BusError(f"CAN receive failed on {self.can_bus.channel_info}: {exc}"
                               ) from exc
        else:
            if self._reader_error is not None:
                raise BusError(f"CAN receive failed on {self.can_bus.channel_info}: "
                               f"{self._reader_error}") from self._reader_error
            assert self._reader is not None
            q = self._reader.buffer
            while not q.empty():
                self._handle(q.get_nowait(), pending)

    async def _collect(self, pending: set[int], deadline_ns: int) -> None:
        """Take replies until every pending motor answered or the deadline passed."""
        self._drain(pending)
        if not pending:
            return
        if self._sync_collect:
            self._collect_now(pending, deadline_ns)
            return
        if self.receive == "poll":      # on a clock without advance_to
            await self.clock.sleep_until(deadline_ns)
            self._drain(pending)
            return
        assert self._reader is not None
        q = self._reader.buffer
        if self.receive == "loop" and self.reply_spin_ns > 0:
            # busy-poll the socket for a while instead of sleeping in epoll: no wake-up
            # latency for replies that come soon (costs CPU; the loop thread owns the bus)
            end = min(deadline_ns, self.clock.now_ns() + self.reply_spin_ns)
            while pending and self.clock.now_ns() < end:
                self._on_readable()
                self._drain(pending)
        while pending:
            remaining_ns = deadline_ns - self.clock.now_ns()
            if remaining_ns <= 0:
                break
            try:
                async with asyncio.timeout(remaining_ns * 1e-9):
                    msg = await q.get()
            except TimeoutError:
                break
            self._handle(msg, pending)
            self._drain(pending)
        if pending and self.receive == "loop":
            # a last look at the descriptor: replies waiting there when the loop got the CPU
            # back after the deadline are this exchange's, not misses
            self._on_readable()
            self._drain(pending)

    def _collect_now(self, pending: set[int], deadline_ns: int) -> None:
        """:meth:`_collect` without the event loop: receive "poll" on a clock with
        ``advance_to`` (a VirtualClock: the firmware answers in its hooks) and "select"."""
        self._drain(pending)
        if not pending:
            return
        if self.receive == "select":
            self._select_replies(pending, deadline_ns)
            return
        self.clock.advance_to(deadline_ns)  # type: ignore[attr-defined]
        self._drain(pending)

    def _select_replies(self, pending: set[int], deadline_ns: int) -> None:
        """receive "select": wait on the bus's descriptor until every pending motor answered
        or the deadline passed (blocking this thread, not the other processes)."""
        fd = self._reader_fd
        if fd < 0:
            fd = self._reader_fd = self.can_bus.fileno()
        now = self.clock.now_ns
        while pending:
            remaining_ns = deadline_ns - now()
            if remaining_ns <= 0:
                break
            try:
                select.select((fd,), (), (), remaining_ns * 1e-9)
            except OSError as exc:
                raise BusError(f"CAN receive failed on {self.can_bus.channel_info}: {exc}"
                               ) from exc
            self._drain(pending)

    def _on_readable(self) -> None:
        """receive "loop": everything the bus has now into the reader's queue."""
        assert self._reader is not None
        try:
            while (msg := self.can_bus.recv(timeout=0)) is not None:
                self._reader.buffer.put_nowait(msg)
        except (can.CanError, OSError) as exc:
            self._reader_error = exc
            asyncio.get_running_loop().remove_reader(self._reader_fd)
            self._reader.buffer.put_nowait(can.Message(is_error_frame=True))  # wake _collect

    def _ensure_receiver(self) -> None:
        if self.receive == "loop" and self._reader is None:
            self._reader = can.AsyncBufferedReader()
            self._reader_fd = self.can_bus.fileno()
            asyncio.get_running_loop().add_reader(self._reader_fd, self._on_readable)
        if self.receive == "notify" and self._notifier is None:
            self._reader = can.AsyncBufferedReader()
            self._notifier = can.Notifier(self.can_bus, [self._reader], timeout=0.05,
                                          loop=asyncio.get_running_loop())

    # ---- the per-tick exchange -----------------------------------------------------------
    async def exchange(self, commands: Mapping[int, MotorCommand],
                       deadline_ns: int | None = None) -> dict[int, MotorState]:
        """Send all commands, await the replies until ``deadline_ns`` (default: now +
        ``reply_timeout_ns``), update states. Raises MotorFault (a failing bus too: motor 0,
        reason ``bus_off``, ``bus_send`` or ``bus_receive``).

        Commands to a disabled (faulted) motor are not sent: when a motor faults the bus sends
        it the exit frame, and the fault's ``healthy`` names the motors still commanded."""
        self._ensure_receiver()
        if self.disabled:
            commands = {m: c for m, c in commands.items() if m not in self.disabled}
        try:
            if self.pipeline:
                return self._exchange_pipelined(commands)
            if self._sync_collect:          # no await inside: no coroutine to build
                return self._exchange_now(commands, deadline_ns)
            return await self._exchange(commands, deadline_ns)
        except BusError as exc:
            raise self._bus_failure(exc) from exc

    async def _exchange(self, commands: Mapping[int, MotorCommand],
                        deadline_ns: int | None) -> dict[int, MotorState]:
        self._drain(None)  # replies that came after the last deadline: late, still data
        if deadline_ns is None:
            deadline_ns = self.clock.now_ns() + self.reply_timeout_ns
        pending = self._send_commands(commands)
        await self._collect(pending, deadline_ns)
        return self._exchanged(commands, pending)

    def _exchange_now(self, commands: Mapping[int, MotorCommand],
                      deadline_ns: int | None) -> dict[int, MotorState]:
        """:meth:`_exchange` where the replies are taken without awaiting (``_sync_collect``)."""
        self._drain(None)  # replies that came after the last deadline: late, still data
        if deadline_ns is None:
            deadline_ns = self.clock.now_ns() + self.reply_timeout_ns
        pending = self._send_commands(commands)
        self._collect_now(pending, deadline_ns)
        return self._exchanged(commands, pending)

    def _exchanged(self, commands: Mapping[int, MotorCommand],
                   pending: set[int]) -> dict[int, MotorState]:
        """After the replies: misses counted, faults raised, the states."""
        trackers = self.trackers
        for m in commands:
            t = trackers[m]
            missed = m in pending
            t.record_exchange(missed)
            if missed:
                t.on_miss()
        self.exchanges += 1
        self._check_faults(commands)
        return self.states

    def _send_commands(self, commands: Mapping[int, MotorCommand]) -> set[int]:
        pending: set[int] = set()
        now = self.clock.now_ns()
        trackers, what, send = self.trackers, self._what_command, self._send
        for m, cmd in commands.items():
            t = trackers.get(m)
            if t is None:
                raise MotorFault(f"no motor {m} on this bus (motors {sorted(self.trackers)})")
            try:
                frame = t.command_frame(cmd, now)
            except CodecError as exc:
                raise MotorFault(f"motor {m}: command {cmd} not encodable: {exc}", motor=m,
                                 reason="command") from exc
            send(frame, what[m], t)
            pending.add(m)
        return pending

    def _exchange_pipelined(self, commands: Mapping[int, MotorCommand]) -> dict[int, MotorState]:
        """Take the replies to the last exchange's commands, send these, return at once."""
        if self.receive == "loop":
            self._on_readable()            # what the socket holds now, not only what woke us
        sent_to = set(awaiting := self._awaiting - self.disabled)
        self._drain(awaiting)
        for m in sent_to:
            t = self.trackers[m]
            t.record_exchange(m in awaiting)
            if m in awaiting:
                t.on_miss()
        self._check_faults(awaiting | commands.keys())
        self._awaiting = self._send_commands(commands)
        self.exchanges += 1
        return self.states

    async def _settle(self) -> None:
        """pipeline: wait (up to ``reply_timeout_ns``) for the replies still due, so that they
        are not taken for the answers to the frames sent next (enter, exit)."""
        if self._awaiting:
            waiting, self._awaiting = self._awaiting, set()
            self._ensure_receiver()
            await self._collect(waiting, self.clock.now_ns() + self.reply_timeout_ns)

    def _check_faults(self, motor_ids: Iterable[int]) -> None:
        """Raise the first fault found; every faulted motor is disabled first (exit frame,
        no more commands), so the fault's ``healthy`` are the motors left to ramp down."""
        if self._bus_fault is not None:
            reason, message = self._bus_fault
            raise MotorFault(message, motor=0, reason=reason, t_ns=self.clock.now_ns())
        first: MotorFault | None = None
        disabled, trackers, fault_of = self.disabled, self.trackers, self._fault_of
        for m in motor_ids:
            if m in disabled:
                continue
            fault = fault_of(trackers[m])
            if fault is not None:
                self._disable(trackers[m])
                first = first or fault
        if first is not None:
            first.healthy = tuple(m for m in self.trackers if m not in self.disabled)
            raise first

    def _fault_of(self, t: MotorTracker) -> MotorFault | None:
        w, thermal, s = t.torque_watch, t.thermal, t.state
        if t.missed < self.max_missed and (w is None or not w.lost) and (
                thermal is None or not thermal.tripped) and (
                    not self.fault_on_error_code or s is None or not s.error_code):
            return None         # the tick's case: none of the checks below faults
        m, now = t.motor_id, self.clock.now_ns()
        if t.missed >= self.max_missed and t.missed >= t.miss_limit(self.max_missed):
            if t.torque_run >= t.missed:     # every one a reply whose torque is not the law's
                return MotorFault(f"motor {m} is not applying its torque: its last {t.missed} "
                                  "replies said a torque none of the commands in flight asks "
                                  "for (output off: over-temperature or a firmware fault its "
                                  "reply cannot report)", motor=m, reason="torque_loss",
                                  t_ns=now)
            return MotorFault(f"motor {m} missed {t.missed} consecutive replies "
                              f"(max_missed {self.max_missed}, {t.window_missed} of the "
                              f"last {WINDOW} exchanges missed)", motor=m, reason="missed",
                              t_ns=now)
        w = t.torque_watch
        if w is not None and w.lost:
            return MotorFault(f"motor {m} is not applying its torque: over the last "
                              f"{w.window * 1e3:.0f} ms it gave {w.lost_ratio:.0%} of the "
                              f"{w.lost_asked_nm:.2f} N m the MIT law asked for (output off: "
                              "over-temperature or a firmware fault its reply cannot report)",
                              motor=m, reason="torque_loss", t_ns=now)
        if t.thermal is not None and t.thermal.tripped:
            return MotorFault(f"motor {m} over its I2t budget (host thermal model, "
                              f"{t.thermal.integral:.0f} N m^2 s)", motor=m, reason="thermal",
                              t_ns=now)
        s = t.state
        if self.fault_on_error_code and s is not None and s.error_code:
            meaning = t.spec.profile.error_codes.get(s.error_code, "unknown")
            return MotorFault(f"motor {m} reports error code {s.error_code} ({meaning})",
                              motor=m, reason="error_code", t_ns=now)
        return None

    def _disable(self, t: MotorTracker) -> None:
        """A faulted motor: out of motor mode now (exit frame, not waited for), no more
        commands; its firmware watchdog covers an exit frame that does not arrive."""
        self.disabled.add(t.motor_id)
        self._awaiting.discard(t.motor_id)
        try:
            self._send(t.codec.encode_special(t.motor_id, "exit"),
                       f"exit to faulted motor {t.motor_id}", t)
        except BusError as exc:
            log.error("motor %d: exit frame after its fault not sent: %s", t.motor_id, exc)
        t.forget_commands(self.clock.now_ns())

    # ---- start-up and shutdown -----------------------------------------------------------
    async def _special_all(self, name: str, motors: Sequence[MotorTracker]) -> set[int]:
        """Send a special frame to each motor, wait the profile's delay; returns who answered."""
        if not motors:
            return set()
        await self._settle()
        pending = set()
        for t in motors:
            self._send(t.codec.encode_special(t.motor_id, name), f"{name} to motor {t.motor_id}",
                       t)
            t.forget_commands(self.clock.now_ns())
            pending.add(t.motor_id)
        delay_s = max(t.spec.profile.frames[name].delay_s for t in motors)
        deadline = self.clock.now_ns() + round(delay_s * 1e9)
        waiting = set(pending)
        await self._collect(waiting, deadline)
        await self.clock.sleep_until(deadline)  # the profile's spacing between mode frames
        self._drain(None)
        return pending - waiting

    async def start(self) -> dict[int, MotorState]:
        """Zero the motors that ask for it, then enter motor mode; returns the first states.

        Raises MotorFault if a motor does not answer ``enter`` after ``start_attempts``.
        """
        self._ensure_receiver()
        self._drain(None)
        to_zero = [t for t in self._order if t.spec.zero_on_start]
        fw_zero = [t for t in to_zero if "zero" in t.spec.profile.frames]
        await self._special_all("zero", fw_zero)  # silent while it zeroes: no answer expected
        for t in fw_zero:
            t.reset_unwrap()
        todo = list(self._order)
        for _ in range(self.start_attempts):
            answered = await self._special_all("enter", todo)
            todo = [t for t in todo if t.motor_id not in answered]
            if not todo:
                break
        self.started = True
        if todo:
            raise MotorFault(f"motors {[t.motor_id for t in todo]} did not answer 'enter' "
                             f"after {self.start_attempts} attempts")
        for t in to_zero:
            if t not in fw_zero:
                t.zero_here()
        self._check_faults([t.motor_id for t in self._order])
        return self.states

    async def stop(self) -> None:
        """Exit motor mode on every motor, even after errors. Raises the first BusError only
        after trying them all."""
        first: BusError | None = None
        self._stopping = True
        try:
            await self._settle()
        except BusError as exc:
            first = exc
        self.exit_unconfirmed = {t.motor_id for t in self._order}
        todo = list(self._order)
        for _ in range(self.start_attempts):     # unanswered exits are sent again
            sent = []
            for t in todo:
                try:
                    self._send(t.codec.encode_special(t.motor_id, "exit"),
                               f"exit to {t.motor_id}", t)
                    t.forget_commands(self.clock.now_ns())
                    sent.append(t)
                except BusError as exc:
                    first = first or exc
            if not sent:
                break
            try:
                delay_s = max(t.spec.profile.frames["exit"].delay_s for t in sent)
                waiting = {t.motor_id for t in sent}
                self._ensure_receiver()
                await self._collect(waiting, self.clock.now_ns() + round(delay_s * 1e9))
            except BusError as exc:
                first = first or exc
                break
            # a motor whose firmware answers the exit frame and did is known out of motor
            # mode; one that answers no special frame is taken at its send
            for t in sent:
                if t.motor_id not in waiting or not t.spec.profile.every_frame_answered:
                    self.exit_unconfirmed.discard(t.motor_id)
            todo = [t for t in sent if t.motor_id in self.exit_unconfirmed]
            if not todo:
                break
        self.started = False
        if first is not None:
            raise first

    async def close(self) -> None:
        """Stop the receiver and, if this object opened the CAN bus, shut it down."""
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._reader_fd >= 0:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._reader_fd)
            self._reader_fd = -1
        if self._owns_bus:
            self.can_bus.shutdown()

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.stop()
        finally:
            await self.close()
