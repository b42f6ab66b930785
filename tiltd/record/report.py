"""``tiltd report``: the paper's results table and figures from one or many run logs.

Per run (one MCAP file):

- the outcome: the last ``/tiltd/events`` ``"result"`` event (``detail.success``), else
  ``success`` in the ``tiltd.outcome`` metadata;
- the maximum |torque| of each motor (``/tiltd/motor/state``) over the **tilt** (ticks whose
  ``/tiltd/tick`` phase names a tilt, or the operator's ``teleop`` stretch entered from the
  slam: the tilt by hand) and, separately, over the **whole pick** (every phase but
  ``idle``, ``stopped`` and ``estop``): never from start-up, where the motors settle while
  the palm idles. A log without phases on its ticks falls back to the whole log and says so
  (``phases_known``);
- how the run was driven: **teleoperated** when operators' motion commands (``jog``, ``mode``,
  ``phase``) were accepted on ``/tiltd/teleop`` or the controller is the manual one; then the
  paper's "number of commands" is the accepted operator commands (whole pick and in the tilt).
  Otherwise **autonomous**: the count is the control updates (ticks) of the pick and of the
  tilt;
- the phase timeline and the (theta, delta) path (``/tiltd/estimate``).

Runs group by (object, tilt control, driven) from the ``tiltd.run`` metadata (keys ``object``,
``tilt_control``) like the paper's table (Fig. 5c).

Plots (PNG, matplotlib Agg), each only when the runs have its data, in degrees, millimetres,
seconds and Nm, titled with the object, the tilt control and the quantity: torque against
operator command number (the paper's Fig. 5b; teleoperated runs only), torque against time
over the pick with the tilt shaded, the phase timeline, and the (theta, delta) path over the
planner's force-closure region of the first run's object (shaded) when ``tiltd.mechanics``
knows it (see ``force_closure_map_for``).
"""

from __future__ import annotations

import bisect
import logging
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.errors import RecordError, TiltdError
from tiltd.record.reader import read_log

log = logging.getLogger(__name__)

_TOPICS = (names.TOPIC_TICK, names.TOPIC_MOTOR_STATE, names.TOPIC_EVENTS, names.TOPIC_TELEOP,
           names.TOPIC_ESTIMATE)
NOT_PICK_PHASES = ("idle", "stopped", "estop")    # start-up, after a stop: not the pick
TELEOP_OPS = ("jog", "mode", "phase")             # operator commands that move the palm


TELEOP_PHASE = "teleop"                           # the operator owns the motors


def is_tilt(phase: str | None) -> bool:
    """Whether ``phase`` is (part of) the tilt."""
    return phase is not None and "tilt" in phase.lower()


def tilt_ticks(phases: Sequence[str | None]) -> list[bool]:
    """Per tick, whether it is in the tilt: a tilt phase, or a ``teleop`` stretch entered from
    the slam (by hand the operator tilts between the slam's contact and the tuck)."""
    out, before = [], None
    for phase in phases:
        if phase == TELEOP_PHASE:
            out.append(before == "slam" or is_tilt(before))
        else:
            out.append(is_tilt(phase))
            if phase is not None:
                before = phase
    return out


def is_pick(phase: str | None) -> bool:
    """Whether ``phase`` belongs to the pick (not start-up idling, not a stop)."""
    return phase is not None and phase not in NOT_PICK_PHASES


