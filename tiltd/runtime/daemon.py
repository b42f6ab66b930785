"""The daemon's life cycle: build, start the motors, run the loop, stop safely, report.

:class:`Daemon` owns the order of things. Start: real-time settings, the motor interface
(the simulated deployment or the real bus, ``tiltd.runtime.deploy``), ``start()`` (motor
mode), the loop, GC frozen. ``READY=1`` once the loop is steady (motors answered, 100 good
ticks). ``WATCHDOG=1`` only while the loop ticks. Stop: the first SIGTERM/SIGINT asks the
loop for the controlled stop (torque ramped to zero in ``control.stop_ramp_s``); a second one
cancels the loop at once. Whatever ends the run (duration, signal, an exception in any task),
the motors leave motor mode (``stop()``), ``STOPPING=1`` is sent and every closer runs (the
recorder's flush). :meth:`Daemon.run` returns the exit code: 0 for a clean stop, 1 after an
unexpected exception, 2 when a second signal cut the stop short.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from tiltd.config import DaemonConfig, overrun_limit
from tiltd.errors import MotorFault, TiltdError
from tiltd.motor.clock import Clock, VirtualClock, WallClock
from tiltd.motor.codec.types import MotorCommand
from tiltd.runtime.controller import HoldController
from tiltd.runtime.rt import (
    RealtimeReport,
    apply_loop_thread_settings,
    apply_process_settings,
    freeze_gc,
    unfreeze_gc,
)
from tiltd.runtime.scheduler import ControlLoop, LoopEvent, Sink
from tiltd.runtime.sdnotify import Notifier
from tiltd.runtime.slack import SlackGate
from tiltd.runtime.wake import Waker, make_waker

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_ABORTED = 2

# A part of the run (the pick, the recorder, teleop) is a callable ``part(daemon) -> None``
# given to the Daemon (see ``tiltd.app``), called after the motors are built and before the
# loop starts; it may add sinks, event sinks, tasks and closers to ``daemon.extras`` and may
# replace ``daemon.controller`` (the pick's phase controller). Tasks get the daemon and reach
# the running loop as ``daemon.loop`` (submit_command, protective_stop, ...).
Part = Callable[["Daemon"], None]
DeployFn = Callable[[DaemonConfig, Clock], Any]

START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 3.0
STATUS_PERIOD_S = 1.0


class MotorInterface(Protocol):
    """What the daemon needs from the motor layer (``tiltd.motor.bus.MotorBus`` has this shape)."""

    async def start(self) -> Any: ...

    async def exchange(self, commands: Mapping[int, MotorCommand],
                       deadline_ns: int) -> Mapping[int, Any]: ...

    async def stop(self) -> Any: ...


@dataclass
class Extras:
    """What other parts plug into a run: sinks on the tick, command sources polled before the
    step, tasks beside the loop, closers."""

    sinks: list[Sink] = field(default_factory=list)
    # polled on the tick just before the controller's step (operator commands in)
    sources: list[Callable[[], None]] = field(default_factory=list)
    event_sinks: list[Callable[[LoopEvent], None]] = field(default_factory=list)
    tasks: list[Callable[[Daemon], Coroutine[Any, Any, None]]] = field(default_factory=list)
    closers: list[Callable[[], Any]] = field(default_factory=list)


def make_clock(cfg: DaemonConfig) -> Clock:
    return VirtualClock() if cfg.sim.lockstep else WallClock()


def make_loop_waker(cfg: DaemonConfig, clock: Clock) -> Waker | None:
    """The configured waker on wall time (None on virtual time: the clock sleeps)."""
    if isinstance(clock, VirtualClock):
        return None
    try:
        return make_waker(cfg.control.wake, cfg.control.spin_us)
    except TiltdError as exc:
        # Portable and cheap: a clock_nanosleep thread (timerfd is Linux only).
        log.warning("wake %s unavailable (%s); using thread", cfg.control.wake, exc)
        return make_waker("thread", cfg.control.spin_us)


class Daemon:
    """One run of tiltd. ``motors``/``clock``/``controller`` default to the configured ones.

    ``deploy(cfg, clock)`` builds the motor interface when ``motors`` is not given (default:
    :func:`tiltd.runtime.deploy.build_motors`, the real CAN bus; the simulator's commands pass
    ``tiltd_sim.deploy.build_motors``). ``parts`` are called in order once the motors are built.
    """

    def __init__(
        self,
        cfg: DaemonConfig,
        *,
        motors: MotorInterface | None = None,
        clock: Clock | None = None,
        controller: Any | None = None,
        notifier: Notifier | None = None,
        extras: Extras | None = None,
        install_signals: bool = True,
        parts: Sequence[Part] = (),
        deploy: DeployFn | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock if clock is not None else make_clock(cfg)
        self._motors = motors
        self.controller = controller or HoldController(cfg.control.hold_kp, cfg.control.hold_kd)
        self.notifier = notifier if notifier is not None else Notifier()
        self.extras = extras or Extras()
        self.install_signals = install_signals
        self.parts = tuple(parts)
        self._deploy = deploy
        self.loop: ControlLoop | None = None
        self.realtime = RealtimeReport()
        self.signals_received = 0
        self.error: BaseException | None = None
        self.slack_gate: SlackGate | None = None   # helper threads' slack (wall clock)
        self.deployment: Any = None           # tiltd.runtime.deploy.Deployment when built here
        self.motors_stopped = False           # stop() (exit motor mode) returned cleanly
        self.stop_reason = ""
        # a plug-in's verdict on the run (e.g. {"success": True}); the recorder writes it into
        # the log's tiltd.outcome metadata at close
        self.run_result: dict[str, Any] | None = None
        self._control_task: asyncio.Task[None] | None = None
        self._run_task: asyncio.Task[Any] | None = None
        self._closers: list[Callable[[], Any]] = []
        # sections a part adds to report() (``--stats-json``): name -> callable
        self.reports: dict[str, Callable[[], Any]] = {}

    def _cpu_excluded(self) -> Callable[[], int] | None:
        budget = getattr(self.deployment, "cpu_budget", None)
        return None if budget is None else budget.now_ns

    @property
    def motors(self) -> MotorInterface:
        assert self._motors is not None, "motors are built in run()"
        return self._motors

    # ---------------------------------------------------------------- signals

    def on_signal(self, signum: int) -> None:
        """First signal: controlled stop. Second: stop at once (motors still leave motor mode)."""
        self.signals_received += 1
        name = signal.Signals(signum).name
        if self.signals_received == 1:
            self.stop_reason = name
            if self.loop is not None:
                log.warning("%s: controlled stop", name)
                self.loop.request_stop(name)
            else:
                log.warning("%s during start-up: stopping once the motors are up", name)
            self.notifier.stopping(f"stopping ({name})")
            return
        self.stop_reason = f"{name}, then stopped at once by a second signal"
        log.warning("%s again: stopping at once", name)
        target = self._control_task if self._control_task is not None else self._run_task
        if target is not None and not target.done():
            target.cancel()

    # ---------------------------------------------------------------- run

    async def run(self, duration_s: float | None = None) -> int:
        """Run until the duration, a signal or a failure; returns the exit code."""
        aio = asyncio.get_running_loop()
        self._run_task = asyncio.current_task()
        cfg = self.cfg
        if self.install_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                aio.add_signal_handler(sig, self.on_signal, sig)
        started = False
        waker: Waker | None = None
        side_tasks: list[asyncio.Task[None]] = []
        exit_code = EXIT_OK
        try:
            self.realtime = apply_process_settings(cfg.realtime)
            if self._motors is None:
                deploy = self._deploy
                if deploy is None:
                    from tiltd.runtime.deploy import build_motors as deploy
                self.deployment = deploy(cfg, self.clock)
                self._motors = self.deployment.bus
                self._closers.extend(self.deployment.closers)
            if not isinstance(self.clock, VirtualClock) and cfg.realtime.slack_guard_us > 0:
                self.slack_gate = SlackGate(cfg.realtime.slack_guard_us * 1000)
            for part in self.parts:
                part(self)
                log.info("attached %s", getattr(part, "__qualname__", part))
            self.notifier.status("starting motors")
            started = True                     # from here on, stop() runs whatever happens
            await asyncio.wait_for(self.motors.start(), START_TIMEOUT_S)
            waker = make_loop_waker(cfg, self.clock)
            self.loop = ControlLoop(
                clock=self.clock,
                exchange=self.motors.exchange,
                controller=self.controller,
                motor_ids=tuple(m.id for m in cfg.motors),
                rate_hz=cfg.control.rate_hz,
                reply_timeout_ns=cfg.can.reply_timeout_us * 1000,
                max_consecutive_overruns=overrun_limit(cfg),
                waker=waker,
                hold_kp=cfg.control.hold_kp,
                hold_kd=cfg.control.hold_kd,
                stop_ramp_s=cfg.control.stop_ramp_s,
                gc_in_slack=cfg.realtime.gc_freeze,
                sinks=tuple(self.extras.sinks),
                sources=tuple(self.extras.sources),
                event_sink=self._on_event,
                slack_gate=self.slack_gate,
                stale_command_ns=getattr(self.motors, "limp_after_ns", 0),
                cpu_excluded=self._cpu_excluded(),
                measure_cpu=isinstance(self.clock, VirtualClock),
            )
            if self.signals_received:          # a signal during start-up: stop right away
                self.loop.request_stop("signal during start-up")
            apply_loop_thread_settings(cfg.realtime, self.realtime)
            freeze_gc(cfg.realtime, self.realtime)
            self._control_task = aio.create_task(self.loop.run(duration_s), name="control")
            side_tasks.append(aio.create_task(self._supervise(), name="notify"))
            for factory in self.extras.tasks:
                side_tasks.append(aio.create_task(factory(self), name=getattr(
                    factory, "__name__", "extra")))
            await self._wait(side_tasks)
            if self.loop.fault is not None:     # ridden out with a ramped stop: still a fault
                raise self.loop.fault
        except asyncio.CancelledError:
            if self.signals_received < 2:
                raise
            exit_code = EXIT_ABORTED
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                current.uncancel()             # the cancel was ours (second signal): handled
        except Exception as exc:  # noqa: BLE001 - logged in _shutdown, after the exit frames
            # the exit frames leave first (_shutdown); the event and the log line after them
            self.error = exc
            self.stop_reason = "error"
            exit_code = EXIT_FAILED
        finally:
            exit_code = await self._shutdown(started, waker, side_tasks, exit_code)
            if not self.stop_reason and self.loop is not None:
                stops = [e.detail for e in self.loop.events if e.kind == "stopping"]
                self.stop_reason = stops[0] if stops else ""
        return exit_code

    async def _wait(self, side_tasks: list[asyncio.Task[None]]) -> None:
        """Until the control task ends; a failing side task ends the run too."""
        assert self._control_task is not None
        pending = {self._control_task, *side_tasks}
        while self._control_task in pending:
            done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                if task is self._control_task:
                    if task.cancelled() and self.signals_received >= 2:
                        raise asyncio.CancelledError
                    task.result()                   # re-raises the loop's exception
                elif not task.cancelled() and task.exception() is not None:
                    raise task.exception()          # type: ignore[misc]

    async def _shutdown(self, started: bool, waker: Waker | None,
                        side_tasks: list[asyncio.Task[None]], exit_code: int) -> int:
        # Stops that do not wait: the motors leave motor mode before anything else is done
        # (the services' tasks are cancelled, the failure logged, the closers run after the
        # exit frames), with the helper threads' Python held back by the slack gate meanwhile.
        gate = self.slack_gate
        if gate is not None:
            gate.shut()
        task = self._control_task
        if task is not None and not task.done():
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        if started:
            try:
                await asyncio.wait_for(self.motors.stop(), STOP_TIMEOUT_S)
                # true only when every motor confirmed leaving motor mode (a dead one cannot)
                unconfirmed = sorted(getattr(self.motors, "exit_unconfirmed", ()))
                self.motors_stopped = not unconfirmed
                if unconfirmed:
                    log.error("motors %s did not confirm leaving motor mode (their firmware "
                              "watchdog is what stops them)", unconfirmed)
                else:
                    log.info("motors out of motor mode")
            except Exception as exc:  # noqa: BLE001
                log.error("could not leave motor mode cleanly: %s", exc)
                exit_code = exit_code or EXIT_FAILED
        if gate is not None:
            gate.release()
        self.notifier.stopping("stopping")
        error = self.error
        if error is not None:
            # also an error a part reported without raising (a recording failure)
            exit_code = exit_code or EXIT_FAILED
            if isinstance(error, MotorFault) and not self._fault_logged(error):
                self._motor_fault(error)
            log.error("daemon failed: %s: %s", type(error).__name__, error, exc_info=error)
        for t in side_tasks:
            t.cancel()
        await asyncio.gather(*side_tasks, return_exceptions=True)
        unfreeze_gc()
        if waker is not None:
            waker.close()
        for close in [*self.extras.closers, *self._closers]:
            try:
                result = close()
                if asyncio.iscoroutine(result):
                    await asyncio.wait_for(result, STOP_TIMEOUT_S)
            except Exception as exc:  # noqa: BLE001
                log.error("closing %r failed: %s", close, exc)
                exit_code = exit_code or EXIT_FAILED
        if self.install_signals:
            aio = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):
                aio.remove_signal_handler(sig)
        self.notifier.close()
        return exit_code

    def report(self) -> dict[str, Any]:
        """The run's outcome and timing (the ``--stats-json`` object)."""
        out: dict[str, Any] = self.loop.stats.to_dict() if self.loop is not None else {}
        if self.loop is not None:
            kinds: dict[str, int] = {}
            for e in self.loop.events:
                kinds[e.kind] = kinds.get(e.kind, 0) + 1
            out["events"] = kinds                  # loop events by kind (protective_stop, ...)
        out["exit"] = {
            "reason": self.stop_reason,
            "error": None if self.error is None else f"{type(self.error).__name__}: "
                                                     f"{self.error}",
            "signals": self.signals_received,
            "motors_stopped": self.motors_stopped,
            "sim_motor_mode": (self.deployment.sim_motor_mode()
                               if self.deployment is not None else None),
            "realtime_applied": self.realtime.applied,
            "realtime_failed": self.realtime.failed,
        }
        counters = getattr(self._motors, "counters", None)
        if callable(counters):
            out["bus"] = counters()     # replies, missed, implausible, malformed, late, bounded
        for name, section in self.reports.items():
            try:
                out[name] = section()
            except Exception as exc:  # noqa: BLE001 - a part's section must not lose the rest
                out[name] = {"error": f"{type(exc).__name__}: {exc}"}
        return out

    def event(self, kind: str, detail: str) -> None:
        """An event of the run that is not the loop's (a service restarted): to the log and
        every event sink, like the loop's own."""
        event = LoopEvent(self.clock.now_ns(), kind, detail)
        if self.loop is not None:
            self.loop.events.append(event)
        self._on_event(event)

    def _fault_logged(self, exc: MotorFault) -> bool:
        """The loop already sent this fault's ``motor_fault`` event."""
        loop = self.loop
        return loop is not None and (exc is loop.fault or any(
            e.kind == "motor_fault" and e.detail.endswith(str(exc)) for e in loop.events))

    def _motor_fault(self, exc: MotorFault) -> None:
        """The ``motor_fault`` event (motor, reason, tick) to the log and every event sink."""
        tick = self.loop.stats.ticks if self.loop is not None else 0
        t_ns = exc.t_ns if exc.t_ns is not None else self.clock.now_ns()
        self._on_event(LoopEvent(t_ns, "motor_fault",
                                 f"motor={exc.motor} reason={exc.reason or 'fault'} tick={tick}: "
                                 f"{exc}"))

    # ---------------------------------------------------------------- systemd and events

    def _on_event(self, event: LoopEvent) -> None:
        log.info("loop event %s: %s", event.kind, event.detail)
        for sink in self.extras.event_sinks:
            sink(event)

    def healthy(self, now_mono_ns: int | None = None) -> bool:
        """The loop ticked recently (within 50 periods, at least 100 ms) and is not stopped."""
        loop = self.loop
        if loop is None or loop.last_tick_mono_ns == 0 or loop.mode == "stopped":
            return False
        now = time.monotonic_ns() if now_mono_ns is None else now_mono_ns
        limit_ns = max(100_000_000, 50 * loop.period_ns)
        if isinstance(self.clock, VirtualClock):
            return True
        return now - loop.last_tick_mono_ns < limit_ns

    def status_text(self) -> str:
        loop = self.loop
        if loop is None:
            return "starting"
        s = loop.stats
        return (f"{loop.mode} phase={loop.phase} ticks={s.ticks} overruns={s.overruns} "
                f"late>1ms={s.lateness.count_over_us(1000)} "
                f"p99={s.lateness.percentile_us(99):.0f}us")

    async def _supervise(self) -> None:
        """READY once steady, then WATCHDOG=1 while healthy and STATUS= every second."""
        loop = self.loop
        assert loop is not None
        if self.cfg.control.watchdog_s > 0:
            feed_s = self.cfg.control.watchdog_s
        elif self.notifier.watchdog_usec > 0:
            feed_s = self.notifier.watchdog_usec * 1e-6 / 2
        else:
            feed_s = STATUS_PERIOD_S
        await loop.steady.wait()
        self.notifier.ready(self.status_text())
        log.info("ready: %s", self.status_text())
        next_status = 0.0
        while True:
            if self.healthy():
                self.notifier.watchdog()
            else:
                log.warning("loop not healthy: watchdog not fed")
            now = time.monotonic()
            if now >= next_status:
                self.notifier.status(self.status_text())
                next_status = now + STATUS_PERIOD_S
            await asyncio.sleep(min(feed_s, STATUS_PERIOD_S))
