"""The tick's plain-float forms give the very numbers of the array forms they stand in for
(bit for bit: replay and the campaigns' results depend on it)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from tiltd.control.controller import PickController
from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams, clip_command
from tiltd.control.plan import JointPath, PickPlanner
from tiltd.control.trajectories import Interp1, PathTable, TimeLaw
from tiltd.model.kinematics import Kinematics
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd.motor.codec.types import MotorCommand
from tiltd_sim.campaign import default_firmware, mit_torque
from tiltd_sim.plant import PalmPlant
from tiltd_sim.scene import MotorMechanics

RNG = np.random.default_rng(7)


def _paths() -> list[JointPath]:
    out = []
    for n in (2, 3, 40, 120):
        for uniform in (True, False):
            sig = (np.linspace(0.0, 1.0, n) if uniform
                   else np.r_[0.0, np.sort(RNG.uniform(0.0, 1.0, n - 2)), 1.0])
            out.append(JointPath("p", sig, RNG.normal(size=(n, 2)), np.zeros(n)))
    return out


@pytest.mark.parametrize("path", _paths())
def test_path_table_is_joint_path_bit_for_bit(path: JointPath) -> None:
    tb = PathTable(path)
    xs = np.r_[RNG.uniform(-0.2, 1.2, 400), path.sigma, np.nextafter(path.sigma, 2.0),
               np.nextafter(path.sigma, -1.0)]
    for s in xs.tolist():
        a, b = path.at(s), tb.at(s)
        assert (a[0], a[1]) == b
        k, m = path.slope(s), tb.slope(s)
        assert (k[0], k[1]) == m
        assert tb.at_slope(s) == (*b, *m) == path.at_slope(s)


def test_path_table_refuses_a_repeated_parameter() -> None:
    path = JointPath("p", np.array([0.0, 0.5, 0.5, 1.0]), np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="strictly increasing"):
        PathTable(path)


def test_interp1_is_np_interp_bit_for_bit() -> None:
    xs = np.r_[0.0, np.sort(RNG.uniform(0.0, 1.0, 30)), 1.0]
    ys = RNG.normal(size=len(xs))
    f = Interp1(xs, ys)
    for x in np.r_[RNG.uniform(-0.5, 1.5, 500), xs].tolist():
        assert f(x) == float(np.interp(x, xs, ys))


def test_time_law_step1_is_step() -> None:
    a, b = TimeLaw(1, 0.001), TimeLaw(1, 0.001)
    s = (0.0, 0.0, 0.0)
    for k in range(6000):
        v = 1.0 / (2.5 if k < 1500 else 4.0)        # the limits change half way
        p, pv, pa, done = a.step([s[0]], [s[1]], [s[2]], [1.0], [v], [4 * v], [40 * v])
        got = b.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v)
        assert got == (p[0], pv[0], pa[0], done)
        s = got[:3]
    assert s[0] == pytest.approx(1.0)


def test_time_law_memo_gives_the_computed_steps() -> None:
    memo: dict[tuple[float, ...], tuple[float, float, float, bool]] = {}
    plain, kept, again = TimeLaw(1, 0.001), TimeLaw(1, 0.001, memo), TimeLaw(1, 0.001, memo)
    for law in (kept, again):                       # the second run reads the first's steps
        s = (0.0, 0.0, 0.0)
        for k in range(3000):
            v = 1.0 / (2.5 if k < 1500 else 4.0)
            want = plain.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v)
            got = law.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v)
            assert repr(got) == repr(want)
            s = got[:3]
    assert 0 < len(memo) <= 3000
    # zeros of either sign are told apart: the start from rest (0.0, 0.0, 0.0) is kept, and
    # -0.0 for the speed gets its own entry
    assert kept.step1(0.0, -0.0, 0.0, 1.0, 0.4, 1.6, 16.0) == \
        plain.step1(0.0, -0.0, 0.0, 1.0, 0.4, 1.6, 16.0)
    assert len({k for k in memo if k[1:4] == (0.0, 0.0, 0.0) and k[5] == 0.4}) == 2


@pytest.mark.parametrize(("name", "angle_deg", "pivot"), [
    ("yoga-block", 90.0, "A"), ("beverage-container", 90.0, "B"), ("beverage-container", 80.0, "A"),
    ("steel-box-4", 61.0, "A")])
def test_side_point_dir_fn_is_side_frame_f(name: str, angle_deg: float, pivot: str) -> None:
    geom = SceneGeometry(get_object(name), math.radians(angle_deg), pivot=pivot)
    side = geom.side_point_dir_fn()
    assert geom.side_point_dir_fn() is side            # made once
    for th in np.linspace(-0.4, 1.4, 301).tolist():
        assert side(th) == geom.side_frame_f(th)[:4]


def test_clip_command_keeps_the_command_unless_a_limit_acts() -> None:
    p = PickParams()
    inside = MotorCommand(0.1, 0.2, 100.0, 2.4, 0.5)
    assert clip_command(inside, -1.0, 1.0, p, 0.1, 0.0) is inside
    high = MotorCommand(0.1, 0.2, 900.0, 2.4, 0.5)       # kp above kp_max
    out = clip_command(high, -1.0, 1.0, p, 0.1, 0.0)
    assert out is not high and out.kp == p.kp_max and out.p_rad == 0.1


def test_rolling_poses_are_the_same_when_asked_again() -> None:
    robot = load_robot()
    obj = get_object("yoga-block")
    delta0 = PickController(robot, obj, math.pi / 2).p.delta0_m
    kin = Kinematics(robot)
    first = PickPlanner(kin, SceneGeometry(obj, math.pi / 2)).tilt_rolling(delta0)
    again = PickPlanner(kin, SceneGeometry(obj, math.pi / 2))
    second = again.tilt_rolling(delta0)
    assert first.q.tobytes() == second.q.tobytes()
    assert first.theta_rad.tobytes() == second.theta_rad.tobytes()
    c = again.tilt_pose(0.0, delta0, None, robot.palm.x_normal_rad)[1]
    q, th = again.rolling_pose(c, delta0, 0.0)
    q[0] += 1.0                                          # the caller's copy, not the memo's
    q2, th2 = again.rolling_pose(c, delta0, 0.0)
    assert q2[0] == q[0] - 1.0 and th2 == th


def _pressing(ticks: int = 2500) -> Iterator[tuple[int, PalmPlant]]:
    """The yoga block's plant, its palm driven from home to the approach's last pose (a stiff
    MIT law), one physics step of 1 ms per item: (step index, plant)."""
    robot = load_robot()
    sc = load_scenario("yoga-90")
    plant = PalmPlant(robot, sc)
    ctl = PickController(robot, plant.obj, sc.support_angle_rad)
    home = ctl.home_q()
    plant.set_motor_angles((float(home[0]), float(home[1])))
    limit = default_firmware().torque_limit_nm
    target = ctl.approach.q[-1]
    for k in range(ticks):
        tau = {}
        for i, mid in enumerate(plant.motor_ids):
            q, dq = plant.joint_state(mid)
            tau[mid] = mit_torque(MotorCommand(float(target[i]), 0.0, 40.0, 1.5, 0.0), q, dq,
                                  limit)
        plant.step(tau, 0.001)
        yield k, plant


def _truth_reference(plant: PalmPlant) -> dict[str, object]:
    """PalmPlant.truth as numpy arrays and the contact loop (the form it stands in for)."""
    ax, az, th = plant.object_pose()
    cons = plant._contacts()
    _, t, _ = plant.geom.side_frame(th)
    c, s = math.cos(th), math.sin(th)
    d = np.array([ax + c * plant.obj.bottom_m, az + s * plant.obj.bottom_m])
    fc, _ = cons["C"]
    pc = plant.palm_centre()
    delta = float((pc - d) @ t) if fc > 0.0 else float("nan")
    com_b = np.array(plant.obj.com_m)
    com = np.array([ax + c * com_b[0] - s * com_b[1], az + s * com_b[0] + c * com_b[1]])
    return {
        "t_s": plant.t_s, "theta_rad": th, "delta_m": delta,
        "object_m": [ax, az], "object_com_m": com.tolist(),
        "force_a_n": cons["A"][0], "force_b_n": cons["B"][0], "force_c_n": fc,
        "on_table": cons["A"][0] > 0.0, "on_wall": cons["B"][0] > 0.0,
        "on_palm": fc > 0.0,
        "q_rad": [float(plant.data.qpos[plant._qadr[m]]) for m in plant.motor_ids],
    }


def test_truth_is_its_reference_form() -> None:
    seen = set()
    for k, plant in _pressing():
        if k % 10 == 0:
            got, want = plant.truth(), _truth_reference(plant)
            assert repr(got) == repr(want)                # nan-safe, types and -0.0 too
            seen.update(key for key in ("on_table", "on_wall", "on_palm") if want[key])
    assert seen == {"on_table", "on_wall", "on_palm"}


def test_tilt_truth_is_truth() -> None:
    seen_palm = False
    for k, plant in _pressing():
        if k % 50 == 0:
            full, (theta, delta) = plant.truth(), plant.tilt_truth()
            assert theta == full["theta_rad"]
            if math.isnan(full["delta_m"]):
                assert math.isnan(delta)
            else:
                seen_palm = True
                assert delta == full["delta_m"]
    assert seen_palm                                     # the approach pressed the object


def _clip_reference(cmd: MotorCommand, q_min: float, q_max: float, p: PickParams,
                    q_rad: float | None, dq_rad_s: float) -> MotorCommand:
    """clip_command as min/max calls (the form the comparisons stand in for)."""
    kp = min(p.kp_max, max(0.0, cmd.kp))
    kd = min(p.kd_max, max(0.0, cmd.kd))
    t_ff = min(p.torque_limit_nm, max(-p.torque_limit_nm, cmd.t_ff_nm))
    v = min(p.v_limit_rad_s, max(-p.v_limit_rad_s, cmd.v_rad_s))
    pos = min(q_max, max(q_min, cmd.p_rad))
    if q_rad is not None and kp > 0.0:
        budget = p.torque_limit_nm - abs(t_ff) - kd * abs(v - dq_rad_s)
        if budget <= 0.0:
            v = dq_rad_s
            budget = max(0.0, p.torque_limit_nm - abs(t_ff))
        m = budget / kp
        pos = min(q_rad + m, max(q_rad - m, pos))
    if (pos is cmd.p_rad and v is cmd.v_rad_s and kp is cmd.kp and kd is cmd.kd
            and t_ff is cmd.t_ff_nm):
        return cmd
    return MotorCommand(p_rad=pos, v_rad_s=v, kp=kp, kd=kd, t_ff_nm=t_ff)


def test_clip_command_is_its_min_max_form() -> None:
    p = PickParams()
    edge = [0.0, -0.0, 1.0, -1.0, p.kp_max, p.kd_max, p.torque_limit_nm, -p.torque_limit_nm,
            p.v_limit_rad_s, -p.v_limit_rad_s, math.nan, math.inf, -math.inf]
    for k in range(3000):
        vals = [float(x) for x in RNG.normal(0.0, [1.0, 12.0, 400.0, 4.0, 6.0])]
        if k % 3 == 0:                                # limits, zeros and non-finite values
            # new float objects (a constant of this module could be the very object of the
            # reference's own constants, which the function under test does not share)
            vals = [float(np.float64(edge[int(i)])) if RNG.uniform() < 0.4 else v
                    for v, i in zip(vals, RNG.integers(0, len(edge), 5), strict=True)]
        cmd = MotorCommand(*vals)
        q, dq = float(RNG.normal(0.0, 1.0)), float(RNG.normal(0.0, 3.0))
        for q_rad in (None, q):
            want = _clip_reference(cmd, -1.0, 1.0, p, q_rad, dq)
            got = clip_command(cmd, -1.0, 1.0, p, q_rad, dq)
            assert (got is cmd) == (want is cmd)
            assert repr(got) == repr(want)            # nan-safe, -0.0 kept apart


def _estimate_reference(kin: Kinematics, geom: SceneGeometry, q: tuple[float, float],
                        guess: float, d0: float, c0: float) -> tuple[float, float, bool]:
    """estimate_tilt with its residual as a function and min/max calls."""
    pose = kin.fk(q)
    pcx, pcz, phi = pose.x_m, pose.z_m, pose.phi_rad
    palm = kin.robot.palm
    rho = palm.arc_radius_m
    side = geom.side_point_dir_fn()

    def resid(c: float) -> tuple[float, float]:
        a = c + phi
        th = a - math.pi - geom.side_normal_angle_body_rad
        dx, dz, tx, tz = side(max(th, geom.theta_min_rad))
        delta = d0 - rho * (c - c0)
        return (pcx + rho * math.cos(a) - (dx + delta * tx),
                pcz + rho * math.sin(a) - (dz + delta * tz))

    c = max(c0, geom.palm_normal_at(guess) - phi)
    h = 1e-6
    for _ in range(6):
        r0, r1 = resid(c)
        e0, e1 = resid(c + h)
        j0, j1 = (e0 - r0) / h, (e1 - r1) / h
        den = j0 * j0 + j1 * j1
        if den < 1e-12:
            break
        step = -(j0 * r0 + j1 * r1) / den
        c += max(-0.2, min(0.2, step))
        if abs(step) < 1e-8:
            break
    th = max(geom.theta_min_rad, geom.theta_from_palm_normal(c + phi))
    dx, dz, tx, tz = side(th)
    a = c + phi
    delta = (pcx + rho * math.cos(a) - dx) * tx + (pcz + rho * math.sin(a) - dz) * tz
    err = math.hypot(*resid(c))
    valid = err < 0.006 and palm.arc_from_rad - 0.05 <= c <= palm.arc_to_rad + 0.05
    return th, float(delta), bool(valid)


@pytest.mark.parametrize(("name", "pivot"), [("yoga-block", "A"), ("beverage-container", "B")])
def test_estimate_is_its_reference_form(name: str, pivot: str) -> None:
    from tiltd.control.estimator import estimate_tilt

    robot = load_robot()
    obj = get_object(name)
    ctl = PickController(robot, obj, math.pi / 2)
    kin = ctl.kin
    geom = SceneGeometry(obj, math.pi / 2, pivot=pivot)
    path = ctl.tilt_path
    c0, d0 = ctl.contact_at_rest(path.q[0])
    n_valid = 0
    for k in range(400):
        i = int(RNG.integers(0, len(path.sigma)))
        q = (float(path.q[i, 0] + RNG.normal(0.0, 0.01)),
             float(path.q[i, 1] + RNG.normal(0.0, 0.01)))
        guess = float(path.theta_rad[i] + RNG.normal(0.0, 0.05)) if k % 4 else 0.0
        want = _estimate_reference(kin, geom, q, guess, d0, c0)
        got = estimate_tilt(kin, geom, q, guess, d0, c0)
        assert repr(got) == repr(want)
        n_valid += want[2]
    assert n_valid > 50                                   # poses on the tilt, mostly valid


def test_contact_sensor_states_are_the_contact_loop() -> None:
    """The plant's per-step contact states from its sensors (the sums cut short once past
    the threshold) are those of the contact loop's sums: on (> 0.05 N) per support, the palm
    loaded (> 0); the on/off changes counted from them."""
    touched, toggles, was = set(), [0, 0, 0], [False, False, False]
    for _, plant in _pressing():
        want = [0.0, 0.0, 0.0, 0.0]
        found = plant._object_forces()
        if found is not None:
            for key, f in zip(found[0].tolist(), found[1].tolist(), strict=True):
                want[key] += f
        on = [w > 0.05 for w in want[:3]]
        toggles = [n + (a != b) for n, a, b in zip(toggles, on, was, strict=True)]
        was = on
        assert plant._force_sums() == tuple(want[:3])
        assert plant._on == on
        assert plant._palm_loaded == (want[2] > 0.0)
        assert plant._toggles == toggles
        touched.update(i for i in range(3) if want[i] > 0.0)
    assert touched == {0, 1, 2}                           # table, wall and palm all seen
    assert all(toggles)                                   # each support came and went


def test_force_from_torques_f_is_the_array_form() -> None:
    kin = Kinematics(load_robot())
    for _ in range(20000):
        q = (float(RNG.uniform(-1.5, 1.5)), float(RNG.uniform(-1.5, 1.5)))
        px, pz = (float(x) for x in RNG.normal(0.0, 0.08, 2))
        t1, t2 = (float(x) for x in RNG.normal(0.0, 1.0, 2))
        want = kin.force_from_torques(q, np.array([px, pz]), np.array([t1, t2]))
        assert kin.force_from_torques_f(q, px, pz, t1, t2) == tuple(want.tolist())


@pytest.mark.parametrize(("name", "press"), [("yoga-block", "object"),
                                            ("beverage-container", "object"),
                                            ("yoga-block", "table")])
def test_scene_collision_is_the_explicit_pairs(name: str, press: str) -> None:
    """The palm's contacts from MuJoCo's collision (with the object; with the table and the
    wall): the very contacts (and physics) of an explicit pair per palm geom, the palm pressing
    the object or the table."""
    import mujoco

    from tiltd_sim.scene import build_mjcf

    robot = load_robot()
    sc = load_scenario("yoga-90")
    obj = get_object(name)
    plants = [PalmPlant(robot, sc, obj) for _ in range(2)]
    ref = plants[1]
    xml = build_mjcf(ref.kin, ref.obj, support_angle_rad=sc.support_angle_rad,
                     object_x_m=ref._x0, mu_support=ref.obj.mu_support, mu_palm=ref.obj.mu_palm,
                     mass_kg=ref.obj.mass_kg, mech=(MotorMechanics(), MotorMechanics()),
                     timestep_s=sc.timestep_s, object_palm_pairs=True, support_palm_pairs=True)
    assert xml.count("<pair ") > plants[0].xml.count("<pair ") + 100
    ref.model = mujoco.MjModel.from_xml_string(xml)
    ref.data = mujoco.MjData(ref.model)
    ctl = PickController(robot, obj, sc.support_angle_rad)
    home = ctl.home_q()
    for pl in plants:
        pl.set_motor_angles((float(home[0]), float(home[1])))
    limit = default_firmware().torque_limit_nm
    # the approach's end: pressing the object; the palm turned down: its arc on the table
    target = ctl.approach.q[-1] if press == "object" else home + np.array([0.0, 0.5])
    palm_contacts = 0
    for _ in range(1500):
        for pl in plants:
            d = pl.data
            q1, dq1 = float(d.qpos[pl._q1]), float(d.qvel[pl._v1])
            q2, dq2 = float(d.qpos[pl._q2]), float(d.qvel[pl._v2])
            d.ctrl[0] = mit_torque(MotorCommand(float(target[0]), 0.0, 40.0, 1.5, 0.0), q1,
                                   dq1, limit)
            d.ctrl[1] = mit_torque(MotorCommand(float(target[1]), 0.0, 40.0, 1.5, 0.0), q2,
                                   dq2, limit)
            mujoco.mj_step(pl.model, pl.data)
        a, b = plants[0].data, ref.data
        assert a.ncon == b.ncon
        assert a.qpos.tobytes() == b.qpos.tobytes() and a.qvel.tobytes() == b.qvel.tobytes()
        assert a.efc_force[:a.nefc].tobytes() == b.efc_force[:b.nefc].tobytes()
        g = a.contact.geom
        on_obj = (g[:, 0] == plants[0]._g_obj) | (g[:, 1] == plants[0]._g_obj)
        support = np.isin(g, (plants[0]._g_floor, plants[0]._g_wall)).any(axis=1)
        palm_contacts += int(np.sum(on_obj & ~support if press == "object"
                                    else support & ~on_obj))
    assert palm_contacts > 0                       # the palm touched the object (the table)


def test_make_state_is_the_dataclass() -> None:
    """The tick's state maker stores every field of ControllerState (each a distinct value
    here) and gives an equal, frozen ControllerState."""
    from dataclasses import FrozenInstanceError, fields

    from tiltd.control import controller
    from tiltd.control.types import ControllerState

    values = {f.name: (f"v{i}", i) for i, f in enumerate(fields(ControllerState))}
    w = controller._Work()
    for k, v in values.items():
        setattr(w, k, v)
    st = controller._make_state(w)
    assert type(st) is ControllerState
    assert st == ControllerState(**values)
    assert {f.name: getattr(st, f.name) for f in fields(ControllerState)} == values
    with pytest.raises(FrozenInstanceError):
        st.phase = "tilt"  # type: ignore[misc]


def test_command_is_motor_command() -> None:
    from dataclasses import FrozenInstanceError

    from tiltd.control.phases import command

    c = command(0.25, -1.5, 100.0, 2.4, -0.0)
    assert type(c) is MotorCommand
    assert c == MotorCommand(0.25, -1.5, 100.0, 2.4, -0.0)
    assert hash(c) == hash(MotorCommand(0.25, -1.5, 100.0, 2.4, -0.0))
    assert c.to_dict() == {"p_rad": 0.25, "v_rad_s": -1.5, "kp": 100.0, "kd": 2.4,
                           "t_ff_nm": -0.0}
    with pytest.raises(FrozenInstanceError):
        c.kp = 1.0  # type: ignore[misc]


def test_sample_and_inputs_are_the_dataclasses() -> None:
    from tiltd.control.types import (
        ControllerInputs,
        MotorSample,
        OperatorCommand,
        inputs,
        sample,
    )

    m = sample(0.5, -0.25, 1.0)
    assert type(m) is MotorSample and m == MotorSample(0.5, -0.25, 1.0)
    for cmd in (None, OperatorCommand("pick")):
        x = inputs(7, {1: m}, cmd)
        assert type(x) is ControllerInputs and x == ControllerInputs(7, {1: m}, cmd)


def test_manual_state_with_inner_is_replace() -> None:
    """Every field of ManualState (each a distinct value here) is copied; the new inner set."""
    from dataclasses import FrozenInstanceError, fields, replace

    from tiltd.control import manual
    from tiltd.control.types import ControllerState

    values = {f.name: (f"v{i}", i) for i, f in enumerate(fields(manual.ManualState))}
    st = manual.ManualState(**values)
    inner = ControllerState(phase="tilt")
    got = manual._with_inner(st, inner)
    assert type(got) is manual.ManualState
    assert got == replace(st, inner=inner)
    with pytest.raises(FrozenInstanceError):
        got.jogs = 1  # type: ignore[misc]
    out = manual._outputs({}, "tilt", 0.1, 0.02, True, (), "pos_t")
    assert out == manual.ManualOutputs({}, "tilt", 0.1, 0.02, True, (), "pos_t")


def test_into_table_memo_is_the_check() -> None:
    from tiltd.control import pickplan

    ctl = PickController(load_robot(), get_object("yoga-block"), math.pi / 2)
    low = JointPath("low", ctl.approach.sigma, ctl.approach.q + np.array([0.0, 0.6]),
                    ctl.approach.theta_rad)                  # the palm into the table
    answers = []
    for paths in ((ctl.approach, ctl.tilt_path), (low,), (ctl.lift_path, low)):
        want = any("from the table" in prob for path in paths
                   for prob in ctl.planner.check(path, skip_object=True))
        assert pickplan._into_table(ctl.planner, *paths) is want
        assert pickplan._into_table(ctl.planner, *paths) is want     # from the memo
        answers.append(want)
    assert answers == [False, True, True]


def test_margin_table_at_is_its_min_max_form() -> None:
    ctl = PickController(load_robot(), get_object("yoga-block"), math.pi / 2)
    m = ctl._margins
    assert m is not None

    def ref(theta: float, delta: float) -> float:
        v = m.values
        ni, nj = len(v) - 1, len(v[0]) - 1
        fi = min(max((theta - m.theta0) / m.dtheta, 0.0), ni - 1e-9)
        fj = min(max((delta - m.delta0) / m.ddelta, 0.0), nj - 1e-9)
        i, j = int(fi), int(fj)
        wi, wj = fi - i, fj - j
        return ((1 - wi) * (1 - wj) * v[i][j] + wi * (1 - wj) * v[i + 1][j]
                + (1 - wi) * wj * v[i][j + 1] + wi * wj * v[i + 1][j + 1])

    th = RNG.uniform(m.theta0 - 0.3, m.theta0 + len(m.values) * m.dtheta + 0.3, 2000)
    de = RNG.uniform(m.delta0 - 0.05, m.delta0 + len(m.values[0]) * m.ddelta + 0.05, 2000)
    for a, b in [*zip(th.tolist(), de.tolist(), strict=True), (m.theta0, m.delta0),
                 (-0.0, -0.0)]:
        assert repr(m.at(a, b)) == repr(ref(a, b))
    with pytest.raises(ValueError):
        m.at(math.nan, 0.0)
