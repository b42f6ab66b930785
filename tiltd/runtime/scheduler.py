"""The control loop: one task ticking on absolute deadlines at ``control.rate_hz``.

Each tick: wake at the deadline (``tiltd.runtime.wake`` on wall time, ``Clock.sleep_until`` on
virtual time), the command sources (an operator's command from teleop's ring), one pure
controller step on the replies of the previous tick's exchange, one batched motor exchange
that sends the commands just decided and takes their replies (the next tick steps on them),
hand-off of a :class:`TickRecord` to every sink (non-blocking callables: the recorder's and
teleop's adapters). Nothing on the tick awaits anything but the wake and the exchange. An
operator's command read at a wake is on the wire in that tick; the replies the step uses are
one period old. In the period before the first tick one exchange of zero commands gives the
first step its replies.

Timing policy: a tick whose work ends after the next deadline is an *overrun*. The next tick
then runs at once, but a stall longer than a period drops the missed grid slots (counted as
``skipped_ticks``): late ticks are never caught up in a burst. More than
``max_consecutive_overruns`` missed periods in a row (an overrun counts one, plus the slots a
stall dropped: a 157 ms stall is 157 in a row) latch a *protective stop*: the loop holds the
motors where they are (hold controller) until :meth:`ControlLoop.clear_protective_stop`.

Stale commands: a tick's commands are decided on the replies of the previous tick's exchange.
When more than ``stale_command_ns`` passed since that exchange (the motors' firmware watchdog:
they have gone limp and moved), those commands are stale: applied at where the motors are now
they can ask for far more than the controller's torque bound (a lift reference re-applied a
fraction of a radian from where the limp palm fell). That exchange and the next send zero
commands instead (the motors stay limp for two more periods): the replies the first one takes
may still be from before the gap (late answers to the last commands, or, with ``can.pipeline``,
the answers to them by design), those the second takes answer a command sent after it, so the
controller's next command is decided on where the motors are now. The event
``stale_commands`` says how long the gap was.

:meth:`ControlLoop.request_stop` starts the controlled stop: stiffness, damping and torque
ramp to zero over ``stop_ramp_s`` (damping kept so the motors come to rest), then one zero
command, then :meth:`ControlLoop.run` returns. Exiting motor mode is the daemon's job.

A motor fault from the exchange (:class:`~tiltd.errors.MotorFault`) whose ``healthy`` motors
are still commanded (the bus disabled the faulted one) starts the same controlled stop for
them, with the event ``motor_fault``; the fault is kept as :attr:`ControlLoop.fault` and the
run ends when the ramp does. A fault that leaves no motor to command ends the loop at once.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

from tiltd.errors import MotorFault
from tiltd.motor.clock import Clock
from tiltd.motor.codec.types import MotorCommand
from tiltd.runtime.controller import (
    ZERO_COMMAND,
    HoldOutputs,
    HoldState,
    hold_commands,
    hold_state_from,
    ramp_commands,
)
from tiltd.runtime.slack import SlackGate
from tiltd.runtime.stats import LoopStats
from tiltd.runtime.wake import Waker

log = logging.getLogger(__name__)

Exchange = Callable[[Mapping[int, MotorCommand], int], Awaitable[Mapping[int, Any]]]

# Loop modes (also the phase shown in STATUS= while the controller has not said otherwise).
STARTING = "starting"
RUNNING = "running"
PROTECTIVE_STOP = "protective_stop"
STOPPING = "stopping"
STOPPED = "stopped"

STEADY_TICKS = 100          # consecutive good ticks before the loop counts as steady
STALE_COMMANDS = "stale_commands"   # the event: decided commands replaced by zero ones
STALE_ZERO_EXCHANGES = 2            # exchanges that send zero after a gap (see above)
_GC_SLACK_NS = 300_000      # run a young-generation collection only with this much slack


def _no_excluded() -> int:
    return 0


@dataclass(frozen=True, slots=True, init=False)
class TickRecord:
    """What the sinks get once per tick. References only: sinks convert off the tick."""

    tick: int
    deadline_ns: int
    wake_ns: int
    motors: Mapping[int, Any]               # motor id -> MotorState from this tick's exchange
    sent: Mapping[int, MotorCommand]        # the commands this tick's exchange sent
    commands: Mapping[int, MotorCommand]    # the commands this tick decided (``sent`` but
    #                                         where a stale gap sent zero commands instead)
    inputs: Any
    outputs: Any
    mode: str

    def __init__(self, tick: int, deadline_ns: int, wake_ns: int, motors: Mapping[int, Any],
                 sent: Mapping[int, MotorCommand], commands: Mapping[int, MotorCommand],
                 inputs: Any, outputs: Any, mode: str) -> None:
        # one per tick: each field stored through its slot descriptor (the generated frozen
        # __init__ goes through object.__setattr__, about twice the cost)
        s = _record_set
        s[0](self, tick)
        s[1](self, deadline_ns)
        s[2](self, wake_ns)
        s[3](self, motors)
        s[4](self, sent)
        s[5](self, commands)
        s[6](self, inputs)
        s[7](self, outputs)
        s[8](self, mode)

    @property
    def lateness_ns(self) -> int:
        return self.wake_ns - self.deadline_ns


_record_set = tuple(TickRecord.__dict__[n].__set__ for n in (
    "tick", "deadline_ns", "wake_ns", "motors", "sent", "commands", "inputs", "outputs", "mode"))

Sink = Callable[[TickRecord], None]


@dataclass(frozen=True, slots=True)
class LoopEvent:
    t_ns: int
    kind: str           # "protective_stop", "protective_stop_cleared", "stopping", "stopped"
    detail: str


class ControlLoop:
    """The 1 kHz loop. Build it, then ``await run()``; other tasks call the public methods."""

    def __init__(
        self,
        *,
        clock: Clock,
        exchange: Exchange,
        controller: Any,
        motor_ids: tuple[int, ...],
        rate_hz: int,
        reply_timeout_ns: int,
        max_consecutive_overruns: int,
        waker: Waker | None = None,
        hold_kp: float = 100.0,
        hold_kd: float = 2.4,
        stop_ramp_s: float = 0.5,
        gc_in_slack: bool = False,
        sinks: tuple[Sink, ...] = (),
        sources: tuple[Callable[[], None], ...] = (),
        event_sink: Callable[[LoopEvent], None] | None = None,
        slack_gate: SlackGate | None = None,
        stale_command_ns: int = 0,
        cpu_excluded: Callable[[], int] | None = None,
        measure_cpu: bool = True,
    ) -> None:
        self.clock = clock
        self._exchange = exchange
        self.controller = controller
        self.motor_ids = motor_ids
        self.period_ns = round(1e9 / rate_hz)
        self.reply_timeout_ns = reply_timeout_ns
        self.max_consecutive_overruns = max_consecutive_overruns
        self._waker = waker
        self.hold_kp, self.hold_kd = hold_kp, hold_kd
        self.stop_ramp_ns = round(stop_ramp_s * 1e9)
        self._gc_in_slack = gc_in_slack
        self._sinks: list[Sink] = list(sinks)
        # called on each tick after the exchange, just before the controller's step: a
        # source that hands over an operator command (submit_command) has it in this step
        self._sources: tuple[Callable[[], None], ...] = tuple(sources)
        self._event_sink = event_sink
        self.slack_gate = slack_gate          # helper threads do their Python in the slack
        self.stale_command_ns = stale_command_ns    # 0: never replace the decided commands
        # cumulative thread CPU ns of work on this thread that is not the core's (the
        # simulator's hooks, tiltd.runtime.budget.CpuExcluder): left out of tick_cpu
        self._cpu_excluded = cpu_excluded
        # tick_cpu: four thread-CPU clock reads a tick (about 2 us each on this VM: a
        # system call); the daemon measures on virtual time only, where it is deterministic
        self._measure_cpu = measure_cpu
        self.stats = LoopStats(rate_hz=rate_hz)
        self.mode = STARTING
        self.phase = STARTING
        self.last_tick_mono_ns = 0            # wall-clock monotonic time of the last tick
        self.steady = asyncio.Event()
        self._good_ticks = 0
        self._consecutive_overruns = 0
        self._pending_command: Any | None = None
        self._stop_requested_ns: int | None = None
        self._protect_state: HoldState | None = None
        self.events: list[LoopEvent] = []
        self.last_motors: Mapping[int, Any] = {}
        self.last_sent: Mapping[int, MotorCommand] = {}
        self._ramp_base: dict[int, MotorCommand] | None = None
        self.fault: MotorFault | None = None     # the first motor fault the loop rode out

    # ---------------------------------------------------------------- control from other tasks

    def add_sink(self, sink: Sink) -> None:
        self._sinks.append(sink)

    def submit_command(self, command: Any) -> None:
        """Hand an operator command to the controller's next step (latest one wins)."""
        self._pending_command = command

    def request_stop(self, reason: str = "requested") -> None:
        """Begin the controlled stop (idempotent)."""
        if self._stop_requested_ns is None:
            self._stop_requested_ns = self.clock.now_ns()
            self._event(STOPPING, reason)

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested_ns is not None

    def protective_stop(self, reason: str) -> None:
        """Latch a protective stop: hold the motors where they are now."""
        if self._protect_state is None and self.last_motors:
            self._protect_state = hold_state_from(self.last_motors)
            self._event("protective_stop", reason)
            log.warning("protective stop: %s", reason)

    def clear_protective_stop(self) -> bool:
        """Release a protective stop; False if none was latched."""
        if self._protect_state is None:
            return False
        self._protect_state = None
        self._consecutive_overruns = 0
        self._event("protective_stop_cleared", "cleared")
        return True

    @property
    def protective(self) -> bool:
        return self._protect_state is not None

    def _event(self, kind: str, detail: str) -> None:
        ev = LoopEvent(self.clock.now_ns(), kind, detail)
        self.events.append(ev)
        if self._event_sink is not None:
            self._event_sink(ev)

    # ---------------------------------------------------------------- the loop

    async def _wait(self, deadline_ns: int) -> None:
        if self._waker is None:
            await self.clock.sleep_until(deadline_ns)
        else:
            await self._waker.wait_until(deadline_ns)

    async def run(self, duration_s: float | None = None) -> None:
        """Tick until the controlled stop completes (``duration_s``: request it after that)."""
        clock, period = self.clock, self.period_ns
        stats = self.stats
        controller = self.controller
        exchange = self._exchange
        now = clock.now_ns
        mono = time.monotonic_ns
        measure = self._measure_cpu
        cpu = time.thread_time_ns if measure else _no_excluded
        excluded = self._cpu_excluded or _no_excluded
        zero: Mapping[int, MotorCommand] = {i: ZERO_COMMAND for i in self.motor_ids}
        sent: Mapping[int, MotorCommand] = zero
        state: Any = None
        stale_ns = self.stale_command_ns
        zero_left = 0
        gate = self.slack_gate
        stats.start()
        self.mode = RUNNING
        if gate is not None:
            gate.shut()
        try:
            # the first step's replies: one exchange of zero commands in the period before
            # the first tick (the tick grid starts where the run starts, not after it)
            start = last_exchange = now()
            stop_at = None if duration_s is None else start + round(duration_s * 1e9)
            deadline = start + period
            try:
                motors = await exchange(zero, start + self.reply_timeout_ns)
            except MotorFault as exc:
                motors = self._on_motor_fault(exc)
            self.last_motors, self.last_sent = motors, zero
            while True:
                await self._wait(deadline)
                wake = now()
                cpu0, excl0 = cpu(), excluded()
                self.last_tick_mono_ns = mono()
                stats.lateness.add(wake - deadline)

                for source in self._sources:
                    source()
                command, self._pending_command = self._pending_command, None
                inputs = controller.make_inputs(wake, motors, command)
                if state is None:
                    state = controller.initial_state(inputs)
                state, outputs = controller.step(state, inputs)
                cpu_step = cpu()
                self.phase = outputs.phase
                commands: Mapping[int, MotorCommand] = outputs.commands

                if stop_at is not None and wake >= stop_at:
                    self.request_stop("duration elapsed")
                if self._stop_requested_ns is not None:
                    self.mode = STOPPING
                    left = 1.0 - (wake - self._stop_requested_ns) / self.stop_ramp_ns
                    if left <= 0.0:
                        commands = zero
                    else:
                        if self._ramp_base is None:
                            self._ramp_base = dict(sent)
                        commands = ramp_commands(self._ramp_base, left, self.hold_kd)
                elif self._protect_state is not None:
                    self.mode = PROTECTIVE_STOP
                    commands = hold_commands(self._protect_state, self.hold_kp, self.hold_kd)
                    outputs = HoldOutputs(commands, PROTECTIVE_STOP)
                else:
                    self.mode = RUNNING

                sent = commands
                t_send = now()
                if stale_ns and t_send - last_exchange > stale_ns:
                    stats.stale_exchanges += 1
                    zero_left = STALE_ZERO_EXCHANGES
                    self._event(STALE_COMMANDS, f"{(t_send - last_exchange) / 1e6:.1f} ms since "
                                f"the last exchange: zero commands for {zero_left} exchanges, "
                                "then commands decided on fresh replies")
                if zero_left:
                    zero_left -= 1
                    sent = zero
                last_exchange = t_send
                try:
                    motors = await exchange(sent, t_send + self.reply_timeout_ns)
                except MotorFault as exc:
                    motors = self._on_motor_fault(exc)
                t_ex = now()
                cpu_ex, excl_ex = cpu(), excluded()
                stats.exchange.add(t_ex - t_send)
                self.last_motors = motors
                self.last_sent = sent

                record = TickRecord(stats.ticks, deadline, wake, motors, sent, commands,
                                    inputs, outputs, self.mode)
                for sink in self._sinks:
                    sink(record)
                end = now()
                if measure:
                    cpu_end, excl_end = cpu(), excluded()
                    stats.add_tick_cpu(self.phase, cpu_end - cpu0 - (excl_end - excl0))
                    stats.add_tick_cpu_parts(cpu_ex - cpu_step - (excl_ex - excl0),
                                             cpu_step - cpu0,
                                             cpu_end - cpu_ex - (excl_end - excl_ex))
                stats.compute.add(end - wake - (t_ex - t_send))
                stats.tick.add(end - wake)
                stats.ticks += 1

                if self._stop_requested_ns is not None and commands and all(
                    c is ZERO_COMMAND for c in commands.values()
                ):
                    break          # the zero command has gone out: hand back to the daemon

                deadline += period
                missed = (end - deadline) // period if end >= deadline else 0
                self._account(end, deadline, missed)
                if missed:
                    stats.skipped_ticks += missed
                    deadline += missed * period
                elif end < deadline:
                    if self._gc_in_slack and deadline - end > _GC_SLACK_NS:
                        self._collect(stats.ticks)
                    if gate is not None:
                        gate.open_until(deadline)   # WallClock: CLOCK_MONOTONIC ns
        except BaseException:
            # a failing run (MotorFault): the gate stays shut for the daemon's exit frames;
            # the daemon releases it once they are sent (a helper still gets one message in
            # after SlackGate's timeout meanwhile)
            gate = None
            raise
        finally:
            if gate is not None:
                gate.release()
            stats.finish()
            self.mode = STOPPED
            self._event(STOPPED, f"after {stats.ticks} ticks")

    def _on_motor_fault(self, exc: MotorFault) -> Mapping[int, Any]:
        """The controlled stop of the motors still commanded (``exc.healthy``), with the event
        ``motor_fault``; with none, the fault is raised on (the daemon sends the exit frames,
        then the event)."""
        if not exc.healthy:
            raise exc
        self._event("motor_fault", f"motor={exc.motor} reason={exc.reason or 'fault'} "
                                   f"tick={self.stats.ticks}: {exc}")
        if self.fault is None:
            self.fault = exc
        self.request_stop(f"motor fault: motor {exc.motor} ({exc.reason}); motors "
                          f"{list(exc.healthy)} ramped down")
        return self.last_motors

    def _account(self, end_ns: int, next_deadline_ns: int, missed: int) -> None:
        stats = self.stats
        if end_ns > next_deadline_ns:
            stats.overruns += 1
            self._consecutive_overruns += 1 + missed     # the slots a stall dropped count too
            self._good_ticks = 0
            stats.max_consecutive_overruns = max(stats.max_consecutive_overruns, self._consecutive_overruns)
            if self._consecutive_overruns > self.max_consecutive_overruns:
                self.protective_stop(f"{self._consecutive_overruns} missed periods in a row "
                                     "(overruns and the slots a stall dropped)")
        else:
            self._consecutive_overruns = 0
            self._good_ticks += 1
            if self._good_ticks >= STEADY_TICKS and not self.steady.is_set():
                self.steady.set()

    def _collect(self, tick: int) -> None:
        # Young collections in the slack after the tick; an older one now and then.
        if tick % 64 == 0:
            gen = 2 if tick % 65536 == 0 else (1 if tick % 4096 == 0 else 0)
            gc.collect(gen)
            self.stats.gc_collections += 1