@dataclass(slots=True)
class RunSummary:
    """What one log says about its run."""

    path: str
    object: str = "?"
    tilt_control: str = "?"
    alpha_deg: float = 90.0                 # angle between the supports
    friction: dict[str, float] = field(default_factory=dict)
    success: bool | None = None
    teleop: bool = False               # driven by an operator (else autonomous)
    phases_known: bool = False         # False: no phase on the ticks, maxima over the log
    max_tau_nm: dict[int, float] = field(default_factory=dict)        # the whole pick
    max_tau_tilt_nm: dict[int, float] = field(default_factory=dict)   # the tilt
    commands: int = 0                  # the paper's "number of commands": the whole pick
    commands_tilt: int = 0             # of which in the tilt
    updates: int = 0                   # control updates (ticks) in the pick
    updates_tilt: int = 0              # of which in the tilt
    pick_t0_ns: int | None = None      # where the pick began (time origin of the plots)
    command_t_ns: list[int] = field(default_factory=list)
    tau_at_command_nm: dict[int, list[float]] = field(default_factory=dict)
    tau_series: dict[int, list[tuple[float, float]]] = field(default_factory=dict)  # (t_s, Nm)
    phases: list[tuple[str, int, int]] = field(default_factory=list)   # (phase, t0_ns, t1_ns)
    path_theta_delta: list[tuple[float, float]] = field(default_factory=list)  # (rad, m)

    @property
    def driven(self) -> str:
        return "teleop" if self.teleop else "autonomous"

    def to_dict(self) -> dict[str, Any]:
        """The run's figures as JSON-safe values (what ``tiltd report --json`` lists)."""
        return {"path": self.path, "object": self.object, "tilt_control": self.tilt_control,
                "driven": self.driven, "success": self.success,
                "phases_known": self.phases_known,
                "max_tau_tilt_nm": {str(k): v for k, v in self.max_tau_tilt_nm.items()},
                "max_tau_pick_nm": {str(k): v for k, v in self.max_tau_nm.items()},
                "commands": self.commands if self.teleop else None,
                "commands_tilt": self.commands_tilt if self.teleop else None,
                "control_updates": self.updates, "control_updates_tilt": self.updates_tilt,
                "phases": [{"phase": p, "duration_s": (b - a) / 1e9} for p, a, b in self.phases]}


@dataclass(frozen=True, slots=True)
class GroupRow:
    """One row of the results table."""

    object: str
    tilt_control: str
    successes: int
    trials: int
    max_tau_mean_nm: dict[int, float]        # over the whole pick
    max_tau_sd_nm: dict[int, float]
    commands_mean: float
    commands_sd: float
    commands_tilt_mean: float
    commands_tilt_sd: float
    driven: str = "teleop"
    max_tau_tilt_mean_nm: dict[int, float] = field(default_factory=dict)
    max_tau_tilt_sd_nm: dict[int, float] = field(default_factory=dict)
    updates_mean: float = math.nan
    updates_sd: float = math.nan
    updates_tilt_mean: float = math.nan
    updates_tilt_sd: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        teleop = self.driven == "teleop"
        return {"object": self.object, "tilt_control": self.tilt_control,
                "driven": self.driven, "successes": self.successes, "trials": self.trials,
                "max_tau_tilt_mean_nm": _keys(self.max_tau_tilt_mean_nm),
                "max_tau_tilt_sd_nm": _keys(self.max_tau_tilt_sd_nm),
                "max_tau_mean_nm": _keys(self.max_tau_mean_nm),
                "max_tau_sd_nm": _keys(self.max_tau_sd_nm),
                "commands_mean": self.commands_mean if teleop else None,
                "commands_sd": self.commands_sd if teleop else None,
                "commands_tilt_mean": self.commands_tilt_mean if teleop else None,
                "commands_tilt_sd": self.commands_tilt_sd if teleop else None,
                "control_updates_mean": self.updates_mean,
                "control_updates_sd": self.updates_sd,
                "control_updates_tilt_mean": self.updates_tilt_mean,
                "control_updates_tilt_sd": self.updates_tilt_sd}


def _keys(d: dict[int, float]) -> dict[str, float]:
    return {str(k): v for k, v in d.items()}


def _ticks_phase(ticks: list[Any]) -> list[tuple[str, int, int]]:
    spans: list[tuple[str, int, int]] = []
    for m in ticks:
        phase = _phase_of(m)
        if phase is None:
            continue
        if spans and spans[-1][0] == phase:
            spans[-1] = (phase, spans[-1][1], m.t_ns)
        else:
            if spans:
                spans[-1] = (spans[-1][0], spans[-1][1], m.t_ns)
            spans.append((phase, m.t_ns, m.t_ns))
    return spans


