"""A small deterministic controller and plant that speak the recording contract.

Recording, replay and reports are built and tested against these, not against the pick's
controller, so they work before the pick does and keep working when it changes. The controller
follows the protocol of ``tiltd.record.replay`` (pure ``step(state, inputs)``, frozen
dataclasses with ``to_dict``/``from_dict``); ``simulate`` drives it against two inertias and
records one tick exactly as the daemon must (see ``tiltd.record.schemas``).

Replay factory: ``toy`` (gains from config key ``toy``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from tiltd import names
from tiltd.record.writer import Recorder

PHASES = ("approach", "tilt", "tuck", "lift", "done")
MOTOR_IDS = (1, 2)


@dataclass(frozen=True, slots=True)
class ToyState:
    tick: int = 0
    phase: str = "approach"
    integral: tuple[float, float] = (0.0, 0.0)     # integrated position error, rad*s

    def to_dict(self) -> dict[str, Any]:
        return {"tick": self.tick, "phase": self.phase, "integral": list(self.integral)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ToyState:
        i1, i2 = d["integral"]
        return cls(int(d["tick"]), str(d["phase"]), (float(i1), float(i2)))


@dataclass(frozen=True, slots=True)
class ToyInputs:
    t_ns: int
    q_rad: tuple[float, float]
    dq_rad_s: tuple[float, float]
    operator: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, "q_rad": list(self.q_rad), "dq_rad_s": list(self.dq_rad_s),
                "operator": self.operator}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ToyInputs:
        q1, q2 = d["q_rad"]
        v1, v2 = d["dq_rad_s"]
        return cls(int(d["t_ns"]), (float(q1), float(q2)), (float(v1), float(v2)),
                   d.get("operator"))


@dataclass(frozen=True, slots=True)
class ToyOutputs:
    commands: dict[int, dict[str, float]]
    phase: str
    theta_rad: float
    delta_m: float
    events: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"commands": {str(k): dict(v) for k, v in self.commands.items()},
                "phase": self.phase, "estimate": {"theta_rad": self.theta_rad,
                                                  "delta_m": self.delta_m},
                "events": list(self.events)}


@dataclass(frozen=True, slots=True)
class ToyController:
    """PI position control of two motors along a phase-wise ramp, as torque feed-forward."""

    kp: float = 8.0            # Nm/rad
    ki: float = 2.0            # Nm/(rad*s)
    kd: float = 0.3            # Nm*s/rad, sent to the motor's MIT law
    dt_s: float = 0.001
    ticks_per_phase: int = 250

    def initial_state(self, inputs: ToyInputs | None = None) -> ToyState:
        return ToyState()

    def target(self, tick: int) -> tuple[float, float]:
        s = tick * self.dt_s
        return 0.5 * math.sin(0.7 * s), 0.3 * (1.0 - math.cos(0.9 * s))

    def step(self, state: ToyState, inputs: ToyInputs) -> tuple[ToyState, ToyOutputs]:
        target = self.target(state.tick)
        err = (target[0] - inputs.q_rad[0], target[1] - inputs.q_rad[1])
        integral = (state.integral[0] + err[0] * self.dt_s, state.integral[1] + err[1] * self.dt_s)
        commands = {}
        for i, motor_id in enumerate(MOTOR_IDS):
            tau = self.kp * err[i] + self.ki * integral[i]
            commands[motor_id] = {"p_rad": target[i], "v_rad_s": 0.0, "kp": 0.0, "kd": self.kd,
                                  "t_ff_nm": tau}
        index = min(state.tick // self.ticks_per_phase, len(PHASES) - 1)
        phase = PHASES[index]
        events: list[dict[str, Any]] = []
        if phase != state.phase:
            events.append({"kind": "phase", "phase": phase})
        if phase == "tilt" and state.tick % 10 == 0:
            events.append({"kind": "command", "phase": phase})
        theta = max(0.0, min(1.2, inputs.q_rad[0]))
        delta = 0.05 * max(0.0, 1.0 - theta / 1.2)
        new_state = ToyState(state.tick + 1, phase, integral)
        return new_state, ToyOutputs(commands, phase, theta, delta, events)

    # replay protocol
    def state_from_dict(self, d: Mapping[str, Any]) -> ToyState:
        return ToyState.from_dict(d)

    def inputs_from_dict(self, d: Mapping[str, Any]) -> ToyInputs:
        return ToyInputs.from_dict(d)


def make_controller(config: Mapping[str, Any] | None = None) -> ToyController:
    """Replay factory: a ToyController with gains from ``config["toy"]``."""
    gains = dict((config or {}).get("toy", {}))
    base = ToyController()
    return ToyController(kp=float(gains.get("kp", base.kp)), ki=float(gains.get("ki", base.ki)),
                         kd=float(gains.get("kd", base.kd)))


class ToyRun:
    """The toy controller on two inertias, recording each tick the daemon's way."""

    def __init__(self, recorder: Recorder, controller: ToyController | None = None,
                 raw_frames: bool = True) -> None:
        self.recorder = recorder
        self.ctl = controller or ToyController()
        self.state = self.ctl.initial_state()
        self.raw_frames = raw_frames
        self.q = [0.0, 0.0]
        self.dq = [0.0, 0.0]
        self.k = 0
        self.inertia = 0.01     # kg*m^2 at the output shaft

    def tick(self, t_ns: int, dt_s: float = 0.001) -> None:
        """One control tick at ``t_ns``: step, record every per-tick topic, advance the plant."""
        rec, k, q, dq = self.recorder, self.k, self.q, self.dq
        inputs = ToyInputs(t_ns, (q[0], q[1]), (dq[0], dq[1]),
                           {"op": "jog", "id": k} if k % 100 == 50 else None)
        snapshot = rec.snapshot_due(t_ns)
        before = self.state
        self.state, out = self.ctl.step(before, inputs)
        tick: dict[str, Any] = {"t_ns": t_ns, "tick": k, "inputs": inputs.to_dict(),
                                "outputs": out.to_dict(), "phase": out.phase,
                                "timing": {"wake_late_ns": 12_000, "exchange_ns": 410_000,
                                           "step_ns": 35_000}}
        if snapshot:
            tick["state"] = before.to_dict()
        rec.record(names.TOPIC_TICK, t_ns, tick)
        taus = []
        for i, motor_id in enumerate(MOTOR_IDS):
            c = out.commands[motor_id]
            taus.append(c["t_ff_nm"] + c["kd"] * (c["v_rad_s"] - dq[i]))
        rec.record(names.TOPIC_MOTOR_CMD, t_ns, {"t_ns": t_ns, "tick": k, "commands": [
            {"motor_id": m, **out.commands[m]} for m in MOTOR_IDS]})
        for i in range(2):
            dq[i] += taus[i] / self.inertia * dt_s
            q[i] += dq[i] * dt_s
        rec.record(names.TOPIC_MOTOR_STATE, t_ns, {"t_ns": t_ns, "tick": k, "states": [
            {"motor_id": m, "q_rad": q[i], "dq_rad_s": dq[i], "tau_nm": taus[i],
             "temperature_c": 31.0, "error_code": 0, "t_ns": t_ns + 400_000, "missed": 0}
            for i, m in enumerate(MOTOR_IDS)]})
        if self.raw_frames:
            rec.record(names.TOPIC_CAN_RAW, t_ns, {"t_ns": t_ns, "tick": k, "frames": [
                {"dir": d, "arbitration_id": m, "data_hex": "7fff7ff000000fff",
                 "t_ns": t_ns + (0 if d == "tx" else 400_000)}
                for m in MOTOR_IDS for d in ("tx", "rx")]})
        rec.record(names.TOPIC_ESTIMATE, t_ns, {"t_ns": t_ns, "theta_rad": out.theta_rad,
                                                "delta_m": out.delta_m})
        for ev in out.events:
            rec.record(names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, **ev})
        if inputs.operator is not None:
            rec.record(names.TOPIC_TELEOP, t_ns, {"t_ns": t_ns, "sender": "toy",
                                                  "command": inputs.operator,
                                                  "reply": {"ok": True}})
        if k % 10 == 0:
            rec.record(names.TOPIC_TELEMETRY, t_ns, {"t_ns": t_ns, "phase": out.phase,
                                                     "q_rad": list(q)})
        self.k = k + 1

    def finish(self, t_ns: int, success: bool = True) -> None:
        """Record the run's result event."""
        self.recorder.record(names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, "kind": "result",
                                                        "detail": {"success": success}})


def simulate(recorder: Recorder, n_ticks: int, controller: ToyController | None = None,
             t0_ns: int = 0, dt_ns: int = 1_000_000, raw_frames: bool = True,
             success: bool = True) -> ToyState:
    """Run ``n_ticks`` of ``ToyRun`` in virtual time (as fast as possible) and finish."""
    run = ToyRun(recorder, controller, raw_frames)
    for k in range(n_ticks):
        run.tick(t0_ns + k * dt_ns, dt_ns / 1e9)
    run.finish(t0_ns + n_ticks * dt_ns, success)
    return run.state


from tiltd.record import replay

replay.register_factory("toy", make_controller)   # logs written here name it "toy"
