"""``tiltd replay FILE --sim``: rerun a logged run in the simulator and compare the two logs.

The logged config (attachment ``config.toml``) is loaded with the simulator forced on and
virtual time (``sim.enabled``, ``sim.lockstep``, a ``virtual`` CAN bus), the daemon is built
with the same plug-ins as ``tiltd run`` except teleop (no sockets), and the controller is
wrapped so that tick *k* gets the operator command that tick *k* of the log got (teleop
runs), and the controlled stop is requested on the tick the log's stop began. Autonomous
runs simply rerun their scenario. The new run is recorded (``OUT`` or a temporary file) and
compared tick by tick with the old one: the outcome (last ``result`` event), the phase
sequence, and the motor positions and torques (max |difference| per motor).
"""

from __future__ import annotations

import asyncio
import math
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.errors import RecordError
from tiltd.record.reader import LogContents, read_log

HOLD_CLASS = "tiltd.runtime.controller.HoldController"   # logs of the daemon's own controller


@dataclass(slots=True)
class SimComparison:
    """How the rerun compares with the log."""

    logged_path: str
    sim_path: str
    ticks_logged: int = 0
    ticks_sim: int = 0
    ticks_compared: int = 0
    commands_replayed: int = 0
    outcome_logged: bool | None = None
    outcome_sim: bool | None = None
    phases_logged: list[str] = field(default_factory=list)
    phases_sim: list[str] = field(default_factory=list)
    max_dq_rad: dict[int, float] = field(default_factory=dict)     # max |q_sim - q_logged|
    max_dtau_nm: dict[int, float] = field(default_factory=dict)

    @property
    def same_outcome(self) -> bool:
        return self.outcome_logged == self.outcome_sim and self.phases_logged == self.phases_sim


class _CommandReplayer:
    """Wraps the daemon's controller: logged operator commands in, stop at the logged tick."""

    def __init__(self, inner: Any, commands: Mapping[int, Any], stop_tick: int | None,
                 daemon: Any) -> None:
        self.inner = inner
        self.commands = dict(commands)
        self.stop_tick = stop_tick
        self.daemon = daemon
        self.k = 0
        self.replayed = 0
        from tiltd.record.service import replay_factory_of

        self.replay_factory = replay_factory_of(inner)   # the rerun's log replays as well

    def make_inputs(self, t_ns: int, motors: Mapping[int, Any], command: Any | None) -> Any:
        k = self.k
        self.k += 1
        if k == self.stop_tick and self.daemon.loop is not None:
            self.daemon.loop.request_stop("replay: the log stopped here")
        logged = self.commands.get(k)
        if logged is not None:
            from_dict = getattr(self.inner, "command_from_dict", None)
            command = from_dict(logged) if callable(from_dict) else logged
            self.replayed += 1
        return self.inner.make_inputs(t_ns, motors, command)

    def __getattr__(self, name: str) -> Any:
        # everything else (estimator handles, state snapshots...) is the inner controller's
        return getattr(self.inner, name)

    def initial_state(self, inputs: Any) -> Any:
        return self.inner.initial_state(inputs)

    def step(self, state: Any, inputs: Any) -> tuple[Any, Any]:
        return self.inner.step(state, inputs)


def _phases(contents: LogContents) -> list[str]:
    out: list[str] = []
    for m in contents.topic(names.TOPIC_TICK):
        phase = str(m.message.get("phase", ""))
        if not out or out[-1] != phase:
            out.append(phase)
    return out


def _outcome(contents: LogContents) -> bool | None:
    result = None
    for m in contents.topic(names.TOPIC_EVENTS):
        if m.message.get("kind") == "result":
            result = bool(m.message.get("detail", {}).get("success"))
    return result


def _motor_series(contents: LogContents) -> dict[int, dict[int, tuple[float, float]]]:
    series: dict[int, dict[int, tuple[float, float]]] = {}
    for m in contents.topic(names.TOPIC_MOTOR_STATE):
        tick = int(m.message.get("tick", -1))
        for s in m.message.get("states", []):
            series.setdefault(int(s["motor_id"]), {})[tick] = (float(s["q_rad"]),
                                                               float(s["tau_nm"]))
    return series


