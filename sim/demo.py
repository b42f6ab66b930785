"""The main job: one autonomous pick through the real daemon, watched against ground truth.

:func:`run_demo` runs ``tiltd.runtime.daemon.Daemon`` on a config (by default the embedded
one: simulator, virtual CAN bus, emulated firmware driving the MuJoCo palm, scenario
``yoga-90``, zenoh on loopback, recording on) with the plug-ins attached (pick controller,
recorder, teleop). A side task waits until the loop is steady and submits the operator
command ``"pick"``; a tick sink (:class:`DemoWatch`) feeds a
``tiltd_sim.observer.PickObserver`` with the controller's outputs, the motor replies and the
plant's ground truth (read from the emulated motors' load, never given to the controller),
and asks the loop for its controlled stop once the object has been held for ``hold_s``, the
controller stopped, the loop latched a protective stop, or the time ran out. (The recorder plug-in logs the plant's truth on
``/sim/truth`` itself, at 50 Hz.) Returns the observer's summary plus the run's facts
(log path, loop timing, exit code).

The tilt mode is the controller's parameter: :class:`DemoDaemon` swaps the controller the
control plug-in installs for one with the requested ``PickParams.mode`` (and gives it a
replay factory that rebuilds the same), before the recorder wraps it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tiltd.app import daemon_parts
from tiltd.config import DaemonConfig, overrun_limit
from tiltd.runtime.daemon import Daemon, Extras
from tiltd.runtime.scheduler import TickRecord
from tiltd.runtime.sdnotify import Notifier
from tiltd_sim.deploy import build_motors
from tiltd_sim.faults import fault_parts

log = logging.getLogger(__name__)

TRUTH_EVERY_TICKS = 10          # truth sampled at 100 Hz outside the tilt, every tick in it
DEFAULT_TIMEOUT_S = 120.0       # wall-clock limit of the whole run
STEADY_WAIT_S = 3.0             # paced simulator: pick after this long even if never steady
DEFAULT_MAX_PICK_S = 40.0       # clock-time limit (virtual in lockstep) from the pick command
MODE_FACTORIES = {"motion": "pick-motion", "motion-force": "pick-motion-force"}


def with_mode(controller: Any, mode: str) -> Any:
    """A ``PickController`` like ``controller`` with tilt mode ``mode`` (same robot, object,
    support angle, tuning and rate); any other controller is returned as is."""
    from tiltd.control.controller import PickController

    if not isinstance(controller, PickController) or controller.p.mode == mode:
        return controller
    return PickController(controller.robot, controller.geom.obj, controller.geom.alpha,
                          dataclasses.replace(controller.p, mode=mode), dt_s=controller.dt)


class DemoDaemon(Daemon):
    """A ``Daemon`` whose pick controller runs the requested tilt mode.

    The control plug-in sets ``daemon.controller``; this class's setter swaps that controller
    for one in ``mode`` at that moment, so the recorder attached next wraps and logs it.
    """

    def __init__(self, cfg: DaemonConfig, *, mode: str | None = None, **kwargs: Any) -> None:
        self._mode = mode
        self._controller: Any = None
        super().__init__(cfg, **kwargs)

    @property  # type: ignore[override]
    def controller(self) -> Any:
        return self._controller

    @controller.setter
    def controller(self, value: Any) -> None:
        if self._mode is not None:
            value = with_mode(value, self._mode)
            if _is_pick(value) and value.p.mode != _default_mode():
                # the recorder's own factory rebuilds the plug-in's default mode
                value.replay_factory = MODE_FACTORIES[self._mode]
        self._controller = value


def _is_pick(controller: Any) -> bool:
    from tiltd.control.controller import PickController

    return isinstance(controller, PickController)


def _default_mode() -> str:
    from tiltd.control.phases import PickParams

    return PickParams().mode


def _pick_controller(controller: Any) -> Any:
    while hasattr(controller, "inner"):
        controller = controller.inner
    return controller


class DemoWatch:
    """Tick sink and side task of the demo: submits the pick, observes, ends the run."""

    def __init__(self, hold_s: float, timeout_s: float, max_pick_s: float) -> None:
        self.hold_s = hold_s
        self.timeout_s = timeout_s
        self.max_pick_ns = round(max_pick_s * 1e9)
        self.daemon: Daemon | None = None
        self.observer: Any = None
        self.plant: Any = None
        self.submitted_t_ns = -1
        self.finished = ""                 # why the pick is over ("" while it runs)
        self.steady_at_pick = True         # False: picked before 100 good ticks in a row
        self._observe = self._on_tick      # wrapped in the tick budget's excluder at setup

    def _setup(self, daemon: Daemon) -> None:
        from tiltd_sim.observer import PickObserver

        ctl = _pick_controller(daemon.controller)
        p = getattr(ctl, "p", None)
        if p is None or not hasattr(ctl, "theta_target"):
            from tiltd.errors import TiltdError
            raise TiltdError("tiltd demo needs the pick controller (tiltd.control.pick); "
                             f"the daemon runs {type(ctl).__name__}")
        self.observer = PickObserver(tuple(m.id for m in daemon.cfg.motors), ctl.theta_target,
                                     p.eot_delta_m, p.eot_theta_margin_rad, self.hold_s,
                                     ends_early=p.ends_early)
        sim = getattr(daemon.deployment, "sim", None)
        load = getattr(sim, "load", None)
        self.plant = load if hasattr(load, "truth") else None
        budget = getattr(daemon.deployment, "cpu_budget", None)
        if budget is not None:
            # the observer and its truth reads are the harness's, not the core's work
            self._observe = budget.wrap(self._on_tick)

    async def task(self, daemon: Daemon) -> None:
        """Side task: wait for a steady loop, submit the pick, end the run on the timeout."""
        self.daemon = daemon
        loop = daemon.loop
        assert loop is not None
        end = time.monotonic() + self.timeout_s
        # On the paced simulator a machine that overruns often may never give the loop its
        # 100 good ticks in a row: pick anyway after STEADY_WAIT_S (the summary says so).
        cfg = getattr(daemon, "cfg", None)
        lenient = cfg is not None and not cfg.sim.lockstep \
            and overrun_limit(cfg) > cfg.control.max_consecutive_overruns
        wait_s = min(self.timeout_s, STEADY_WAIT_S) if lenient else self.timeout_s
        try:
            await asyncio.wait_for(loop.steady.wait(), wait_s)
        except TimeoutError:
            if not lenient:
                self._give_up(daemon, f"timeout: the loop was not steady within "
                                      f"{self.timeout_s:g} s wall clock")
                return
            self.steady_at_pick = False
            log.warning("demo: the loop was not steady (100 ticks in a row on time) within "
                        "%g s; picking anyway on the simulator", wait_s)
        self._setup(daemon)
        loop.submit_command("pick")
        self.submitted_t_ns = daemon.clock.now_ns()
        log.info("demo: pick submitted")
        await asyncio.sleep(max(0.0, end - time.monotonic()))
        self._give_up(daemon, f"timeout: {self.timeout_s:g} s wall clock")

    def _give_up(self, daemon: Daemon, reason: str) -> None:
        if self.finished:
            return
        self.finished = reason
        daemon.stop_reason = daemon.stop_reason or f"demo: {reason}"
        if daemon.loop is not None:
            daemon.loop.request_stop(f"demo: {reason}")

    def on_tick(self, record: TickRecord) -> None:
        """Tick sink: one truth read at most (never given to the controller), the observer's
        update, the stop when done."""
        self._observe(record)

    def _on_tick(self, record: TickRecord) -> None:
        obs, daemon = self.observer, self.daemon
        if obs is None or daemon is None or self.finished or self.submitted_t_ns < 0:
            return
        out = record.outputs
        t_ns = int(record.wake_ns)
        events = getattr(out, "events", ()) or ()
        truth = None
        # truth on the grid, on every tick the end-of-tilt rule reads, and on transitions
        # (the tilt's first tick, the truth at the detected end of tilt)
        if self.plant is not None and (record.tick % TRUTH_EVERY_TICKS == 0
                                       or obs.wants_truth()
                                       or any(e.kind == "transition" for e in events)):
            truth = self.plant.truth()
        obs.on_tick(t_ns, str(out.phase), events, record.motors, truth,
                    getattr(out, "theta_rad", None))
        reason = obs.done(t_ns)
        if not reason and t_ns - self.submitted_t_ns > self.max_pick_ns:
            reason = f"timeout: pick not over after {self.max_pick_ns / 1e9:g} s"
        loop = daemon.loop
        if not reason and loop is not None and loop.protective:
            # the loop holds the motors (overruns: this machine did not keep the rate, or the
            # teleop deadman); the pick cannot go on until an operator clears it: end here
            why = next((e.detail for e in reversed(loop.events)
                        if e.kind == "protective_stop"), "")
            reason = f"protective stop ({why})"
            if "overrun" in why:
                reason += f": the loop did not keep {loop.stats.rate_hz} Hz"
        if not reason and loop is not None and loop.stop_requested:
            reason = "daemon stopping"
        if reason:
            if self.plant is not None and truth is None:
                obs.set_truth(t_ns, self.plant.truth())
            self.finished = reason
            # the verdict goes into the log's tiltd.outcome metadata (``tiltd report`` counts
            # successes from it)
            daemon.run_result = {"success": obs.success(), "demo_reason": reason}
            if not daemon.stop_reason:
                # the recorder writes the run report (tiltd.outcome) before the daemon would
                # name the stop itself
                daemon.stop_reason = f"demo: {reason}"
            if daemon.loop is not None:
                daemon.loop.request_stop(f"demo: {reason}")


def demo_config(cfg: DaemonConfig, *, lockstep: bool | None = None,
                scenario: str | None = None, strict_timing: bool = False,
                realtime: bool = True) -> DaemonConfig:
    """``cfg`` with the demo's switches applied (lockstep, scenario, timing policy).

    ``strict_timing``: the simulator's protective stop latches after the robot's
    ``control.max_consecutive_overruns`` instead of ``sim.max_consecutive_overruns``
    (:func:`tiltd.config.overrun_limit`). ``realtime`` (paced runs): the loop runs with the
    robot's real-time settings (``systemd/tiltd.toml``): ``realtime.sched_fifo`` on and, if
    unset, ``realtime.switch_interval_us = 100``; without the permission for SCHED_FIFO the
    daemon says so and runs with the ordinary policy.
    """
    sim = cfg.sim
    if lockstep is not None:
        sim = dataclasses.replace(sim, lockstep=lockstep)
    if scenario is not None:
        sim = dataclasses.replace(sim, scenario=scenario)
    if strict_timing:
        sim = dataclasses.replace(
            sim, max_consecutive_overruns=cfg.control.max_consecutive_overruns)
    rt = cfg.realtime
    if realtime and not sim.lockstep and sim.enabled:
        rt = dataclasses.replace(rt, sched_fifo=True,
                                 switch_interval_us=rt.switch_interval_us or 100)
    return dataclasses.replace(cfg, sim=sim, realtime=rt)


async def run_demo_async(cfg: DaemonConfig, *, mode: str | None = None, hold_s: float = 1.0,
                         timeout_s: float = DEFAULT_TIMEOUT_S,
                         max_pick_s: float = DEFAULT_MAX_PICK_S,
                         install_signals: bool = False) -> dict[str, Any]:
    """:func:`run_demo` on the running event loop."""
    watch = DemoWatch(hold_s, timeout_s, max_pick_s)
    daemon = DemoDaemon(cfg, mode=mode, notifier=Notifier({}),
                        extras=Extras(sinks=[watch.on_tick], tasks=[watch.task]),
                        install_signals=install_signals,
                        parts=(*daemon_parts(), *fault_parts(cfg)),   # [sim.faults] beyond
                        deploy=build_motors)                            # the firmware's
    # read by tiltd.record.service (the control plug-in adds object, support angle, mode)
    daemon.run_info = {"job": "demo", "scenario": cfg.sim.scenario}  # type: ignore[attr-defined]
    if mode is not None:
        daemon.run_info["tilt_control"] = mode  # type: ignore[attr-defined]
    wall0 = time.perf_counter()
    code = await daemon.run()
    wall_s = time.perf_counter() - wall0
    summary: dict[str, Any] = strict_json(_summary(cfg, daemon, watch, code, wall_s))
    return summary


def _summary(cfg: DaemonConfig, daemon: Daemon, watch: DemoWatch, code: int,
             wall_s: float) -> dict[str, Any]:
    obs = watch.observer
    out: dict[str, Any] = obs.summary() if obs is not None else {
        "success": False, "final_phase": None, "phase_start_s": {}, "phase_durations_s": {},
        "max_torque_nm": {}, "max_torque_tilt_nm": {}, "tilt_updates": 0,
        "eot_detected_s": None, "eot_truth_s": None, "eot_error_ms": None, "eot_reason": "",
        "tilt_success": False, "events": [], "last_event": ""}
    ctl = _pick_controller(daemon.controller)
    recorder = getattr(daemon, "recorder", None)
    # the recorder in the daemon's process keeps its files in stats, its process's core end
    # (tiltd.record.process.CoreRecorder) in files
    paths = (getattr(getattr(recorder, "stats", None), "files", None)
             or getattr(recorder, "files", None) or [])
    files = [str(p) for p in paths]
    report = daemon.report()
    out["success"] = bool(out["success"] and code == 0 and daemon.error is None)
    out.update({
        "finished": watch.finished or "daemon ended the run",
        "mode": getattr(getattr(ctl, "p", None), "mode", None),
        "object": getattr(getattr(getattr(ctl, "geom", None), "obj", None), "name", None),
        "scenario": cfg.sim.scenario,
        "support_angle_deg": (math.degrees(ctl.geom.alpha)
                              if hasattr(ctl, "geom") else None),
        "lockstep": cfg.sim.lockstep,
        "log_path": files[0] if files else None,
        "log_files": files,
        "wall_s": wall_s,
        "exit_code": code,
        "error": report["exit"]["error"],
        "stop_reason": report["exit"]["reason"],
        "motors_stopped": report["exit"]["motors_stopped"],
        "bus": report.get("bus", {}),     # replies, missed, implausible, malformed, late
        "loop": {k: report.get(k) for k in ("ticks", "overruns", "skipped_ticks",
                                            "stale_exchanges", "late_over_1ms",
                                            "max_consecutive_overruns", "lateness_us",
                                            "tick_us")},
        # CPU time of the core's own work per tick by phase, without the simulator
        "tick_cpu_us": report.get("tick_cpu_us", {}),
        "tick_cpu_parts_us": report.get("tick_cpu_parts_us", {}),
        "timing": {
            "protective_stop_after": overrun_limit(cfg),
            "robot_protective_stop_after": cfg.control.max_consecutive_overruns,
            "steady_at_pick": watch.steady_at_pick,
            "simulator": simulator_placement(cfg),
        },
    })
    return out


def simulator_placement(cfg: DaemonConfig) -> str:
    """Where the simulator ran and how it answered (the summary's ``timing.simulator``)."""
    if cfg.sim.lockstep:
        return "lockstep, in the daemon's process"
    if cfg.sim.responder != "process":
        return f"{cfg.sim.responder}, in the daemon's process"
    how = "socketcand on loopback" if cfg.can.interface == "socketcand" else "shared memory"
    wire = f", wire time at {cfg.can.bitrate} bit/s" if cfg.sim.wire_timing else ""
    return f"own process, {how}{wire}"


def run_demo(cfg: DaemonConfig, *, json_path: str | Path | None = None,
             timeout_s: float = DEFAULT_TIMEOUT_S, lockstep: bool = False,
             mode: str | None = None, hold_s: float = 1.0,
             max_pick_s: float = DEFAULT_MAX_PICK_S,
             install_signals: bool = False) -> dict[str, Any]:
    """One autonomous pick through the daemon; returns (and writes to ``json_path``) the
    summary: ``success``, ``phase_start_s``, ``phase_durations_s``, ``max_torque_nm`` (per
    motor id, from the replies, slam to hold), ``eot_error_ms`` (detection minus ground
    truth), ``log_path`` and more (see docs/simulator.md, "The main job").

    Args:
        cfg: the deployment config; ``lockstep=True`` forces ``sim.lockstep``.
        timeout_s: wall-clock limit of the run (then the controlled stop, success false).
        mode: tilt mode ("motion-force" or "motion"); None keeps the controller's default.
        hold_s: how long the object must be held before the run ends.
        max_pick_s: clock-time limit from the pick command (virtual time in lockstep).
    """
    if lockstep:
        cfg = demo_config(cfg, lockstep=True)
    summary = asyncio.run(run_demo_async(cfg, mode=mode, hold_s=hold_s, timeout_s=timeout_s,
                                         max_pick_s=max_pick_s,
                                         install_signals=install_signals))
    if json_path is not None:
        Path(json_path).write_text(json.dumps(summary, indent=2, default=str) + "\n",
                                   encoding="utf-8")
    return summary


def strict_json(x: Any) -> Any:
    """``x`` with NaN and infinities as None (strict JSON), mappings and sequences copied."""
    if isinstance(x, Mapping):
        return {str(k): strict_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [strict_json(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