def _phase_of(m: Any) -> str | None:
    phase = m.message.get("phase") or m.message.get("outputs", {}).get("phase")
    return None if phase is None else str(phase)


def _is_teleop_run(contents: Any) -> bool:
    cls = str((contents.metadata_json("tiltd.controller") or {}).get("class", ""))
    if cls.endswith("ManualController"):
        return True
    return any(m.message.get("reply", {}).get("ok")
               and (m.message.get("command") or {}).get("op") in TELEOP_OPS
               for m in contents.topic(names.TOPIC_TELEOP))


def summarise_run(path: str | Path) -> RunSummary:
    """Read one log and compute its run summary.

    Raises:
        RecordError: the log cannot be read.
    """
    contents = read_log(path, topics=_TOPICS)
    run = RunSummary(str(path))
    meta = contents.metadata_json("tiltd.run") or {}
    config = contents.metadata_json("tiltd.config") or {}
    run.object = str(meta.get("object", config.get("sim", {}).get("scenario", "?")))
    run.tilt_control = str(meta.get("tilt_control", "?"))
    run.alpha_deg = float(meta.get("alpha_deg", 90.0))
    run.friction = {k: float(v) for k, v in dict(meta.get("friction", {})).items()}
    run.teleop = _is_teleop_run(contents)

    ticks = contents.topic(names.TOPIC_TICK)
    tick_t = [m.t_ns for m in ticks]
    tick_phase = [_phase_of(m) for m in ticks]
    run.phases_known = any(p is not None for p in tick_phase)
    run.phases = _ticks_phase(ticks)
    run.updates = sum(1 for p in tick_phase if is_pick(p))
    tick_tilt = tilt_ticks(tick_phase)
    run.updates_tilt = sum(tick_tilt)
    run.pick_t0_ns = next((t for t, p in zip(tick_t, tick_phase, strict=True) if is_pick(p)),
                          None)

    def phase_at(t_ns: int) -> tuple[str | None, bool]:
        """The phase at ``t_ns`` and whether it is in the tilt."""
        i = bisect.bisect_right(tick_t, t_ns) - 1
        return (tick_phase[i], tick_tilt[i]) if i >= 0 else (None, False)

    state_t: list[int] = []
    state_tau: list[dict[int, float]] = []
    states = contents.topic(names.TOPIC_MOTOR_STATE)
    t0 = run.pick_t0_ns if run.pick_t0_ns is not None else (states[0].t_ns if states else 0)
    for i, m in enumerate(states):
        taus = {int(s["motor_id"]): float(s["tau_nm"]) for s in m.message.get("states", [])}
        state_t.append(m.t_ns)
        state_tau.append(taus)
        phase, in_tilt = phase_at(m.t_ns) if run.phases_known else (None, False)
        in_pick = is_pick(phase) or not run.phases_known
        if not in_pick:
            continue
        for motor_id, tau in taus.items():
            run.max_tau_nm[motor_id] = max(run.max_tau_nm.get(motor_id, 0.0), abs(tau))
            if in_tilt:
                run.max_tau_tilt_nm[motor_id] = max(run.max_tau_tilt_nm.get(motor_id, 0.0),
                                                    abs(tau))
            if i % 10 == 0:      # 100 Hz is plenty for a plot
                run.tau_series.setdefault(motor_id, []).append(((m.t_ns - t0) / 1e9, tau))

    events = contents.topic(names.TOPIC_EVENTS)
    for m in events:
        if m.message.get("kind") == "result":
            run.success = bool(m.message.get("detail", {}).get("success"))
    outcome = contents.metadata_json("tiltd.outcome") or {}
    if run.success is None and isinstance(outcome.get("success"), bool):
        run.success = outcome["success"]
    teleop = [m.t_ns for m in contents.topic(names.TOPIC_TELEOP)
              if m.message.get("reply", {}).get("ok")]
    command_events = [m.t_ns for m in events if m.message.get("kind") == "command"]
    tick_commands = [m.t_ns for m in ticks
                     if m.message.get("inputs", {}).get("command") is not None]
    run.command_t_ns = teleop or command_events or tick_commands
    run.commands = len(run.command_t_ns)
    for t_ns in run.command_t_ns:
        i = bisect.bisect_right(state_t, t_ns) - 1
        if i < 0:
            continue
        for motor_id, tau in state_tau[i].items():
            run.tau_at_command_nm.setdefault(motor_id, []).append(tau)
    run.commands_tilt = sum(1 for t in run.command_t_ns if phase_at(t)[1])
    run.path_theta_delta = [(float(m.message["theta_rad"]), float(m.message["delta_m"]))
                            for m in contents.topic(names.TOPIC_ESTIMATE)]
    return run


