"""The tilt tick's faster forms give the numbers of the forms they stand in for (bit for bit):
the side's known corners, the time law's kept current state, the estimator made once, the
crank's press passed through the clip once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltd.control.controller import PickController
from tiltd.control.estimator import estimate_tilt, tilt_estimator
from tiltd.control.geometry import SceneGeometry, corner_winners
from tiltd.control.phases import PickParams, clip_command
from tiltd.control.trajectories import TimeLaw
from tiltd.control.types import ControllerInputs, ControllerState, MotorSample
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.motor.codec.types import MotorCommand

RNG = np.random.default_rng(11)


@pytest.mark.parametrize(("name", "angle_deg", "pivot"), [
    ("yoga-block", 90.0, "A"), ("beverage-container", 90.0, "B"),
    ("beverage-container", 80.0, "A"), ("steel-box-4", 61.0, "A"), ("yoga-block", 104.0, "B")])
def test_side_with_known_corners_is_side_frame_f(name: str, angle_deg: float,
                                                 pivot: str) -> None:
    geom = SceneGeometry(get_object(name), math.radians(angle_deg), pivot=pivot)
    side = geom.side_point_dir_fn()
    bounds, winners = corner_winners(geom._corners_f, geom._wall_normal_f)
    assert len(bounds) == 2 * len(winners) >= 8 and bounds == sorted(bounds)
    ths = RNG.uniform(-3.3, 3.3, 3000).tolist()
    for b in bounds:                   # either side of every run's ends, down to one ulp
        ths += [b + k * 1e-7 for k in range(-3, 4)]
        ths += [math.nextafter(b, -9.0), math.nextafter(b, 9.0)]
    for th in ths:
        assert repr(side(th)) == repr(geom.side_frame_f(th)[:4])
    assert all(math.isnan(x) for x in side(math.nan))


def test_corner_winners_leave_close_corners_to_the_loop() -> None:
    square = ((0.0, 0.0), (0.1, 0.0), (0.1, 0.1), (0.0, 0.1))
    assert corner_winners(square, (1.0, 0.0))[0]
    assert corner_winners(((0.0, 0.0), (5e-5, 0.0), (0.1, 0.1), (0.0, 0.1)), (1.0, 0.0)) \
        == ([], [])
    # a corner given twice: equal numbers (the loop keeps the first), no tie to keep from
    assert corner_winners(((0.0, 0.0), (0.0, 0.0), (0.1, 0.1)), (1.0, 0.0))[0]


def test_step1_with_its_kept_state_is_a_fresh_law() -> None:
    law = TimeLaw(1, 0.001)
    s = (0.0, 0.0, 0.0)
    for k in range(4000):
        v = 1.0 / (2.5 if k < 1200 else 4.0)        # the limits change
        target = 1.0 if k < 3000 else 0.5           # and the target
        if k % 700 == 350:
            s = (s[0], 0.0, 0.0)                     # a state not the law's last (a wait)
        got = law.step1(s[0], s[1], s[2], target, v, 4 * v, 40 * v)
        want = TimeLaw(1, 0.001).step1(s[0], s[1], s[2], target, v, 4 * v, 40 * v)
        assert repr(got) == repr(want)
        s = got[:3]
    # equal floats that are other objects: the state is set, the same numbers
    assert law.step1(float(repr(s[0])), s[1], s[2], 0.5, 0.25, 1.0, 10.0) == \
        TimeLaw(1, 0.001).step1(s[0], s[1], s[2], 0.5, 0.25, 1.0, 10.0)


@pytest.mark.parametrize("name", ["yoga-block", "beverage-container"])
def test_tilt_estimator_is_estimate_tilt(name: str) -> None:
    ctl = PickController(load_robot(), get_object(name), math.pi / 2)
    fn = tilt_estimator(ctl.kin, ctl.geom)
    path = ctl.tilt_path
    c0, d0 = ctl.contact_at_rest(path.q[0])
    for _ in range(300):
        i = int(RNG.integers(0, len(path.sigma)))
        q = (float(path.q[i, 0] + RNG.normal(0.0, 0.01)),
             float(path.q[i, 1] + RNG.normal(0.0, 0.01)))
        guess = float(path.theta_rad[i] + RNG.normal(0.0, 0.05))
        assert repr(fn(q, guess, d0, c0)) == repr(estimate_tilt(ctl.kin, ctl.geom, q, guess,
                                                                 d0, c0))
        assert repr(fn(q, guess, 0.0, None)) == repr(estimate_tilt(ctl.kin, ctl.geom, q,
                                                                    guess))


def test_motion_force_press_is_clipped_as_made() -> None:
    ctl = PickController(load_robot(), get_object("yoga-block"), math.pi / 2,
                         PickParams(mode="motion-force"))
    q0 = ctl.tilt_path.q[0]
    c0, d0 = ctl.contact_at_rest(q0)
    st = ControllerState(phase="tilt", q_from=(float(q0[0]), float(q0[1])),
                         contact0=(c0, d0), delta_est=d0, stall_q=float(q0[1]))
    press = MotorCommand(0.0, 0.0, 0.0, 0.0, ctl.press_sign * ctl.p.press_tau_nm)
    lo, hi = ctl._limits[ctl.crank_id]
    for k in range(20):
        q = (float(q0[0] + RNG.normal(0.0, 0.003)), float(q0[1] + RNG.normal(0.0, 0.003)))
        dq = float(RNG.normal(0.0, 0.5))
        inp = ControllerInputs(k * 1_000_000, {ctl.crank_id: MotorSample(q[0], dq, 0.1),
                                               ctl.palm_id: MotorSample(q[1], 0.0, 0.1)})
        st, out = ctl.step(st, inp)
        assert st.phase == "tilt"
        assert out.commands[ctl.crank_id] == clip_command(press, lo, hi, ctl.p, q[0], dq)
    # a smaller torque limit (other params): clipped again
    ctl.p = PickParams(mode="motion-force", torque_limit_nm=0.3)
    st, out = ctl.step(st, ControllerInputs(99_000_000, inp.motors))
    assert out.commands[ctl.crank_id].t_ff_nm == pytest.approx(math.copysign(0.3, ctl.press_sign))


def test_time_law_table_gives_the_computed_steps_and_stays_fixed() -> None:
    law, plain = TimeLaw(1, 0.001), TimeLaw(1, 0.001)
    n = law.prefill([(0.25, 1.0, 10.0), (0.4, 1.6, 16.0)])
    assert 3000 < n == len(law._memo or {}) < 8000          # two paths from rest, to the end
    for v in (0.25, 0.4, 0.5):                              # 0.5: not in the table
        s = (0.0, 0.0, 0.0)
        for k in range(5000):
            if k == 1000:
                s = (s[0], 0.0, 0.0)                         # off the path (a wait)
            got = law.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v)
            assert repr(got) == repr(plain.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v))
            s = got[:3]
    assert len(law._memo or {}) == n                         # nothing added on the ticks


def test_controller_time_law_table_holds_every_phase_from_rest() -> None:
    ctl = PickController(load_robot(), get_object("yoga-block"), math.pi / 2,
                         time_law_table=True)
    memo = ctl._law1._memo or {}
    p = ctl.p
    for d in (1.5, p.approach_s, p.tilt_s, p.tuck_s, p.corner_tuck_s, p.tuck_tip_s, p.lift_s):
        v = 1.0 / d
        assert ctl._law1.step1(0.0, 0.0, 0.0, 1.0, v, 4.0 * v, 40.0 * v) is \
            memo[(0.001, 0.0, 0.0, 0.0, 1.0, v, 4.0 * v, 40.0 * v, 1.0, 1.0, 1.0)]
