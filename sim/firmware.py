"""Emulated motor firmware: a real peer on a python-can bus that answers as the motors would.

For each motor it decodes command frames with the motor's profile (the same data the daemon's
codec uses), runs the firmware's behaviour and replies with the profile's reply layout:

- motor-mode state machine (off / on); special frames enter, exit, zero (zeroing makes the
  motor silent for the profile's ``silence_s``); every frame answered if the profile says so;
- the MIT law ``kp*(p - q) + kd*(v - dq) + t_ff`` on the encoder-quantized position, clamped
  to the profile's torque limit, zero when out of motor mode, limp, faulted or dead;
- the firmware watchdog: in motor mode with no command for ``watchdog.timeout_s`` (or the
  command's own duration on torque protocols) the command is zeroed: the motor goes limp;
- winding temperature and the over-temperature error on profiles with a thermal model;
- seeded fault injection (:mod:`tiltd_sim.faults`).

The commanded output-shaft torque drives a :class:`~tiltd_sim.loads.Load` in fixed steps.
Two ways to run: **lockstep** (``advance_to(t_ns)``, called from a VirtualClock advance hook:
frames that arrived are handled at the current sim time, then physics steps to ``t_ns``;
deterministic for a seed, as fast as the CPU allows) or **wall-clock** (``start()``: its own
thread, blocking on the bus and stepping physics on ``time.monotonic_ns``; ``serve()``: the
same loop in the calling thread, as the simulator process runs it).
"""

from __future__ import annotations

import heapq
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import can

from tiltd.errors import CodecError, ConfigError
from tiltd.motor.codec import (
    FirmwareCommand,
    Frame,
    MotorCodec,
    MotorCommand,
    MotorReply,
    codec_for,
)
from tiltd.motor.mit import mit_torque_clamped
from tiltd.motor.profiles import FirmwareProfile
from tiltd_sim.faults import FaultConfig, FaultInjector
from tiltd_sim.loads import Load
from tiltd_sim.motor_model import quantize_encoder, step_temperature, wrap_position
from tiltd_sim.wire import CanWire

log = logging.getLogger(__name__)

STEP_GUARD_NS = 150_000    # serve(): no physics step starts while a reply is due this soon


@dataclass(slots=True)
class MotorFirmwareState:
    """One emulated motor's firmware state (read it in tests; the firmware owns it)."""

    motor_id: int
    profile: FirmwareProfile
    codec: MotorCodec
    motor_mode: bool = False
    command: MotorCommand = field(default_factory=MotorCommand)
    last_command_ns: int = 0
    timeout_ns: int = 0
    limp: bool = False
    zero_offset_rad: float = 0.0
    silent_until_ns: int = 0
    temperature_c: float = 25.0
    error_code: int = 0
    tau_nm: float = 0.0
    frames_received: int = 0
    frames_malformed: int = 0
    replies_sent: int = 0
    watchdog_trips: int = 0