def _mean_sd(values: Sequence[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def _per_motor(members: Sequence[RunSummary], attr: str
               ) -> tuple[dict[int, float], dict[int, float]]:
    motors = sorted({m for r in members for m in getattr(r, attr)})
    means, sds = {}, {}
    for motor_id in motors:
        means[motor_id], sds[motor_id] = _mean_sd(
            [getattr(r, attr)[motor_id] for r in members if motor_id in getattr(r, attr)])
    return means, sds


def results_table(runs: Sequence[RunSummary]) -> list[GroupRow]:
    """Group runs by (object, tilt control, teleop or autonomous) as in the paper's table."""
    groups: dict[tuple[str, str, str], list[RunSummary]] = {}
    for run in runs:
        groups.setdefault((run.object, run.tilt_control, run.driven), []).append(run)
    rows = []
    for (obj, mode, driven), members in sorted(groups.items()):
        means, sds = _per_motor(members, "max_tau_nm")
        tilt_means, tilt_sds = _per_motor(members, "max_tau_tilt_nm")
        c_mean, c_sd = _mean_sd([float(r.commands) for r in members])
        t_mean, t_sd = _mean_sd([float(r.commands_tilt) for r in members])
        u_mean, u_sd = _mean_sd([float(r.updates) for r in members])
        ut_mean, ut_sd = _mean_sd([float(r.updates_tilt) for r in members])
        rows.append(GroupRow(obj, mode, sum(1 for r in members if r.success),
                             sum(1 for r in members if r.success is not None), means, sds,
                             c_mean, c_sd, t_mean, t_sd, driven, tilt_means, tilt_sds,
                             u_mean, u_sd, ut_mean, ut_sd))
    return rows


def _pm(mean: float, sd: float, spec: str = ".2f") -> str:
    return "-" if math.isnan(mean) else f"{mean:{spec}} ± {sd:{spec}}"


def format_table(rows: Sequence[GroupRow], runs: Sequence[RunSummary] = ()) -> str:
    """The table as text: one line per (object, tilt control, driven).

    Torques are the runs' maxima averaged (± standard deviation) over the tilt and over the
    whole pick; the last columns are the operator commands of a teleoperated run or, for an
    autonomous one, its control updates. Runs whose log has no phases, and runs whose log has
    no outcome (a daemon stopped by hand), are listed below.
    """
    header = (f"{'object':<18} {'tilt control':<13} {'succ/trials':>11}  "
              f"{'tilt: m1 (Nm)':>13} {'m2 (Nm)':>13}  {'pick: m1 (Nm)':>13} {'m2 (Nm)':>13}  "
              f"{'commands (pick / tilt)':<32}")
    lines = [header, "-" * len(header)]
    for r in rows:
        def tau(means: dict[int, float], sds: dict[int, float], motor_id: int) -> str:
            return "-" if motor_id not in means else _pm(means[motor_id], sds[motor_id])
        if r.driven == "teleop":
            count = (f"teleop {_pm(r.commands_mean, r.commands_sd, '.0f')} / "
                     f"{_pm(r.commands_tilt_mean, r.commands_tilt_sd, '.0f')}")
        else:
            count = (f"autonomous: {_pm(r.updates_mean, r.updates_sd, '.0f')} / "
                     f"{_pm(r.updates_tilt_mean, r.updates_tilt_sd, '.0f')} control updates")
        lines.append(
            f"{r.object:<18} {r.tilt_control:<13} {f'{r.successes}/{r.trials}':>11}  "
            f"{tau(r.max_tau_tilt_mean_nm, r.max_tau_tilt_sd_nm, 1):>13} "
            f"{tau(r.max_tau_tilt_mean_nm, r.max_tau_tilt_sd_nm, 2):>13}  "
            f"{tau(r.max_tau_mean_nm, r.max_tau_sd_nm, 1):>13} "
            f"{tau(r.max_tau_mean_nm, r.max_tau_sd_nm, 2):>13}  {count}")
    unphased = [r.path for r in runs if not r.phases_known]
    if unphased:
        lines.append("no phases in these logs, maxima over the whole log: " + ", ".join(unphased))
    unknown = [r.path for r in runs if r.success is None]
    if unknown:
        lines.append("no outcome in these logs (not counted in succ/trials): "
                     + ", ".join(unknown))
    return "\n".join(lines)


def force_closure_map_for(run: RunSummary, n_grid: int = 60) -> tuple[Any, Any, Any] | None:
    """The planner's force-closure map for the run's object, or None.

    Needs ``tiltd.mechanics`` (optional import) and a run object that is in its catalogue;
    friction and support angle come from ``tiltd.run`` metadata (``friction`` =
    ``{mu_a, mu_b, mu_c}``, ``alpha_deg``), defaulting to the catalogue's frictions of the
    object (``mu_support`` at A and B, ``mu_palm`` at C) and 90 degrees. Returns
    ``(theta_rad, delta_m, closed[theta, delta])``.
    """
    try:
        from tiltd.mechanics.force_closure import Friction
        from tiltd.mechanics.maps import force_closure_map, grid_axes
        from tiltd.model.objects import get_object
    except ImportError:
        return None
    try:
        profile = get_object(run.object)
    except (TiltdError, KeyError):
        return None
    mu = {"mu_a": profile.mu_support, "mu_b": profile.mu_support, "mu_c": profile.mu_palm,
          **run.friction}
    theta, delta = grid_axes(profile, n_grid)
    fc = force_closure_map(profile, math.radians(run.alpha_deg),
                           Friction(float(mu["mu_a"]), float(mu["mu_b"]), float(mu["mu_c"])),
                           theta, delta, workers=1)
    return fc.theta_rad, fc.delta_m, fc.closed


def plot_title(runs: Sequence[RunSummary], quantity: str) -> str:
    """``"<objects>, <tilt controls>"`` and, on a second line, ``quantity``: the title of a
    figure of ``runs``."""
    objects = ", ".join(sorted({r.object for r in runs})) or "?"
    modes = ", ".join(sorted({f"{r.tilt_control} ({r.driven})" for r in runs})) or "?"
    return f"{objects}, {modes}\n{quantity}"


def plot_runs(runs: Sequence[RunSummary], out_dir: str | Path) -> list[Path]:
    """Write the report's PNGs into ``out_dir`` (only those the runs have data for); returns
    their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordError(f"{out}: cannot create plot directory: {exc}") from exc
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        written.append(out / name)
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)

    legend = len(runs) <= 8
    motors = sorted({m for r in runs for m in r.tau_series} | {1, 2})[:2]
    teleop = [r for r in runs if r.teleop and any(r.tau_at_command_nm.values())]
    if teleop:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
        for ax, motor_id in zip(axes, motors, strict=True):
            for run in teleop:
                taus = run.tau_at_command_nm.get(motor_id, [])
                ax.plot(range(1, len(taus) + 1), taus, lw=1, label=Path(run.path).stem)
            ax.set_title(f"motor #{motor_id}")
            ax.set_xlabel("operator command number")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("torque (Nm)")
        if legend:
            axes[1].legend(fontsize=7)
        fig.suptitle(plot_title(teleop, "motor torque at each operator command"), fontsize=9)
        save(fig, "torque_vs_command.png")

    timed = [r for r in runs if any(r.tau_series.values())]
    if timed:
        fig, axes = plt.subplots(2, 1, figsize=(10, 5.2), sharex=True)
        for ax, motor_id in zip(axes, motors, strict=True):
            for run in timed:
                series = run.tau_series.get(motor_id, [])
                if series:
                    t_s, tau = zip(*series, strict=True)
                    ax.plot(t_s, tau, lw=0.8, label=Path(run.path).stem)
            if len(timed) == 1 and timed[0].pick_t0_ns is not None:
                t0 = timed[0].pick_t0_ns
                spans = timed[0].phases
                for (_, a, b), tilt in zip(spans, tilt_ticks([p for p, _, _ in spans]),
                                           strict=True):
                    if tilt:
                        ax.axvspan((a - t0) / 1e9, (b - t0) / 1e9, color="0.85", zorder=0)
            ax.set_ylabel(f"motor #{motor_id} torque (Nm)")
            ax.grid(alpha=0.3)
        axes[1].set_xlabel("time since the pick began (s)" if any(
            r.pick_t0_ns is not None for r in timed) else "time since the log began (s)")
        if legend:
            axes[0].legend(fontsize=7)
        shaded = " (tilt shaded)" if len(timed) == 1 else ""
        fig.suptitle(plot_title(timed, f"motor torque over the pick{shaded}"), fontsize=9)
        save(fig, "torque_vs_time.png")

    phased = [r for r in runs if r.phases]
    if phased:
        fig, ax = plt.subplots(figsize=(10, 0.6 * len(phased) + 1.6))
        colours: dict[str, Any] = {}
        cmap = plt.get_cmap("tab10")
        for row, run in enumerate(phased):
            t0 = run.pick_t0_ns if run.pick_t0_ns is not None else run.phases[0][1]
            for phase, a, b in run.phases:
                new = phase not in colours
                colour = colours.setdefault(phase, cmap(len(colours) % 10))
                ax.broken_barh([((a - t0) / 1e9, max(b - a, 1) / 1e9)], (row - 0.4, 0.8),
                               color=colour, label=phase if new else None)
        ax.set_yticks(range(len(phased)), [Path(r.path).stem for r in phased], fontsize=7)
        ax.set_xlabel("time since the pick began (s)")
        ax.set_title(plot_title(phased, "phase timeline"), fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
        save(fig, "phase_timeline.png")

    pathed = [r for r in runs if r.path_theta_delta]
    if pathed:
        fig, ax = plt.subplots(figsize=(6, 4.8))
        fc_map = None
        try:
            fc_map = force_closure_map_for(pathed[0])
        except Exception:  # the map is decoration; the path is the point
            log.warning("force-closure map failed; plotting the path alone", exc_info=True)
        if fc_map is not None:
            theta, delta, closed = fc_map
            ax.contourf([math.degrees(t) for t in theta], [1e3 * d for d in delta],
                        closed.T.astype(float), levels=[0.5, 1.5], colors=["#cfe8cf"])
            ax.plot([], [], color="#cfe8cf", lw=6,
                    label=f"force closure (shaded; {pathed[0].object})")
        for run in pathed:
            th, de = zip(*run.path_theta_delta, strict=True)
            ax.plot([math.degrees(t) for t in th], [1e3 * d for d in de], lw=1,
                    label=Path(run.path).stem)
        ax.set_xlabel(r"tilt $\theta$ (deg)")
        ax.set_ylabel(r"palm contact $\delta$ (mm)")
        quantity = "estimated (θ, δ) path" + (
            "; shaded: force closure" if fc_map is not None else "")
        ax.set_title(plot_title(pathed, quantity), fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        save(fig, "theta_delta_path.png")
    return written
