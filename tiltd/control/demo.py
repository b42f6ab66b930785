"""The demo run: the daemon on a deployment config performs one autonomous pick.

``run_demo(cfg)`` starts the daemon (by default the simulator: emulated firmware on the
virtual bus driving the MuJoCo palm, paced by the wall clock) with the pick controller
attached, sends it the "pick" command, and stops it once the pick has held the object for
``hold_s`` or ended otherwise (stopped, emergency stop, timeout). The summary says whether the
object was picked (simulator ground truth: off the table and the wall, on the palm, lifted),
the phase durations, peak torque per motor, when the end of tilt was detected against ground
truth, and the log file. The daemon is the same one ``tiltd run`` starts.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from typing import Any

from tiltd.runtime.daemon import Daemon, Extras
from tiltd.runtime.sdnotify import Notifier

END_PHASES = ("stopped", "estop", "idle")


def run_demo(cfg: Any, *, mode: str = "motion-force", hold_s: float = 1.0,
             timeout_s: float = 60.0) -> dict[str, Any]:
    """One pick through the daemon; returns the summary (see module docstring)."""
    phases: list[tuple[str, float, str]] = []
    peak: dict[int, float] = {}
    truth_eot: list[float] = []
    recent: list[tuple[float, float]] = []
    state: dict[str, Any] = {"hold_since": None, "eot_s": None, "plant": None}
    daemon: Daemon

    def sink(rec: Any) -> None:
        out = rec.outputs
        t = rec.wake_ns / 1e9
        for e in getattr(out, "events", ()) or ():
            if e.kind == "transition":
                phases.append((e.to_phase, e.t_ns / 1e9, e.reason))
                if e.reason.startswith("end of tilt"):
                    state["eot_s"] = e.t_ns / 1e9
        for m, s in rec.motors.items():
            peak[m] = max(peak.get(m, 0.0), abs(float(s.tau_nm)))
        phase = getattr(out, "phase", "")
        plant = state["plant"]
        if plant is not None and phase == "tilt" and not truth_eot:
            tr = plant.truth()
            recent.append((t, tr["delta_m"]))
            del recent[:-30]
            if tr["delta_m"] <= ctl_params.eot_delta_m and tr["theta_rad"] > 0.3:
                truth_eot.append(t)
        if state["eot_s"] is not None and not truth_eot and len(recent) >= 30:
            # detected before the truth crossed: when would it, at the truth's current rate?
            (t1, d1), (t2, d2) = recent[0], recent[-1]
            rate = (d2 - d1) / (t2 - t1) if t2 > t1 else 0.0
            if rate < 0.0 and not math.isnan(d2):
                truth_eot.append(t2 + (ctl_params.eot_delta_m - d2) / rate)
        if phase == "hold" and state["hold_since"] is None:
            state["hold_since"] = t
        done = (phase in END_PHASES and len(phases) > 1) or (
            state["hold_since"] is not None and t - state["hold_since"] >= hold_s)
        if done and daemon.loop is not None:
            daemon.loop.request_stop("demo finished")

    async def kick(d: Daemon) -> None:
        while d.loop is None:
            await asyncio.sleep(0.01)
        sim = getattr(d.deployment, "sim", None) if d.deployment is not None else None
        state["plant"] = getattr(sim, "load", None)
        d.loop.submit_command("pick")

    from tiltd.control.phases import PickParams
    ctl_params = PickParams(mode=mode)
    daemon = Daemon(cfg, notifier=Notifier({}), extras=Extras(sinks=[sink], tasks=[kick]),
                    install_signals=True, attach=True)
    # read by the plug-ins: tiltd.control.attach (pick_params), tiltd.record.attach (run_info)
    plugged: Any = daemon
    plugged.run_info = {"tilt_control": mode, "scenario": cfg.sim.scenario}
    plugged.pick_params = ctl_params
    code = asyncio.run(daemon.run(timeout_s))
    plant = state["plant"]
    truth = plant.truth() if plant is not None else {}
    success = bool(truth and any(p == "hold" for p, _, _ in phases)
                   and truth["force_a_n"] == 0.0 and truth["force_b_n"] == 0.0
                   and truth["on_palm"] and truth["object_com_m"][1] > 0.06)
    durations: dict[str, float] = {}
    for (p, t0, _), (_, t1, _) in itertools.pairwise(phases):
        durations[p] = durations.get(p, 0.0) + (t1 - t0)
    log_path = None
    if getattr(daemon, "recorder", None) is not None:
        # the newest log in the record directory is this run's (the recorder names the file)
        from pathlib import Path
        logs = sorted(Path(cfg.record.dir).glob("*.mcap"), key=lambda p: p.stat().st_mtime)
        log_path = str(logs[-1]) if logs else None
    eot_err = ((state["eot_s"] - truth_eot[0]) * 1000.0
               if state["eot_s"] is not None and truth_eot else math.nan)
    return {
        "success": success, "daemon_exit_code": code, "mode": mode,
        "phases": [{"phase": p, "t_s": t, "reason": r} for p, t, r in phases],
        "phase_durations_s": durations,
        "max_torque_nm": {str(k): v for k, v in sorted(peak.items())},
        "eot_detected_s": state["eot_s"], "eot_truth_s": truth_eot[0] if truth_eot else None,
        "eot_error_ms": eot_err,
        "truth": {k: v for k, v in truth.items() if k != "q_rad"},
        "log": log_path,
        "stop_reason": daemon.stop_reason,
    }


def demo_config(path: str | None, overrides: list[str], zenoh: bool) -> Any:
    """The effective config for the demo: embedded defaults < FILE < TILTD_* env < overrides;
    zenoh off unless asked for (the demo needs no operator)."""
    import os

    from tiltd.config import load_config
    extra = [] if zenoh else ["zenoh.enabled=false"]
    return load_config(path, os.environ, [*extra, *overrides])