class EmulatedMotors:
    """The firmware of several motors on one python-can bus, driving one load."""

    def __init__(self, bus: can.BusABC, profiles: Mapping[int, FirmwareProfile], load: Load,
                 faults: FaultConfig | None = None, seed: int = 0, dt_s: float = 0.001,
                 start_ns: int = 0) -> None:
        if set(profiles) - set(load.motor_ids):
            raise ConfigError("EmulatedMotors", "profiles",
                              f"load drives {load.motor_ids}, profiles name {sorted(profiles)}")
        self.bus = bus
        self.load = load
        self.dt_s = dt_s
        self._dt_ns = round(dt_s * 1e9)
        self.t_ns = start_ns
        self.faults = FaultInjector(faults, seed)
        self.schedule: object | None = None   # tiltd_sim.faults.FaultSchedule, when configured
        self.motors: dict[int, MotorFirmwareState] = {}
        self._by_id: dict[int, int] = {}
        for m, prof in profiles.items():
            st = MotorFirmwareState(m, prof, codec_for(prof))
            if prof.thermal is not None:
                st.temperature_c = prof.thermal.ambient_c
            self.motors[m] = st
            self._by_id[prof.ids.command_id(m)] = m
        # (due_ns, seq, frame, extended, on_wire): on_wire False = ready, waits for the bus
        self._pending: list[tuple[int, int, Frame, bool, bool]] = []
        self.wire: CanWire | None = None      # paced serving: replies after their wire time
        self._arrived_ns = 0                  # the frame being handled: its end on the wire
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # ---- configuration -------------------------------------------------------------------
    def set_faults(self, faults: FaultConfig | None) -> None:
        """Change the faults from now on (the generator keeps its state: still deterministic)."""
        self.faults.config = faults or FaultConfig()

    def motor(self, motor_id: int) -> MotorFirmwareState:
        return self.motors[motor_id]

    # ---- frames --------------------------------------------------------------------------
    def handle_message(self, msg: can.Message) -> None:
        """Handle one received frame at the current sim time (ignores frames of others)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        if self.wire is not None:       # every frame holds the bus, whoever it is for
            self._arrived_ns = self.wire.transmit(round(msg.timestamp * 1e9), msg.dlc,
                                                  msg.is_extended_id)
        m = self._by_id.get(msg.arbitration_id)
        if m is None:
            return
        st = self.motors[m]
        if self.faults.is_dead(m) or self.t_ns < st.silent_until_ns:
            return
        st.frames_received += 1
        if self.faults.drop_command(m):
            return
        try:
            cmd = st.codec.decode_command(Frame(msg.arbitration_id, bytes(msg.data)))
        except CodecError:
            st.frames_malformed += 1  # real firmware ignores what it cannot parse
            return
        self._apply(st, cmd)
        answers = st.profile.every_frame_answered or cmd.kind == "command"
        if answers and self.t_ns >= st.silent_until_ns:  # zeroing starts its silence at once
            self._reply(st, cmd.opcode or 0)

    def _apply(self, st: MotorFirmwareState, cmd: FirmwareCommand) -> None:
        prof = st.profile
        if cmd.kind == "enter":
            st.motor_mode, st.command, st.limp = True, MotorCommand(), False
            st.last_command_ns = self.t_ns
            st.timeout_ns = round(prof.watchdog.timeout_s * 1e9)
        elif cmd.kind == "exit":
            st.motor_mode, st.command = False, MotorCommand()
            if prof.thermal is None or st.temperature_c < prof.thermal.limit_c:
                st.error_code = 0
        elif cmd.kind == "zero":
            q, _ = self.load.joint_state(st.motor_id)
            st.zero_offset_rad = quantize_encoder(q, prof.mechanics)
            frame = prof.frames["zero"]
            st.silent_until_ns = self.t_ns + round(frame.silence_s * 1e9)
        elif st.motor_mode and cmd.command is not None:
            st.command, st.limp, st.last_command_ns = cmd.command, False, self.t_ns
            timeout_s = cmd.duration_s if cmd.duration_s is not None else prof.watchdog.timeout_s
            st.timeout_ns = round(timeout_s * 1e9)

    def _encoder_rad(self, st: MotorFirmwareState) -> float:
        q, _ = self.load.joint_state(st.motor_id)
        return quantize_encoder(q, st.profile.mechanics) - st.zero_offset_rad

    def measured_position_rad(self, st: MotorFirmwareState) -> float:
        """What the firmware reports as position: encoder counts minus zero, wrapped."""
        p = self._encoder_rad(st)
        if st.profile.position_wrap:
            p = wrap_position(p, *st.profile.range_of("p_rad"))
        return p

    def _reply(self, st: MotorFirmwareState, opcode: int) -> None:
        _, dq = self.load.joint_state(st.motor_id)
        temp = st.temperature_c if st.profile.thermal is not None else None
        reply = MotorReply(st.motor_id, self.measured_position_rad(st), dq, st.tau_nm, temp,
                           self._error_code(st))
        frame = st.codec.encode_reply(st.motor_id, reply, opcode)
        fate = self.faults.reply_fate(st.motor_id)
        if fate.drop:
            return
        if fate.corrupt:
            frame = Frame(frame.arbitration_id, self.faults.corrupt(frame.data))
        ext = st.profile.ids.extended
        st.replies_sent += 1
        if self.wire is not None:       # ready after the firmware's latency, then the bus
            self._seq += 1
            ready = self._arrived_ns + round((st.profile.reply_latency_s + fate.delay_s) * 1e9)
            heapq.heappush(self._pending, (ready, self._seq, frame, ext, False))
        elif fate.delay_s > 0:
            self._seq += 1
            heapq.heappush(self._pending,
                           (self.t_ns + round(fate.delay_s * 1e9), self._seq, frame, ext, True))
        else:
            self._send(frame, ext)

    def _send(self, frame: Frame, extended: bool) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                      is_extended_id=extended))
        except can.CanError as exc:  # a peer's bus trouble is not the firmware's crash
            log.warning("emulated firmware could not send: %s", exc)

    def _send_due(self, t_ns: int) -> None:
        while self._pending and self._pending[0][0] <= t_ns:
            due, seq, frame, ext, on_wire = heapq.heappop(self._pending)
            if not on_wire and self.wire is not None:   # ready: on the bus when it is free
                end = self.wire.transmit(due, len(frame.data), ext)
                heapq.heappush(self._pending, (end, seq, frame, ext, True))
                continue
            self._send(frame, ext)

    def _error_code(self, st: MotorFirmwareState) -> int:
        forced = self.faults.forced_error(st.motor_id)
        return forced if forced is not None else st.error_code

    # ---- physics -------------------------------------------------------------------------
    def _torque(self, st: MotorFirmwareState) -> float:
        """The firmware's output torque for this step (MIT law, clamped)."""
        if not st.motor_mode or st.limp or self._error_code(st) or self.faults.is_dead(
                st.motor_id):
            return 0.0
        if self.t_ns - st.last_command_ns > st.timeout_ns \
                and st.profile.watchdog.behaviour == "limp":
            st.limp, st.command = True, MotorCommand()
            st.watchdog_trips += 1
            return 0.0
        _, dq = self.load.joint_state(st.motor_id)
        q = self._encoder_rad(st)  # the firmware's own multi-turn position, not the wrapped one
        return mit_torque_clamped(st.command, q, dq, st.profile.torque_limit_nm)

    def step(self) -> None:
        """One physics step of ``dt_s``: torques, load, temperatures."""
        taus = {}
        for m, st in self.motors.items():
            st.tau_nm = self._torque(st)
            taus[m] = st.tau_nm
        self.load.step(taus, self.dt_s)
        self.t_ns += self._dt_ns
        for st in self.motors.values():
            th = st.profile.thermal
            if th is None:
                continue
            st.temperature_c = step_temperature(st.temperature_c, st.tau_nm,
                                                st.profile.mechanics, th, self.dt_s)
            if st.temperature_c > th.limit_c:
                st.error_code = th.error_code

    def poll(self) -> int:
        """Handle every frame waiting on the bus now (non-blocking). Returns how many."""
        n = 0
        while (msg := self.bus.recv(timeout=0)) is not None:
            self.handle_message(msg)
            n += 1
        return n

    def advance_to(self, t_ns: int) -> None:
        """Lockstep: handle arrived frames at the current time, then step physics to t_ns."""
        self.poll()
        self._send_due(self.t_ns)
        while self.t_ns + self._dt_ns <= t_ns:
            self.step()
            self._send_due(self.t_ns)

    # ---- wall-clock pacing ---------------------------------------------------------------
    def start(self, time_ns: Callable[[], int] = time.monotonic_ns) -> None:
        """Serve from a thread, pacing physics to ``time_ns`` (monotonic wall clock)."""
        if self._thread is not None:
            raise RuntimeError("already running")
        self._stop.clear()
        self.t_ns = time_ns()
        self._thread = threading.Thread(target=self._run, args=(time_ns,),
                                        name="tiltd-sim-firmware", daemon=True)
        self._thread.start()

    def _run(self, time_ns: Callable[[], int], lag_ns: int = 0) -> None:
        max_catch_up = 50  # steps; beyond that, drop time rather than spiral
        while not self._stop.is_set():
            next_ns = self.t_ns + self._dt_ns + lag_ns
            if self._pending:
                next_ns = min(next_ns, self._pending[0][0])
            wait_s = max(0.0, (next_ns - time_ns()) * 1e-9)
            msg = self.bus.recv(timeout=min(wait_s, 0.05))
            if msg is not None:
                self.handle_message(msg)
                self.poll()  # a tick's other frames, before a physics step delays them
            now = time_ns()
            steps = 0
            while self.t_ns + self._dt_ns <= now and steps < max_catch_up:
                self.step()
                steps += 1
                self.poll()  # catching up (CPU starved): frames still answered between steps
            if self.t_ns + self._dt_ns <= now:
                self.t_ns = now  # fell far behind (CPU starved): skip time, do not spiral
            self._send_due(now)

    def serve(self, time_ns: Callable[[], int] = time.monotonic_ns,
              hook: Callable[[int], None] | None = None) -> None:
        """Serve in the calling thread, paced to ``time_ns``, until :meth:`stop` or the bus
        raises (the simulator process's main loop, ``tiltd_sim.serve.serve_process``).

        ``hook(now_ns)`` runs first on every pass (the fault schedule). With :attr:`wire`
        set, each reply leaves when the model says (its command's end on the wire plus the
        profile's ``reply_latency_s``, then its own frame once the bus is free) and frames
        carry their send time in ``Message.timestamp`` (monotonic seconds); without it,
        replies go at once. A physics step is due when its time has passed; it waits while a
        reply is due within :data:`STEP_GUARD_NS` (so a step never delays a reply), at most
        one step; a frame that waited first gets the steps due before it was sent."""
        self._stop.clear()
        self.t_ns = time_ns()
        dt = self._dt_ns
        max_catch_up = 50          # steps; beyond that, drop time rather than spiral
        pending = self._pending
        while not self._stop.is_set():
            now = time_ns()
            if hook is not None:
                hook(now)
            self._send_due(now)
            step_at = self.t_ns + dt
            if step_at <= now and pending and pending[0][0] - now < STEP_GUARD_NS:
                step_at += dt          # a reply first; the step at most one step later
            if step_at <= now:
                steps = 0
                while self.t_ns + dt <= now and steps < max_catch_up:
                    self.step()
                    steps += 1
                    self.poll()        # frames still handled between catch-up steps
                    self._send_due(time_ns())
                if self.t_ns + dt <= now:
                    self.t_ns = now    # fell far behind (CPU starved): skip time
                continue
            next_ns = min(step_at, pending[0][0]) if pending else step_at
            wait_s = (next_ns - time_ns()) * 1e-9
            msg = self.bus.recv(timeout=min(wait_s, 0.05) if wait_s > 0 else 0)
            while msg is not None:     # this frame, then the tick's other frames
                self._take_at_send_time(msg, max_catch_up)
                msg = self.bus.recv(timeout=0)

    def _take_at_send_time(self, msg: can.Message, max_steps: int) -> None:
        """Step physics up to the frame's send time (``Message.timestamp``, monotonic s),
        then handle it: a frame that waited (this process was not running) is answered with
        the state it would have met, later, instead of a state older than itself."""
        if self.wire is not None:
            sent_ns = round(msg.timestamp * 1e9)
            steps = 0
            while self.t_ns + self._dt_ns <= sent_ns and steps < max_steps:
                self.step()
                steps += 1
        self.handle_message(msg)

    def stop(self) -> None:
        """Stop the wall-clock thread (if running)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None