def compare_logs(logged: LogContents, sim: LogContents, commands_replayed: int = 0
                 ) -> SimComparison:
    """Tick-by-tick comparison of two run logs."""
    cmp = SimComparison(str(logged.path), str(sim.path), commands_replayed=commands_replayed)
    cmp.ticks_logged = len(logged.topic(names.TOPIC_TICK))
    cmp.ticks_sim = len(sim.topic(names.TOPIC_TICK))
    cmp.outcome_logged, cmp.outcome_sim = _outcome(logged), _outcome(sim)
    cmp.phases_logged, cmp.phases_sim = _phases(logged), _phases(sim)
    a, b = _motor_series(logged), _motor_series(sim)
    common_ticks: set[int] = set()
    for motor_id in sorted(set(a) & set(b)):
        ticks = sorted(set(a[motor_id]) & set(b[motor_id]))
        common_ticks.update(ticks)
        cmp.max_dq_rad[motor_id] = max((abs(a[motor_id][k][0] - b[motor_id][k][0])
                                        for k in ticks), default=math.nan)
        cmp.max_dtau_nm[motor_id] = max((abs(a[motor_id][k][1] - b[motor_id][k][1])
                                         for k in ticks), default=math.nan)
    cmp.ticks_compared = len(common_ticks)
    return cmp


def _commands_by_tick(contents: LogContents) -> tuple[dict[int, Any], int | None]:
    commands: dict[int, Any] = {}
    stop_tick: int | None = None
    for m in contents.topic(names.TOPIC_TICK):
        tick = int(m.message["tick"])
        inputs = m.message.get("inputs", {})
        command = inputs.get("command", inputs.get("operator"))
        if command is not None:
            commands[tick] = command
        if stop_tick is None and m.message.get("mode") == "stopping":
            stop_tick = tick
    return commands, stop_tick


def replay_in_sim(path: str | Path, out: str | Path | None = None) -> SimComparison:
    """Rerun the log's run in the simulator (virtual time) and compare.

    Raises:
        RecordError: the log has no ``config.toml`` attachment or no ticks, or the rerun failed.
    """
    from tiltd.config import load_config
    from tiltd.control.pick import attach as attach_pick
    from tiltd.record import service as record_attach
    from tiltd.runtime.daemon import Daemon
    from tiltd_sim.deploy import build_motors

    logged = read_log(path)
    toml_text = logged.attachments.get("config.toml")
    if toml_text is None:
        raise RecordError(f"{path}: no config.toml attachment: cannot rebuild the run")
    if not logged.topic(names.TOPIC_TICK):
        raise RecordError(f"{path}: no {names.TOPIC_TICK} messages")
    commands, stop_tick = _commands_by_tick(logged)
    if stop_tick is None:
        stop_tick = max(int(m.message["tick"]) for m in logged.topic(names.TOPIC_TICK))
    with tempfile.TemporaryDirectory(prefix="tiltd-replay-") as tmp:
        cfg_path = Path(tmp) / "config.toml"
        cfg_path.write_bytes(toml_text)
        rec_dir = Path(tmp) / "rec"
        cfg = load_config(cfg_path, environ={}, overrides=[
            "sim.enabled=true", "sim.lockstep=true", 'can.interface="virtual"',
            "realtime.sched_fifo=false", "realtime.mlockall=false", "zenoh.enabled=false"])
        cfg = replace(cfg, record=replace(cfg.record, enabled=True, dir=str(rec_dir)))
        daemon = Daemon(cfg, install_signals=False, deploy=build_motors)
        logged_class = logged.metadata.get("tiltd.controller", {}).get("class", "")
        if logged_class != HOLD_CLASS:
            attach_pick(daemon)
        wrapper = _CommandReplayer(daemon.controller, commands, stop_tick, daemon)
        daemon.controller = wrapper
        record_attach.attach(daemon)
        code = asyncio.run(daemon.run(None))
        if code != 0:
            raise RecordError(f"{path}: the simulated rerun failed (exit {code}): "
                              f"{daemon.error}")
        written = sorted(rec_dir.glob("*.mcap"))
        if len(written) != 1:
            raise RecordError(f"{path}: the rerun wrote {len(written)} log files, expected 1")
        produced = written[0]
        if out is not None:
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            produced = Path(produced.replace(out))
        cmp = compare_logs(logged, read_log(produced), wrapper.replayed)
    return cmp
