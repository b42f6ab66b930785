"""The fault matrix: the autonomous pick through the daemon (lockstep), one fault per cell,
judged by the simulator's truth.

Each cell is a set of config overrides (``[sim.faults]``, :class:`tiltd_sim.faults.FaultSchedule`)
on the lockstep demo config. A run records, beside the demo summary: the largest torque the
emulated motors applied (truth, every physics step, any motor), the ticks from the fault's start
to the motors' stop (the ``motor_fault`` event or the end of the loop), which motors the
emulated firmware left out of motor mode, and the loop's events by kind.

Two cells need more than the emulated firmware, both from ``[sim.faults]`` too
(:func:`tiltd_sim.faults.fault_parts`): **teleop loss** (``teleop_loss_after_s``: zenoh on a
free loopback port; a simulated operator takes control, heartbeats, and goes silent at the
fault's time: the deadman's protective stop, then its controlled stop) and **recorder loss**
(``recorder_loss_after_s``: the run log on, in a temporary directory; from the fault's time
every write of the recorder's file fails with ``ENOSPC``, as on a full disk: the documented
policy, a controlled stop and exit 1).

``run_matrix`` runs the cells (``trials`` seeds each) and returns rows; ``format_table``
prints them as a Markdown table. ``tiltd sim faults`` is the command line
(:mod:`tiltd.cli.faults`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from tiltd.config import DaemonConfig, load_config

log = logging.getLogger(__name__)

# (name, overrides, what the fault is): phase times of the default yoga pick in lockstep
# (slam 0-3.7 s, tilt 3.7-7.6 s, lift 11.9-15.3 s, after the 0.1 s of motor start-up)
CELLS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("none", (), "no fault"),
    ("dead motor 2 in slam", ("sim.faults.dead_motors=[2]", "sim.faults.dead_after_s=2.0"),
     "motor 2 stops answering"),
    ("dead motor 1 in tilt", ("sim.faults.dead_motors=[1]", "sim.faults.dead_after_s=5.5"),
     "motor 1 stops answering"),
    ("dead motor 2 in lift", ("sim.faults.dead_motors=[2]", "sim.faults.dead_after_s=13.0"),
     "motor 2 stops answering"),
    ("reply loss 1 %", ("sim.faults.drop_reply_p=0.01",), "random"),
    ("reply loss 5 %", ("sim.faults.drop_reply_p=0.05",), "random"),
    ("reply loss 10 %", ("sim.faults.drop_reply_p=0.10",), "random"),
    ("reply loss 30 %", ("sim.faults.drop_reply_p=0.30",), "random"),
    ("corruption 0.1 %", ("sim.faults.corrupt_reply_p=0.001",), "random"),
    ("corruption 1 %", ("sim.faults.corrupt_reply_p=0.01",), "random"),
    ("corruption 5 %", ("sim.faults.corrupt_reply_p=0.05",), "random"),
    ("reply delay 10 % x 0.8 ms", ("sim.faults.delay_reply_p=0.1",
                                    "sim.faults.delay_reply_s=0.0008"), "random"),
    ("command drops 5 %", ("sim.faults.drop_command_p=0.05",), "random"),
    ("bus-off in tilt", ("sim.faults.bus_off_after_s=5.5",),
     "nothing answers on the bus any more (every motor silent)"),
    ("over-temperature motor 2 in tilt", ("sim.faults.error_motor=2", "sim.faults.error_code=1",
                                          "sim.faults.error_after_s=5.5"),
     "error code, output off (the default profile cannot report it)"),
    ("teleop loss in tilt", ("zenoh.enabled=true", "teleop.deadman_s=0.5",
                             "teleop.deadman_stop_s=2.0", "sim.faults.teleop_loss_after_s=5.5"),
     "the operator holding control stops its heartbeats"),
    ("recorder loss in tilt", ("record.enabled=true", "sim.faults.recorder_loss_after_s=5.5"),
     "every write of the run log fails (disk full)"),
)
BASE = ("sim.lockstep=true", "zenoh.enabled=false", "record.enabled=false")


@dataclass
class CellResult:
    name: str
    seed: int
    outcome: str                 # "picked", "fault: ...", "failed: ..."
    success: bool
    ticks_to_stop: int | None    # from the fault's start to the motors' stop
    max_applied_nm: float        # truth: the emulated motors' torque, any motor, any step
    bound_nm: float
    out_of_motor_mode: str       # e.g. "2/2", "1/2 (motor 2 dead)"
    events: dict[str, int]
    bus: dict[str, int]
    wall_s: float


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Truth:
    """A daemon part: wraps the emulated firmware's physics step to keep the largest torque."""

    def __init__(self) -> None:
        self.max_nm = 0.0
        self.emu: Any = None

    def __call__(self, daemon: Any) -> None:
        emu = daemon.deployment.sim if daemon.deployment is not None else None
        if emu is None:
            return
        self.emu = emu
        step = emu.step
        motors = tuple(emu.motors.values())

        def watched() -> None:
            step()
            for m in motors:
                a = m.tau_nm if m.tau_nm >= 0 else -m.tau_nm
                self.max_nm = max(self.max_nm, a)

        emu.step = watched


