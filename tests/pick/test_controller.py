"""The controller step is pure: records round-trip through dicts, replay is bit-exact,
operator commands and guards make the right transitions, every command respects limits."""

from __future__ import annotations

import json
import math

import pytest

from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.control.types import ControllerInputs, ControllerOutputs, ControllerState, MotorSample
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd.motor.codec.types import MotorCommand
from tiltd_sim.campaign import default_firmware, mit_torque
from tiltd_sim.plant import PalmPlant

LIMIT_NM = default_firmware().torque_limit_nm   # what the firmware applies at most

ROBOT = load_robot("coaxial-press")  # the first design; the default (scoop) is in test_scoop.py
OBJ = get_object("yoga-block")


@pytest.fixture(scope="module")
def ctl() -> PickController:
    return PickController(ROBOT, OBJ, math.pi / 2, PickParams())


def _run(ctl: PickController, seconds: float) -> list[tuple[dict, dict, dict]]:
    plant = PalmPlant(ROBOT, load_scenario("yoga-90"))
    home = ctl.approach.q[0]
    plant.set_motor_angles((float(home[0]), float(home[1])))
    st = ctl.initial_state(0, (float(home[0]), float(home[1])))
    tau = {1: 0.0, 2: 0.0}
    log = []
    cmd: str | None = "pick"
    for k in range(int(seconds * 1000)):
        s = {i: MotorSample(*plant.joint_state(i), tau[i]) for i in (1, 2)}
        inp = ControllerInputs(k * 1_000_000, s, cmd)
        cmd = None
        before = st.to_dict()
        st, out = ctl.step(st, inp)
        log.append((before, inp.to_dict(), out.to_dict()))
        for i in (1, 2):
            tau[i] = mit_torque(out.commands[i], *plant.joint_state(i), LIMIT_NM)
        plant.step(tau, 0.001)
    return log


def test_records_round_trip_as_json() -> None:
    st = ControllerState(phase="tilt", q_hold=(0.1, 0.2), contact0=(3.0, 0.06))
    assert ControllerState.from_dict(json.loads(json.dumps(st.to_dict()))) == st
    inp = ControllerInputs(5, {1: MotorSample(0.1, 0.2, 0.3)}, "pick")
    assert ControllerInputs.from_dict(json.loads(json.dumps(inp.to_dict()))) == inp


def test_replay_is_bit_exact(ctl: PickController) -> None:
    log = _run(ctl, 4.2)            # slam, contact and the start of the tilt
    phases = {o["phase"] for _, _, o in log}
    assert {"slam", "tilt"} <= phases
    fresh = PickController(ROBOT, OBJ, math.pi / 2, PickParams())
    for before, inp, out in log[::7]:
        _st2, out2 = fresh.step(ControllerState.from_dict(json.loads(json.dumps(before))),
                               ControllerInputs.from_dict(json.loads(json.dumps(inp))))
        assert json.dumps(out2.to_dict()) == json.dumps(out)
        assert ControllerOutputs.from_dict(out).phase == out2.phase


def _inputs(t_ns: int, q: tuple[float, float], dq: float = 0.0,
            cmd: str | None = None) -> ControllerInputs:
    # q in (crank, palm) order; crank is motor 2, palm is motor 1
    return ControllerInputs(t_ns, {2: MotorSample(q[0], dq, 0.0), 1: MotorSample(q[1], 0.0, 0.0)},
                            cmd)


def test_commands_abort_estop_and_refusals(ctl: PickController) -> None:
    st = ctl.initial_state()
    st, out = ctl.step(st, _inputs(0, (0.0, 0.0), cmd="release"))
    assert out.events[0].kind == "refused" and st.phase == "idle"
    st, out = ctl.step(st, _inputs(1_000_000, (0.0, 0.0), cmd="pick"))
    assert st.phase == "slam"
    st, out = ctl.step(st, _inputs(2_000_000, (0.0, 0.0), cmd="abort"))
    assert [e.to_phase for e in out.events] == ["stopping", "stopped"]
    assert out.events[0].reason == "operator abort"
    st, out = ctl.step(st, _inputs(3_000_000, (0.0, 0.0), cmd="estop"))
    assert st.phase == "estop"
    assert all(c.kp == 0.0 and c.t_ff_nm == 0.0 for c in out.commands.values())


def test_runaway_guard_stops(ctl: PickController) -> None:
    st = ctl.initial_state()
    st, _ = ctl.step(st, _inputs(0, (0.0, 0.0), cmd="pick"))
    st, out = ctl.step(st, _inputs(1_000_000, (0.0, 0.0), dq=9.0))
    assert st.phase == "stopped"
    assert "guard" in out.events[0].reason


def test_every_command_is_within_limits(ctl: PickController) -> None:
    st = ControllerState(phase="hold", q_hold=(5.0, -9.0))
    _, out = ctl.step(st, _inputs(0, (0.0, 0.0)))
    for mid, c in out.commands.items():
        j = 0 if mid == ctl.crank_id else 1
        assert ctl.kin.q_min[j] <= c.p_rad <= ctl.kin.q_max[j]
        assert isinstance(c, MotorCommand) and abs(c.t_ff_nm) <= 6.9 and c.kp <= 500


def test_commanded_torque_stays_within_rated(ctl: PickController) -> None:
    """A reference far from the measured angle is pulled in so kp|p - q| + |t_ff| <= 6.9 Nm."""
    st = ControllerState(phase="hold", q_hold=(0.5, -0.5))
    _, out = ctl.step(st, _inputs(0, (0.0, 0.0)))
    for c in out.commands.values():
        assert c.kp * abs(c.p_rad - 0.0) + abs(c.t_ff_nm) <= 6.9 + 1e-9


def test_state_from_an_older_record_takes_defaults_for_newer_fields() -> None:
    d = ControllerState(phase="tilt", ticks=7).to_dict()
    del d["unloaded_ticks"]
    st = ControllerState.from_dict(d)
    assert st.phase == "tilt" and st.ticks == 7 and st.unloaded_ticks == 0
