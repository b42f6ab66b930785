"""``tiltd report``: the paper's results table and figures from one or many run logs.

Per run (one MCAP file): the outcome (the last ``/tiltd/events`` ``"result"`` event,
``detail.success``, else ``success`` in the ``tiltd.outcome`` metadata), the maximum |torque| of each motor (``/tiltd/motor/state``), the number of
commands (accepted ``/tiltd/teleop`` commands, or ``"command"`` events for autonomous runs),
the phase timeline (``phase`` of ``/tiltd/tick``) and the (theta, delta) path
(``/tiltd/estimate``). Runs group by (object, tilt control) from the ``tiltd.run`` metadata
(keys ``object``, ``tilt_control``) like the paper's table (Fig. 5c).

Plots (PNG, matplotlib Agg): torque of both motors against command number (the paper's
Fig. 5b) and against time, the phase timeline, and the (theta, delta) path, over the planner's force-closure map
of the first run's object when ``tiltd.mechanics`` knows it (optional import: see
``force_closure_map_for``).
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


@dataclass(slots=True)
class RunSummary:
    """What one log says about its run."""

    path: str
    object: str = "?"
    tilt_control: str = "?"
    alpha_deg: float = 90.0                 # angle between the supports
    friction: dict[str, float] = field(default_factory=dict)
    success: bool | None = None
    max_tau_nm: dict[int, float] = field(default_factory=dict)
    commands: int = 0                  # the paper's "number of commands": the whole pick
    commands_tilt: int = 0             # of which during a phase named like "tilt"
    command_t_ns: list[int] = field(default_factory=list)
    tau_at_command_nm: dict[int, list[float]] = field(default_factory=dict)
    tau_series: dict[int, list[tuple[float, float]]] = field(default_factory=dict)  # (t_s, Nm)
    phases: list[tuple[str, int, int]] = field(default_factory=list)   # (phase, t0_ns, t1_ns)
    path_theta_delta: list[tuple[float, float]] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class GroupRow:
    """One row of the results table."""

    object: str
    tilt_control: str
    successes: int
    trials: int
    max_tau_mean_nm: dict[int, float]
    max_tau_sd_nm: dict[int, float]
    commands_mean: float
    commands_sd: float
    commands_tilt_mean: float
    commands_tilt_sd: float


def _ticks_phase(ticks: list[Any]) -> list[tuple[str, int, int]]:
    spans: list[tuple[str, int, int]] = []
    for m in ticks:
        phase = m.message.get("phase") or m.message.get("outputs", {}).get("phase")
        if phase is None:
            continue
        if spans and spans[-1][0] == phase:
            spans[-1] = (phase, spans[-1][1], m.t_ns)
        else:
            if spans:
                spans[-1] = (spans[-1][0], spans[-1][1], m.t_ns)
            spans.append((str(phase), m.t_ns, m.t_ns))
    return spans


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

    state_t: list[int] = []
    state_tau: list[dict[int, float]] = []
    for i, m in enumerate(contents.topic(names.TOPIC_MOTOR_STATE)):
        taus = {int(s["motor_id"]): float(s["tau_nm"]) for s in m.message.get("states", [])}
        state_t.append(m.t_ns)
        state_tau.append(taus)
        for motor_id, tau in taus.items():
            run.max_tau_nm[motor_id] = max(run.max_tau_nm.get(motor_id, 0.0), abs(tau))
            if i % 10 == 0:      # 100 Hz is plenty for a plot
                run.tau_series.setdefault(motor_id, []).append(
                    ((m.t_ns - state_t[0]) / 1e9, tau))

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
    ticks = contents.topic(names.TOPIC_TICK)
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

    run.phases = _ticks_phase(ticks)
    tilt_spans = [(a, b) for phase, a, b in run.phases if "tilt" in phase.lower()]
    run.commands_tilt = sum(1 for t in run.command_t_ns
                            if any(a <= t <= b for a, b in tilt_spans))
    run.path_theta_delta = [(float(m.message["theta_rad"]), float(m.message["delta_m"]))
                            for m in contents.topic(names.TOPIC_ESTIMATE)]
    return run


def _mean_sd(values: Sequence[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def results_table(runs: Sequence[RunSummary]) -> list[GroupRow]:
    """Group runs by (object, tilt control) as in the paper's table."""
    groups: dict[tuple[str, str], list[RunSummary]] = {}
    for run in runs:
        groups.setdefault((run.object, run.tilt_control), []).append(run)
    rows = []
    for (obj, mode), members in sorted(groups.items()):
        motors = sorted({m for r in members for m in r.max_tau_nm})
        means, sds = {}, {}
        for motor_id in motors:
            means[motor_id], sds[motor_id] = _mean_sd(
                [r.max_tau_nm[motor_id] for r in members if motor_id in r.max_tau_nm])
        c_mean, c_sd = _mean_sd([float(r.commands) for r in members])
        t_mean, t_sd = _mean_sd([float(r.commands_tilt) for r in members])
        rows.append(GroupRow(obj, mode, sum(1 for r in members if r.success),
                             sum(1 for r in members if r.success is not None), means, sds,
                             c_mean, c_sd, t_mean, t_sd))
    return rows