async def _run_cell(cfg: DaemonConfig, name: str, seed: int) -> CellResult:
    from tiltd.app import daemon_parts
    from tiltd.runtime.daemon import Extras
    from tiltd.runtime.sdnotify import Notifier
    from tiltd_sim.demo import DemoDaemon, DemoWatch, _summary
    from tiltd_sim.deploy import build_motors
    from tiltd_sim.faults import fault_parts

    truth = _Truth()
    drivers = fault_parts(cfg)      # teleop loss, recorder loss: after the daemon's parts
    watch = DemoWatch(1.0, 600.0, 30.0)
    faults: list[Any] = []         # motor_fault goes to the event sinks, not the loop's list
    daemon = DemoDaemon(cfg, notifier=Notifier({}),
                        extras=Extras(sinks=[watch.on_tick], tasks=[watch.task],
                                      event_sinks=[lambda e: faults.append(e)
                                                   if e.kind == "motor_fault" else None]),
                        install_signals=False,
                        parts=(truth, *daemon_parts(), *drivers),
                        deploy=build_motors)
    daemon.run_info = {"job": "faults", "scenario": cfg.sim.scenario}  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    code = await daemon.run()
    wall = time.perf_counter() - t0
    summary = _summary(cfg, daemon, watch, code, wall)
    events: dict[str, int] = {}
    fault_t = None
    stop_t = None
    if daemon.loop is not None:
        for e in daemon.loop.events:
            events[e.kind] = events.get(e.kind, 0) + 1
    seen = set(map(id, daemon.loop.events)) if daemon.loop is not None else set()
    for e in faults:
        if id(e) not in seen:             # the daemon's own (a fault the loop did not see)
            events[e.kind] = events.get(e.kind, 0) + 1
        if e.kind == "motor_fault" and stop_t is None:
            stop_t = e.t_ns
    sched = getattr(truth.emu, "schedule", None)
    if sched is not None:
        fired = {k: v for k, v in sched.fired.items() if k in ("dead", "error", "bus_off")}
        fault_t = min(fired.values()) if fired else None
    for driver in drivers:
        if driver.fault_t is not None:
            fault_t = driver.fault_t if fault_t is None else min(fault_t, driver.fault_t)
    if stop_t is None and daemon.loop is not None:
        # the first safe stop: a protective stop (hold) or the controlled stop
        stops = [e.t_ns for e in daemon.loop.events
                 if e.kind in ("protective_stop", "stopping", "stopped")
                 and (fault_t is None or e.t_ns >= fault_t)]
        stop_t = stops[0] if stops else None
    log.info("fault at %s ns, stop at %s ns", fault_t, stop_t)
    period = round(1e9 / cfg.control.rate_hz)
    ticks = None if fault_t is None or stop_t is None else max(0, (stop_t - fault_t) // period)
    mode = daemon.deployment.sim_motor_mode() if daemon.deployment is not None else None
    dead = set(cfg.sim_faults.dead_motors) if fault_t is not None else set()
    if cfg.sim_faults.bus_off_after_s > 0 and fault_t is not None:
        dead = {m.id for m in cfg.motors}
    out = sum(1 for m, on in (mode or {}).items() if not on)
    note = f" (motor {', '.join(map(str, sorted(dead)))} dead)" if dead else ""
    from tiltd.runtime.deploy import motor_specs

    bound = min(s.bound_nm for s in motor_specs(cfg))
    err = summary.get("error")
    success = bool(summary.get("success"))
    outcome = "picked" if success else (f"fault: {err}" if err else
                                        f"not picked ({summary.get('finished')})")
    if not success and not err and summary.get("failure"):
        # the controller's own reason (the transition into its stop, with the phase it left)
        outcome += f"; {summary.get('failure_phase')}: {summary['failure']}"
    if not success and daemon.stop_reason and daemon.stop_reason != "error" \
            and daemon.stop_reason != f"demo: {summary.get('finished')}":
        outcome += f"; stop: {daemon.stop_reason}"
    for driver in drivers:
        if driver.note:
            outcome += f" [{driver.note}]"
    bus = summary.get("bus") or {}
    return CellResult(name, seed, outcome, success, ticks, truth.max_nm, bound,
                      f"{out}/{len(mode or {})}{note}", events,
                      {k: bus.get(k, 0) for k in ("replies", "missed", "implausible",
                                                   "malformed", "late", "bounded")}, wall)


def cell_config(overrides: Sequence[str], seed: int, base: Sequence[str] = BASE,
                config_path: str | None = None) -> DaemonConfig:
    cfg = load_config(config_path, environ={}, overrides=[*base, *overrides])
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, seed=seed))


