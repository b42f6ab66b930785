"""The teleop wrapper around the pick (tiltd.control.manual) as a pure function."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest

from tiltd.control.controller import PickController
from tiltd.control.manual import TELEOP, ManualController, ManualOutputs, ManualState
from tiltd.control.types import ControllerInputs, MotorSample
from tiltd.model.robot import load_robot

MS = 1_000_000


@pytest.fixture(scope="module")
def pick() -> PickController:
    from tiltd.model.scenario import load_scenario, resolve_object

    scenario = load_scenario("yoga-90")
    return PickController(load_robot("default"), resolve_object(scenario),
                          scenario.support_angle_rad)


@pytest.fixture
def ctl(pick: PickController) -> ManualController:
    return ManualController(pick, t_range_nm={pick.crank_id: (-18.0, 18.0)})


def motors(ctl: ManualController, q1: float = 0.1, q2: float = -0.2, tau1: float = 0.3,
           tau2: float = 0.5, dq: float = 0.0) -> dict[int, MotorSample]:
    """Samples by id: paper motor 1 (palm role) and motor 2 (crank role)."""
    return {ctl.m1_id: MotorSample(q1, dq, tau1), ctl.m2_id: MotorSample(q2, dq, tau2)}


def run(ctl: ManualController, st: ManualState, commands: list[str | None], t0: int = 0,
        **kw: float) -> tuple[ManualState, list[ManualOutputs]]:
    outs = []
    for i, c in enumerate(commands):
        st, out = ctl.step(st, ctl.make_inputs(t0 + i * MS, motors(ctl, **kw), c))
        outs.append(out)
    return st, outs


def start(ctl: ManualController, **kw: float) -> ManualState:
    return ctl.initial_state(ctl.make_inputs(0, motors(ctl, **kw), None))


def refused(out: ManualOutputs) -> list[str]:
    return [e.reason for e in out.events if e.kind == "refused"]


def test_motor_numbering_by_role(ctl: ManualController) -> None:
    robot = load_robot("default")
    assert ctl.m1_id == robot.motor("palm").motor_id == 1      # position-controlled
    assert ctl.m2_id == robot.motor("crank").motor_id == 2     # the presser


def test_without_teleop_commands_it_is_the_pick(ctl: ManualController,
                                                pick: PickController) -> None:
    inp0 = ctl.make_inputs(0, motors(ctl), None)
    st, ist = ctl.initial_state(inp0), pick.initial_state(inp0)
    for i, c in enumerate([None, None, "pick", None, None, "bogus", None]):
        inp = ctl.make_inputs(i * MS, motors(ctl, q1=0.1 + 0.001 * i), c)
        st, out = ctl.step(st, inp)
        ist, iout = pick.step(ist, inp)
        assert (out.commands, out.phase, out.events) == (iout.commands, iout.phase,
                                                         iout.events)
        assert st.inner == ist
    assert out.phase == "slam"


def test_pos_t_jogs(ctl: ManualController) -> None:
    st = start(ctl)
    st, outs = run(ctl, st, ["jog:m1_pos:+0.04", None, "jog:m2_torque:+0.1",
                             "jog:m2_torque:+0.1"])
    first, last = outs[0], outs[-1]
    assert first.phase == TELEOP and first.jog_mode == "pos_t"
    assert [e.to_phase for e in first.events if e.kind == "transition"] == [TELEOP]
    m1, m2 = last.commands[ctl.m1_id], last.commands[ctl.m2_id]
    assert (m1.p_rad, m1.kp, m1.kd) == (pytest.approx(0.14), 100.0, 2.4)
    # motor 2: constant torque from its measured 0.5 N m, two presses up, no gains
    assert (m2.kp, m2.kd) == (0.0, 0.0)
    assert m2.t_ff_nm == pytest.approx(0.7)
    assert st.jogs == 3


def test_pos_pos_and_toggle(ctl: ManualController) -> None:
    st = start(ctl)
    st, outs = run(ctl, st, ["mode:pos_t", "jog:m2_pos:+0.04", "mode:toggle",
                             "jog:m2_pos:-0.04", "jog:m2_torque:+0.1"])
    assert refused(outs[1]) and "pos_pos" in refused(outs[1])[0]
    assert outs[2].jog_mode == "pos_pos"
    m2 = outs[3].commands[ctl.m2_id]
    assert (m2.p_rad, m2.kp, m2.kd, m2.t_ff_nm) == (pytest.approx(-0.24), 100.0, 2.4, 0.0)
    assert refused(outs[4])                       # torque jogs need POS-T
    st, outs = run(ctl, st, ["mode:toggle"], t0=10 * MS, tau2=0.9)
    assert outs[0].jog_mode == "pos_t"
    assert outs[0].commands[ctl.m2_id].t_ff_nm == pytest.approx(0.9)   # measured: no step
    assert outs[0].commands[ctl.m1_id].p_rad == pytest.approx(0.1)     # m1 unchanged


def test_every_result_clamped(ctl: ManualController, pick: PickController) -> None:
    q_max_palm = float(pick.kin.q_max[1])
    st = start(ctl, q1=q_max_palm - 0.05)
    st, outs = run(ctl, st, ["jog:m1_pos:+0.04"] * 3, q1=q_max_palm - 0.05)
    assert st.m1_ref_rad == q_max_palm
    assert any(e.kind == "limit" for e in outs[-1].events)
    assert max(o.commands[ctl.m1_id].p_rad for o in outs) <= q_max_palm
    st, outs = run(ctl, st, ["jog:m2_torque:+0.1"] * 80, t0=10 * MS)
    # the rated torque (6.9 N m) is tighter than the profile's 18 N m range
    assert st.m2_tau_nm == pick.p.torque_limit_nm
    assert outs[-1].commands[ctl.m2_id].t_ff_nm == pick.p.torque_limit_nm
    narrow = ManualController(pick, t_range_nm={pick.crank_id: (-2.0, 2.0)})
    st2, outs = run(narrow, start(narrow), ["mode:pos_t"] + ["jog:m2_torque:+0.1"] * 40)
    assert st2.m2_tau_nm == 2.0 and outs[-1].commands[ctl.m2_id].t_ff_nm == 2.0


def test_estop_and_abort_reach_the_pick(ctl: ManualController, pick: PickController) -> None:
    st, _ = run(ctl, start(ctl), ["jog:m1_pos:-0.04", None])
    st_e, outs = run(ctl, st, ["estop", None, "jog:m1_pos:-0.04"], t0=5 * MS)
    assert outs[0].phase == "estop" and st_e.inner.phase == "estop"
    assert all(c.kp == 0.0 and c.t_ff_nm == 0.0 and c.kd == pick.p.kd_estop
               for c in outs[1].commands.values())
    assert refused(outs[2]) and outs[2].phase == "estop"
    st_a, outs = run(ctl, st, ["abort", None], t0=5 * MS, q1=0.07, q2=-0.21)
    assert outs[0].phase == "stopped"                     # the pick's controlled stop
    assert st_a.inner.q_hold == (-0.21, 0.07)             # holding where it found them
    assert outs[1].commands[ctl.m1_id].p_rad == pytest.approx(0.07)
    _, outs = run(ctl, st_a, ["reset", "pick"], t0=10 * MS)
    assert [o.phase for o in outs] == ["idle", "slam"]


def test_guard_speed_in_teleop(ctl: ManualController) -> None:
    st, _ = run(ctl, start(ctl), ["jog:m1_pos:-0.04"])
    st, outs = run(ctl, st, [None], t0=2 * MS, dq=9.0)
    assert outs[0].phase == "stopped"
    assert any("guard" in e.reason for e in outs[0].events)


def test_hand_phases(ctl: ManualController, pick: PickController) -> None:
    st, outs = run(ctl, start(ctl), ["phase_bogus_for_pick", "tuck"])
    assert refused(outs[1])                               # tuck from idle: not allowed
    st, outs = run(ctl, st, ["teleop", "lift", "next"], t0=5 * MS)
    assert outs[0].phase == TELEOP
    assert "after a tuck" in refused(outs[1])[0]         # no tuck since the last slam
    assert outs[2].phase == "tuck" and st.inner.stage == ("tip" if ctl.inner.tuck_style == "corner" else "y") and not st.manual
    st, outs = run(ctl, st, ["hold", "idle", "abort", "idle"], t0=10 * MS)
    assert refused(outs[0])                               # hold by hand only from the lift
    assert refused(outs[1])                               # a moving phase: abort first
    assert outs[3].phase == "idle" and st.inner.q_hold == (-0.2, 0.1)
    st, outs = run(ctl, st, ["slam"], t0=20 * MS)
    assert outs[0].phase == "slam" and st.hand_slam


def test_hand_slam_contact_hands_over(ctl: ManualController) -> None:
    st, _ = run(ctl, start(ctl), ["slam"])
    inner = st.inner
    # fake the pick's contact: its slam state on the approach with a big torque residual
    from dataclasses import replace
    st = replace(st, inner=replace(inner, stage="approach", stall_t_ns=-10**9,
                                   contact_ticks=ctl.inner.p.contact_ticks))
    st, outs = run(ctl, st, [None], t0=2 * MS, tau1=5.0, tau2=5.0)
    kinds = [(e.from_phase, e.to_phase) for e in outs[0].events if e.kind == "transition"]
    assert kinds == [("slam", "tilt"), ("tilt", TELEOP)]
    assert st.manual and st.has_contact and st.jog_mode == "pos_pos"
    st, outs = run(ctl, st, ["jog:m1_pos:-0.04"], t0=3 * MS, tau1=5.0, tau2=5.0)
    assert outs[0].phase == TELEOP and outs[0].commands[ctl.m1_id].p_rad < 0.1


def test_malformed_jogs_refused(ctl: ManualController) -> None:
    st = start(ctl)
    for bad in ("jog:m9_pos:+0.04", "jog:m1_pos:nan", "jog:m1_pos", "mode:fast",
                "jog:m1_pos:+0.04:extra"):
        st, outs = run(ctl, st, [bad])
        assert refused(outs[0]), bad
    assert st.jogs == 0 and not st.manual


def test_records_round_trip_and_determinism(ctl: ManualController) -> None:
    st, outs = run(ctl, start(ctl), ["jog:m1_pos:-0.04", "mode:toggle", "jog:m2_pos:+0.04"])
    d = json.loads(json.dumps(st.to_dict()))
    assert ManualState.from_dict(d) == st
    o = json.loads(json.dumps(outs[-1].to_dict()))
    assert ManualOutputs.from_dict(o) == outs[-1]
    inp = ctl.make_inputs(9 * MS, motors(ctl), "jog:m1_pos:+0.04")
    assert ctl.step(st, inp) == ctl.step(ManualState.from_dict(d), inp)


def test_attach_installs_the_wrapper_and_replay_rebuilds_it() -> None:
    from tiltd.config import load_config
    from tiltd.control import pick as attach
    from tiltd.record.service import plugin_replay_controller

    cfg = load_config(None, environ={})
    daemon = types.SimpleNamespace(cfg=cfg, controller=None, run_info=None)
    attach.attach(daemon)
    assert isinstance(daemon.controller, ManualController)
    # the pick's command bound (the default robot's [pick] table keeps it under the rated 6.9)
    lim = daemon.controller.inner.p.torque_limit_nm
    assert lim <= 6.9
    assert daemon.controller.t_range[daemon.controller.m2_id] == (-lim, lim)
    assert daemon.controller.theta_target == daemon.controller.inner.theta_target
    from tiltd.config import to_json
    rc = plugin_replay_controller(json.loads(to_json(cfg)))
    assert (rc.state_cls, rc.inputs_cls) == (ManualState, ControllerInputs)



def test_hand_tuck_ends_in_teleop_until_phase_lift(ctl: ManualController,
                                                   pick: PickController) -> None:
    from dataclasses import replace
    st, outs = run(ctl, start(ctl), ["teleop", "tuck"])
    assert outs[1].phase == "tuck" and st.hand_tuck
    # the tuck's last stage at its end: the pick moves on to its lift ...
    q_lift = pick.tip_plan(0.0, 0.0)[1].q[0]
    st = replace(st, inner=replace(st.inner, stage="tip", sigma=1.0))
    kw = {"q1": float(q_lift[1]), "q2": float(q_lift[0])}
    st, outs = run(ctl, st, [None] * 200, t0=10 * MS, **kw)
    # ... but a tuck by hand hands back to the operator, holding where it ended
    trans = [(e.from_phase, e.to_phase) for o in outs for e in o.events
             if e.kind == "transition"]
    assert trans == [("tuck", "lift"), ("lift", TELEOP)]
    assert outs[-1].phase == TELEOP and st.jog_mode == "pos_pos" and not st.hand_tuck
    # holding on the tuck's last references (its press kept: no force step at the hand-over)
    k = next(i for i, o in enumerate(outs) if o.phase == TELEOP)
    for mid in (ctl.m1_id, ctl.m2_id):
        assert outs[-1].commands[mid].p_rad == pytest.approx(outs[k].commands[mid].p_rad)
    assert (st.m1_ref_rad, st.m2_ref_rad) == (outs[k].commands[ctl.m1_id].p_rad,
                                              outs[k].commands[ctl.m2_id].p_rad)
    st, outs = run(ctl, st, ["lift", None], t0=300 * MS, **kw)
    assert [o.phase for o in outs] == ["lift", "lift"] and not st.manual


def test_replay_factory_follows_the_tilt_mode(pick: PickController) -> None:
    import dataclasses

    from tiltd.config import load_config, to_json
    from tiltd.record.service import motion_replay_controller

    assert ManualController(pick).replay_factory is None       # the default mode
    motion = PickController(pick.robot, pick.geom.obj, pick.geom.alpha,
                            dataclasses.replace(pick.p, mode="motion"), dt_s=pick.dt)
    spec = ManualController(motion).replay_factory
    assert spec == "pick-motion"
    rc = motion_replay_controller(json.loads(to_json(load_config(None, environ={}))))
    rebuilt = rc.step_fn.__self__
    assert isinstance(rebuilt, ManualController) and rebuilt.inner.p.mode == "motion"
    assert rc.state_cls is ManualState


def test_hand_tuck_uses_the_picks_own_first_stage(pick: PickController) -> None:
    import copy
    for style, stage in (("press", "y"), ("corner", "tip")):
        inner = copy.copy(pick)
        inner.tuck_style = style       # what PickController chose at start-up
        ctl = ManualController(inner)
        st, outs = run(ctl, start(ctl), ["teleop", "tuck"])
        assert outs[1].phase == "tuck" and st.inner.stage == stage


def _follow(ctl: ManualController, st: ManualState, q: tuple[float, float], commands: list,
            t0: int) -> tuple[ManualState, list[ManualOutputs], tuple[float, float]]:
    """Ideal motors: each tick they stand where the previous tick's references put them.
    ``q`` is (crank, palm); returns the last angles in the same order."""
    outs = []
    for i, c in enumerate(commands):
        st, out = ctl.step(st, ctl.make_inputs(t0 + i * MS, motors(ctl, q1=q[1], q2=q[0]), c))
        outs.append(out)
        q = (out.commands[ctl.m2_id].p_rad, out.commands[ctl.m1_id].p_rad)
    return st, outs, q


def _after_hand_tuck(ctl: ManualController, pick: PickController,
                     off: tuple[float, float]) -> tuple[ManualState, tuple[float, float]]:
    """A hand tuck that ended (handed back to teleop) ``off`` (crank, palm) from the planned
    start of the lift: where the motors are when the operator asks for the lift."""
    from dataclasses import replace
    st, _ = run(ctl, start(ctl), ["teleop", "tuck"])
    st = replace(st, inner=replace(st.inner, stage="tip", sigma=1.0))
    q0 = pick.tip_plan(0.0, 0.0)[1].q[0]
    q = (float(q0[0]) + off[0], float(q0[1]) + off[1])
    st, outs = run(ctl, st, [None] * 200, t0=10 * MS, q1=q[1], q2=q[0])
    assert outs[-1].phase == TELEOP and st.tucked
    return st, q


def test_hand_lift_starts_where_the_motors_are(ctl: ManualController,
                                               pick: PickController) -> None:
    lift = pick.tip_plan(0.0, 0.0)[1]
    step = pick.p.torque_limit_nm / pick.p.kp_hold      # one torque-limited step (0.06 rad)
    off = (0.15, -0.1)                      # the tuck ended far off the planned lift start
    shift = (off[0] - step, off[1] + step)  # what is left beyond one step, per motor
    st, q = _after_hand_tuck(ctl, pick, off)
    st, outs, q_end = _follow(ctl, st, q, ["next"] + [None] * 6000, t0=100 * MS)
    assert outs[0].phase == "lift"              # "next" after a tuck is the lift
    assert st.lift_offset == pytest.approx(shift)
    # the first references are one step from the motors towards the plan (no jump to it) ...
    first = outs[0].commands
    assert first[ctl.m2_id].p_rad == pytest.approx(q[0] - step, abs=2e-3)
    assert first[ctl.m1_id].p_rad == pytest.approx(q[1] + step, abs=2e-3)
    # ... and the lift is the pick's own (for the scoop: crank +20 deg, palm -40 deg), moved
    phases = [o.phase for o in outs]
    assert "hold" in phases and phases.index("hold") > phases.index("lift")
    want = lift.q[-1] + np.array(shift)
    assert q_end == pytest.approx((float(want[0]), float(want[1])), abs=1e-3)
    assert st.inner.phase == "hold"
    # the state replays: the offset survives to_dict / from_dict
    assert ManualState.from_dict(json.loads(json.dumps(st.to_dict()))) == st
    # release runs the same lift backwards; idle then holds in the motors' own frame
    st, outs, _ = _follow(ctl, st, q_end, ["release"] + [None] * 6000, t0=8000 * MS)
    start_q = lift.q[0] + np.array(shift)
    assert st.inner.phase == "idle" and st.lift_offset == (0.0, 0.0)
    assert st.inner.q_hold == pytest.approx((float(start_q[0]), float(start_q[1])), abs=1e-3)
    assert outs[-1].commands[ctl.m1_id].p_rad == pytest.approx(float(start_q[1]), abs=1e-3)


def test_hand_lift_near_its_start_is_the_picks_own(ctl: ManualController,
                                                   pick: PickController) -> None:
    # a tuck ends pressing the block, a few mrad past the plan: the lift is the pick's as
    # planned (its first reference steps back off the press, as after an autonomous tuck)
    lift = pick.tip_plan(0.0, 0.0)[1]
    st, q = _after_hand_tuck(ctl, pick, (-0.006, 0.002))
    st, outs = run(ctl, st, ["lift", None], t0=100 * MS, q1=q[1], q2=q[0])
    assert [o.phase for o in outs] == ["lift", "lift"] and st.lift_offset == (0.0, 0.0)
    assert outs[1].commands[ctl.m2_id].p_rad == pytest.approx(float(lift.q[0][0]), abs=1e-3)
    assert outs[1].commands[ctl.m1_id].p_rad == pytest.approx(float(lift.q[0][1]), abs=1e-3)


@pytest.mark.parametrize(("off", "why"), [((0.0, -3.0), "limits"), ((-1.0, 0.0), "wall"),
                                          ((0.0, 1.0), "table")])
def test_hand_lift_refused_from_an_unsafe_place(ctl: ManualController, pick: PickController,
                                                off: tuple[float, float], why: str) -> None:
    st, q = _after_hand_tuck(ctl, pick, off)
    st2, outs = run(ctl, st, ["lift"], t0=100 * MS, q1=q[1], q2=q[0])
    assert outs[0].phase == TELEOP and st2.manual and st2.inner.phase == st.inner.phase
    reason = refused(outs[0])[0]
    assert reason.startswith("lift from here refused") and why in reason, reason


def test_state_from_an_older_log_without_the_lift_fields(ctl: ManualController) -> None:
    st = start(ctl)
    d = st.to_dict()
    del d["tucked"], d["lift_offset"]
    assert ManualState.from_dict(d) == st


def test_hand_lift_after_the_picks_own_tuck(ctl: ManualController, pick: PickController) -> None:
    from dataclasses import replace
    # the autonomous pick in its tuck (not a hand tuck); the operator jogs, then lifts by hand
    q0 = pick.tip_plan(0.0, 0.0)[1].q[0]
    kw = {"q1": float(q0[1]), "q2": float(q0[0])}
    st = start(ctl, **kw)
    st = replace(st, inner=replace(st.inner, phase="tuck", stage="tip", t_phase_ns=0,
                                   q_from=(float(q0[0]), float(q0[1]))))
    st, outs = run(ctl, st, [None, "jog:m1_pos:+0.01", "lift"], t0=MS, **kw)
    assert [o.phase for o in outs] == ["tuck", TELEOP, "lift"] and st.tucked
    assert not refused(outs[2])
    # a slam since: no tuck to lift from
    st, outs = run(ctl, st, ["abort", "slam", "teleop", "lift"], t0=10 * MS, **kw)
    assert outs[3].phase == TELEOP and "after a tuck" in refused(outs[3])[0]