def format_table(rows: Sequence[GroupRow]) -> str:
    """The table as text (one line per object and tilt control)."""
    header = (f"{'object':<16} {'tilt control':<14} {'succ/trials':>11}  "
              f"{'max torque m1 (Nm)':>18}  {'max torque m2 (Nm)':>18}  {'commands':>12}  "
              f"{'in tilt':>10}")
    lines = [header, "-" * len(header)]
    for r in rows:
        def tau(motor_id: int, row: GroupRow = r) -> str:
            if motor_id not in row.max_tau_mean_nm:
                return "-"
            return f"{row.max_tau_mean_nm[motor_id]:.2f} ± {row.max_tau_sd_nm[motor_id]:.2f}"
        lines.append(f"{r.object:<16} {r.tilt_control:<14} {f'{r.successes}/{r.trials}':>11}  "
                     f"{tau(1):>18}  {tau(2):>18}  "
                     f"{f'{r.commands_mean:.0f} ± {r.commands_sd:.0f}':>12}  "
                     f"{f'{r.commands_tilt_mean:.0f} ± {r.commands_tilt_sd:.0f}':>10}")
    return "\n".join(lines)


def force_closure_map_for(run: RunSummary, n_grid: int = 60) -> tuple[Any, Any, Any] | None:
    """The planner's force-closure map for the run's object, or None.

    Needs ``tiltd.mechanics`` (optional import) and a run object that is in its catalogue;
    friction and support angle come from ``tiltd.run`` metadata (``friction`` =
    ``{mu_a, mu_b, mu_c}``, ``alpha_deg``), defaulting to the paper's planning figure
    (0.1 at A and B, 0.2 at C, 90 degrees). Returns ``(theta_rad, delta_m, closed[theta, delta])``.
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
    mu = {"mu_a": 0.1, "mu_b": 0.1, "mu_c": 0.2, **run.friction}
    theta, delta = grid_axes(profile, n_grid)
    fc = force_closure_map(profile, math.radians(run.alpha_deg),
                           Friction(float(mu["mu_a"]), float(mu["mu_b"]), float(mu["mu_c"])),
                           theta, delta, workers=1)
    return fc.theta_rad, fc.delta_m, fc.closed


def plot_runs(runs: Sequence[RunSummary], out_dir: str | Path) -> list[Path]:
    """Write the report's PNGs into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordError(f"{out}: cannot create plot directory: {exc}") from exc
    written: list[Path] = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, motor_id in zip(axes, (1, 2), strict=True):
        for run in runs:
            taus = run.tau_at_command_nm.get(motor_id, [])
            ax.plot(range(1, len(taus) + 1), taus, lw=1, label=Path(run.path).stem)
        ax.set_title(f"motor #{motor_id}")
        ax.set_xlabel("command number")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("torque (Nm)")
    if len(runs) <= 8:
        axes[1].legend(fontsize=7)
    fig.tight_layout()
    written.append(out / "torque_vs_command.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, motor_id in zip(axes, (1, 2), strict=True):
        for run in runs:
            series = run.tau_series.get(motor_id, [])
            if series:
                t_s, tau = zip(*series, strict=True)
                ax.plot(t_s, tau, lw=0.8, label=Path(run.path).stem)
        ax.set_ylabel(f"motor #{motor_id} torque (Nm)")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("time since start (s)")
    if len(runs) <= 8:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    written.append(out / "torque_vs_time.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 0.6 * len(runs) + 1.5))
    colours: dict[str, Any] = {}
    cmap = plt.get_cmap("tab10")
    for row, run in enumerate(runs):
        t0 = run.phases[0][1] if run.phases else 0
        for phase, a, b in run.phases:
            new = phase not in colours
            colour = colours.setdefault(phase, cmap(len(colours) % 10))
            ax.broken_barh([((a - t0) / 1e9, max(b - a, 1) / 1e9)], (row - 0.4, 0.8),
                           color=colour, label=phase if new else None)
    ax.set_yticks(range(len(runs)), [Path(r.path).stem for r in runs], fontsize=7)
    ax.set_xlabel("time since start (s)")
    ax.set_title("phase timeline")
    if colours:
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    written.append(out / "phase_timeline.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    fc_map = None
    if runs:
        try:
            fc_map = force_closure_map_for(runs[0])
        except Exception:  # the map is decoration; the path is the point
            log.warning("force-closure map failed; plotting the path alone", exc_info=True)
    if fc_map is not None:
        theta, delta, closed = fc_map
        ax.contourf(theta, delta, closed.T.astype(float), levels=[0.5, 1.5],
                    colors=["#cfe8cf"])
        ax.plot([], [], color="#cfe8cf", lw=6, label=f"force closure ({runs[0].object})")
    for run in runs:
        if run.path_theta_delta:
            th, de = zip(*run.path_theta_delta, strict=True)
            ax.plot(th, de, lw=1, label=Path(run.path).stem)
    ax.set_xlabel("theta (rad)")
    ax.set_ylabel("delta (m)")
    ax.set_title("(theta, delta) path" + (" over force-closure map" if fc_map else ""))
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out / "theta_delta_path.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written