def run_matrix(cells: Sequence[tuple[str, tuple[str, ...], str]] = CELLS, *, trials: int = 1,
               seed: int = 0, config_path: str | None = None,
               on_row: Callable[[CellResult], None] | None = None) -> list[CellResult]:
    """Run every cell ``trials`` times (seeds ``seed``, ``seed + 1``, ...); ``on_row`` gets
    each result as it is done."""
    rows = []
    for name, overrides, _ in cells:
        for k in range(trials):
            cfg = cell_config(overrides, seed + k, config_path=config_path)
            extra: list[str] = []
            tmp = None
            if cfg.zenoh.enabled:           # loopback, a port of its own
                extra.append(f'zenoh.listen=["tcp/127.0.0.1:{_free_port()}"]')
            if cfg.record.enabled:          # the run log in a directory of its own
                tmp = tempfile.mkdtemp(prefix="tiltd-faults-")
                extra.append(f'record.dir="{tmp}"')
            if extra:
                cfg = cell_config((*overrides, *extra), seed + k, config_path=config_path)
            log.info("fault matrix: %s, seed %d", name, seed + k)
            try:
                row = asyncio.run(_run_cell(cfg, name, seed + k))
            finally:
                if tmp is not None:
                    shutil.rmtree(tmp, ignore_errors=True)
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return rows


def format_table(rows: Sequence[CellResult], header: bool = True) -> str:
    """The matrix as a Markdown table (``header=False``: the rows only)."""
    head = ("| cell | seed | outcome | ticks fault to stop | largest applied torque (truth) "
            "| bound | motors out of motor mode | events logged | bus: missed / implausible / "
            "malformed / late |")
    lines = [head, "|" + "---|" * 9] if header else []
    for r in rows:
        ev = ", ".join(f"{k} {v}" for k, v in sorted(r.events.items())
                       if k not in ("stopped",)) or "-"
        b = r.bus
        outcome = r.outcome if len(r.outcome) < 200 else r.outcome[:197] + "..."
        lines.append(f"| {r.name} | {r.seed} | {outcome} | "
                     f"{'-' if r.ticks_to_stop is None else r.ticks_to_stop} | "
                     f"{r.max_applied_nm:.2f} N m | {r.bound_nm:.2f} N m | "
                     f"{r.out_of_motor_mode} | {ev} | {b.get('missed', 0)} / "
                     f"{b.get('implausible', 0)} / {b.get('malformed', 0)} / "
                     f"{b.get('late', 0)} |")
    return "\n".join(lines)
