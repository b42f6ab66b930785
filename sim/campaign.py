"""Direct lockstep pick harness and randomized campaigns (no CAN, no event loop).

``run_pick`` closes the loop controller -> local MIT-law emulation -> MuJoCo plant at 1 kHz on
virtual time: the controller sees encoder-side samples only (quantized angle, speed, the torque
the motor applied), ground truth is kept beside it for the summary. ``run_campaign`` repeats it
with friction and mass randomized by +-20 % and placement by +-5 mm, one seed per trial so any
trial reruns alone. The daemon path (real bus, emulated firmware) uses the same plant.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tiltd.control import tuning
from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.control.pickplan import plan_pick
from tiltd.control.types import ControllerInputs, MotorSample
from tiltd.model.objects import ObjectProfile
from tiltd.model.robot import RobotDescription
from tiltd.model.scenario import Scenario, nominal_object, resolve_object
from tiltd.motor.codec.types import MotorCommand
from tiltd.motor.mit import mit_torque_clamped
from tiltd.motor.profiles import FirmwareProfile, load_profile
from tiltd_sim.observer import EotTruth, failure_of, failures
from tiltd_sim.plant import PalmPlant
from tiltd_sim.scene import ScenePhysics


@functools.cache
def default_firmware() -> FirmwareProfile:
    """The firmware profile of the default deployment's motors: its torque limit and encoder
    step are what the direct harness applies and reads (read once per process: a frozen
    record, the same for every trial)."""
    from tiltd.config import MotorSection

    return load_profile(MotorSection().profile)


def mit_torque(cmd: MotorCommand, q: float, dq: float, limit_nm: float) -> float:
    """The MIT impedance law the firmware runs (:func:`tiltd.motor.mit.mit_torque_clamped`)."""
    return mit_torque_clamped(cmd, q, dq, limit_nm)


@dataclass(frozen=True, slots=True)
class Randomization:
    """Per-trial perturbations (fractions and metres)."""

    friction: float = 0.0
    mass: float = 0.0
    placement_m: float = 0.0


# the campaigns' draws: friction +-20 %, mass +-20 %, object placement up to 5 mm
CAMPAIGN_SPREAD = Randomization(friction=0.2, mass=0.2, placement_m=0.005)


def randomize(scenario: Scenario, obj: Any, seed: int, spread: Randomization
              ) -> tuple[Scenario, dict[str, float]]:
    """The scenario with this seed's draw of friction, mass and placement."""
    rng = np.random.default_rng(seed)
    f_s, f_p, f_m = (1.0 + spread.friction * rng.uniform(-1, 1),
                     1.0 + spread.friction * rng.uniform(-1, 1),
                     1.0 + spread.mass * rng.uniform(-1, 1))
    dx = spread.placement_m * rng.uniform(0.0, 1.0)
    draw = {"mu_support": obj.mu_support * f_s, "mu_palm": obj.mu_palm * f_p,
            "mass_kg": obj.mass_kg * f_m, "placement_m": scenario.placement_m + dx}
    return replace(scenario, **draw), draw


_PICK_PHASES = ("slam", "tilt", "tuck", "lift", "hold")
_END_PHASES = ("stopped", "estop", "idle")
class _SampleSlots:
    """:class:`MotorSample`'s slots, writable: the tick fills one with plain attribute stores
    and gives it the class (the same frozen record; its ``__init__`` stores each field through
    ``object.__setattr__``, at about twice the cost)."""

    __slots__ = MotorSample.__slots__  # type: ignore[attr-defined]


class _InputSlots:
    """:class:`ControllerInputs`'s slots, writable (as :class:`_SampleSlots`)."""

    __slots__ = ControllerInputs.__slots__  # type: ignore[attr-defined]


_new = object.__new__


def run_pick(robot: RobotDescription, scenario: Scenario, params: PickParams | None = None,
             *, obj: Any = None, max_s: float = 30.0, hold_s: float = 1.0,
             on_tick: Callable[[int, dict[str, Any]], None] | None = None,
             time_law_memo: dict[tuple[float, ...], tuple[float, float, float, bool]] | None
             = None, physics: ScenePhysics = ScenePhysics()) -> dict[str, Any]:
    """One autonomous pick in lockstep. Returns the summary (success, phase times, torques,
    end-of-tilt detection time against ground truth, events). ``obj``: the object as the
    robot knows it, the plan's (default: the scenario's, as its catalogue describes it); the
    scenario's mass and frictions are the simulated world's. ``time_law_memo``: the
    controller's time-law memo (``PickController``; the same numbers), shared by a
    campaign's trials. ``physics``: the scene's solver settings (the default: the documented
    ones)."""
    # the trial's time from here: building the scene and planning the pick count with it
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    params = params or PickParams()
    # the plan's object is what the robot knows (the catalogue's, or the one given); the
    # simulated world's has the scenario's mass and frictions (a campaign's draw) on top
    known = obj if obj is not None else nominal_object(scenario)
    obj = resolve_object(scenario, obj)
    plant = PalmPlant(robot, scenario, obj, physics=physics)
    firmware = default_firmware()
    limit_nm, encoder_rad = firmware.torque_limit_nm, firmware.mechanics.encoder_step_rad
    ctl = PickController(robot, known, scenario.support_angle_rad, params,
                         time_law_memo=time_law_memo)
    home = ctl.home_q()
    plant.set_motor_angles((float(home[0]), float(home[1])))
    ids = (ctl.crank_id, ctl.palm_id)
    st = ctl.initial_state(0, (float(home[0]), float(home[1])))
    dt_ns = 1_000_000
    events: list[dict[str, Any]] = []
    phase_t: dict[str, float] = {}
    truth_at_phase: dict[str, dict[str, Any]] = {}   # ground truth as each phase began
    eot = EotTruth(ctl.theta_target, ctl.p.eot_delta_m, ctl.p.eot_theta_margin_rad,
                   ends_early=ctl.p.ends_early)
    truth_at_eot: dict[str, float] = {}
    toggles_eot: dict[str, float] = {}
    theta_tilt_exit = float("nan")           # truth as the tilt ended (any next phase)
    mx1 = mx2 = mxt1 = mxt2 = 0.0        # peak |tau| per motor (pick phases, tilt)
    tilt_ticks = 0
    hold_since = -1
    command: str | None = "pick"
    t_ns = 0
    if tuple(plant.motor_ids) != ids:
        raise ValueError(f"plant motors {plant.motor_ids} are not the controller's {ids}")
    i1, i2 = ids
    t1 = t2 = 0.0                        # the torques applied, per motor (none yet)
    new = _new
    hold_ns = int(hold_s * 1e9)
    step, step_torques = ctl.step, plant.step_torques
    if max(1, round(0.001 / plant.dt)) != 1:          # a finer physics step: several a tick
        def step_torques(t1: float, t2: float) -> tuple[float, float, float, float]:
            plant.step({i1: t1, i2: t2}, 0.001)
            return plant.joint_states()
    needs_tilt_truth = False           # from the tilt's start while the truth's EOT is open
    # the joint states the tick reads: the plant does not move between a step (which returns
    # them) and the next tick's step, so one read serves the samples and the MIT law
    q1, dq1, q2, dq2 = plant.joint_states()
    cpu_setup = time.process_time() - cpu0
    for k in range(int(max_s * 1000)):
        t_ns = k * dt_ns
        # the motor samples and the inputs (MotorSample(...), ControllerInputs(t_ns, samples))
        # made through their writable twins
        m1 = new(_SampleSlots)
        m1.q_rad = round(q1 / encoder_rad) * encoder_rad
        m1.dq_rad_s = dq1
        m1.tau_nm = t1
        m1.__class__ = MotorSample
        m2 = new(_SampleSlots)
        m2.q_rad = round(q2 / encoder_rad) * encoder_rad
        m2.dq_rad_s = dq2
        m2.tau_nm = t2
        m2.__class__ = MotorSample
        samples = {i1: m1, i2: m2}
        if command is None:
            inp = new(_InputSlots)
            inp.t_ns = t_ns
            inp.motors = samples
            inp.command = None
            inp.__class__ = ControllerInputs
        else:
            inp = ControllerInputs(t_ns, samples, command)
        st, out = step(st, inp)
        command = None
        if st.eot_t_ns == t_ns:
            tr_eot = plant.truth()
            truth_at_eot = {"theta_rad": tr_eot["theta_rad"], "delta_m": tr_eot["delta_m"],
                            "force_c_n": tr_eot["force_c_n"]}
            toggles_eot = plant.contact_toggles()
        for e in out.events:
            events.append(e.to_dict())
            if e.kind == "transition" and e.to_phase == "tilt":
                needs_tilt_truth = True
            if e.kind == "transition" and e.from_phase == "tilt" and e.to_phase != "tilt" \
                    and math.isnan(theta_tilt_exit):
                theta_tilt_exit = float(plant.truth()["theta_rad"])
            if e.kind == "transition" and e.to_phase not in phase_t:
                phase_t[e.to_phase] = t_ns / 1e9
                tr_ph = plant.truth()
                truth_at_phase[e.to_phase] = {
                    "theta_rad": tr_ph["theta_rad"], "on_palm": bool(tr_ph["on_palm"]),
                    "object_com_z_m": float(tr_ph["object_com_m"][1]),
                    "force_a_n": tr_ph["force_a_n"], "force_c_n": tr_ph["force_c_n"]}
        cmds = out.commands
        # the clamped MIT law (tiltd.motor.mit.mit_torque_clamped) written out: the same sum,
        # min(limit, max(-limit, tau)) as comparisons picking the same operand
        c = cmds[i1]
        t1 = c.kp * (c.p_rad - q1) + c.kd * (c.v_rad_s - dq1) + c.t_ff_nm
        t1 = t1 if t1 > -limit_nm else -limit_nm
        t1 = t1 if t1 < limit_nm else limit_nm
        c = cmds[i2]
        t2 = c.kp * (c.p_rad - q2) + c.kd * (c.v_rad_s - dq2) + c.t_ff_nm
        t2 = t2 if t2 > -limit_nm else -limit_nm
        t2 = t2 if t2 < limit_nm else limit_nm
        phase = out.phase
        if phase in _PICK_PHASES:
            # max(peak, |tau|) as the comparison max() makes
            a1, a2 = abs(t1), abs(t2)
            if a1 > mx1:
                mx1 = a1
            if a2 > mx2:
                mx2 = a2
            if phase == "tilt":
                if a1 > mxt1:
                    mxt1 = a1
                if a2 > mxt2:
                    mxt2 = a2
                tilt_ticks += 1
        q1, dq1, q2, dq2 = step_torques(t1, t2)
        if needs_tilt_truth:
            # the truth's end of tilt by the controller's own rule (its params carry the
            # robot's tuning); detected first: extrapolated (tiltd_sim.observer.EotTruth)
            if st.eot_t_ns < 0:
                eot.sample(t_ns, *plant.tilt_truth())
            else:
                eot.update(t_ns, None, True, st.eot_t_ns)
            needs_tilt_truth = eot.needs_truth
        if on_tick is not None:
            on_tick(t_ns, {"phase": out.phase, "theta": out.theta_rad, "delta": out.delta_m,
                           "q": [samples[i].q_rad for i in ids], "tau": [t1, t2]})
        if phase == "hold" and hold_since < 0:
            hold_since = t_ns
        if phase in _END_PHASES and k > 10:
            break
        if hold_since >= 0 and t_ns - hold_since >= hold_ns:
            break
    tr = plant.truth()
    lifted = bool(st.phase == "hold" and tr["force_a_n"] == 0.0 and tr["force_b_n"] == 0.0
                  and tr["on_palm"] and tr["object_com_m"][1] > 0.06)
    truth_eot_ns = eot.t_ns
    eot_err_ms = ((st.eot_t_ns - truth_eot_ns) / 1e6
                  if st.eot_t_ns >= 0 and truth_eot_ns >= 0 else float("nan"))
    th_end = truth_at_eot.get("theta_rad", theta_tilt_exit)
    return {
        "success": lifted, "final_phase": st.phase, "mode": params.mode,
        **failure_of(lifted, st.phase, events, tr),
        "theta_planned_deg": math.degrees(ctl.theta_target),
        "theta_achieved_deg": None if math.isnan(th_end) else math.degrees(th_end),
        "theta_estimated_deg": math.degrees(st.tilt_end[0]) if st.eot_t_ns >= 0 else None,
        "object": obj.name, "support_angle_deg": math.degrees(scenario.support_angle_rad),
        "phase_start_s": phase_t, "truth_at_phase_start": truth_at_phase, "sim_s": t_ns / 1e9,
        "wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0,
        "cpu_setup_s": cpu_setup,
        "max_torque_nm": {str(i1): mx1, str(i2): mx2},
        "max_torque_tilt_nm": {str(i1): mxt1, str(i2): mxt2},
        "eot_detected_s": st.eot_t_ns / 1e9 if st.eot_t_ns >= 0 else None,
        "eot_truth_s": truth_eot_ns / 1e9 if truth_eot_ns >= 0 else None,
        "eot_error_ms": eot_err_ms, "eot_reason": st.eot_reason,
        "tilt_updates": tilt_ticks, "truth_at_eot": truth_at_eot,
        "theta_target_deg": math.degrees(ctl.theta_target), "theta_end_deg": math.degrees(st.tilt_end[0]),
        "truth": {k: (v if not isinstance(v, np.ndarray) else v.tolist())
                  for k, v in tr.items()},
        "contact_toggles_per_s": plant.contact_toggles(),
        "contact_toggles_to_eot_per_s": toggles_eot, "events": events,
    }


def initial_tilt_mode(obj: Any, support_angle_rad: float, delta_m: float) -> dict[str, object]:
    """The planner's initial tilting mode (paper, Sec. Mechanics) of the upright object with
    the palm ``delta_m`` up its side, catalogue frictions: which way it can start to tilt and
    whether quasi-statically it can (``tiltd.mechanics.modes.classify``; ``palm_force_n``
    None: no palm force starts a three-contact tilt); {} for an object that is not a
    catalogue profile."""
    if not isinstance(obj, ObjectProfile):
        return {}
    # the force-closure stack (scipy, clarabel) only here: a campaign's ticks do not need it
    from tiltd.mechanics.force_closure import Friction
    from tiltd.mechanics.modes import classify

    fr = Friction(obj.mu_support, obj.mu_support, obj.mu_palm)
    out = classify(obj, support_angle_rad, fr, delta_m).to_dict()
    # strict JSON: no palm force balances gravity -> null
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in out.items()}


def run_campaign(robot: RobotDescription, scenario: Scenario, params: PickParams, trials: int,
                 seed: int, spread: Randomization | None = None, obj: Any = None,
                 progress: Callable[[int, dict[str, Any]], None] | None = None,
                 physics: ScenePhysics = ScenePhysics()) -> dict[str, Any]:
    """``trials`` randomized picks; trial i uses seed ``seed + i`` (rerun one alone with
    ``--trials 1 --seed <that seed>``). Returns the aggregate and one record per trial."""
    spread = spread or CAMPAIGN_SPREAD
    base_obj = resolve_object(scenario, obj)          # the draws' centre: the world's object
    known = obj if obj is not None else nominal_object(scenario)    # the plan's
    records = []
    memo: dict[tuple[float, ...], tuple[float, float, float, bool]] = {}
    for i in range(trials):
        s = seed + i
        sc, draw = randomize(scenario, base_obj, s, spread)
        r = run_pick(robot, sc, params, obj=known, time_law_memo=memo, physics=physics)
        th_eot = r["truth_at_eot"].get("theta_rad", float("nan"))
        tilted = bool(r["eot_reason"] and not math.isnan(th_eot)
                      and th_eot > 0.9 * math.radians(r["theta_target_deg"]))
        rec = {"trial": i, "seed": s, "draw": draw, "success": r["success"],
               "tilt_success": tilted, "final_phase": r["final_phase"],
               "eot_reason": r["eot_reason"], "eot_error_ms": r["eot_error_ms"],
               "max_torque_nm": r["max_torque_nm"],
               "max_torque_tilt_nm": r["max_torque_tilt_nm"], "tilt_updates": r["tilt_updates"],
               "theta_at_eot_deg": None if math.isnan(th_eot) else math.degrees(th_eot),
               "failure": r["failure"], "failure_phase": r["failure_phase"],
               "theta_planned_deg": r["theta_planned_deg"],
               "theta_achieved_deg": r["theta_achieved_deg"],
               "theta_estimated_deg": r["theta_estimated_deg"],
               "last_event": r["events"][-1]["reason"] if r["events"] else "",
               "sim_s": r["sim_s"], "wall_s": r["wall_s"], "cpu_s": r["cpu_s"]}
        records.append(rec)
        if progress is not None:
            progress(i, rec)
    sim_s = float(sum(r["sim_s"] for r in records))
    wall_s = float(sum(r["wall_s"] for r in records))
    cpu_s = float(sum(r["cpu_s"] for r in records))
    ids = sorted(records[0]["max_torque_nm"]) if records else []
    def stat(key: str, m: str) -> dict[str, float]:
        v = [r[key][m] for r in records]
        return {"mean": float(np.mean(v)), "sd": float(np.std(v))}

    torque = {m: stat("max_torque_nm", m) for m in ids}
    torque_tilt = {m: stat("max_torque_tilt_nm", m) for m in ids}
    errs = np.array([abs(r["eot_error_ms"]) for r in records
                     if not math.isnan(r["eot_error_ms"])])
    return {
        "object": base_obj.name, "mode": params.mode,
        "initial_tilt_mode": initial_tilt_mode(
            base_obj, scenario.support_angle_rad,
            plan_pick(robot, base_obj, scenario.support_angle_rad,
                      tuning.apply_tuning(params, robot)).params.delta0_m),
        "support_angle_deg": math.degrees(scenario.support_angle_rad), "seed": seed,
        "trials": trials, "successes": sum(r["success"] for r in records),
        "tilt_successes": sum(r["tilt_success"] for r in records),
        "max_torque_nm": torque, "max_torque_tilt_nm": torque_tilt,
        "tilt_updates": {"mean": float(np.mean([r["tilt_updates"] for r in records])),
                         "sd": float(np.std([r["tilt_updates"] for r in records]))},
        "eot_error_ms": {"p50": float(np.percentile(errs, 50)) if len(errs) else None,
                         "p95": float(np.percentile(errs, 95)) if len(errs) else None,
                         "within_50ms": int(np.sum(errs <= 50.0)), "measured": len(errs)},
        "failures": failures(records),
        # speed per core: simulated time over the trials' CPU time (this process's; the
        # wall time on a shared machine also counts other processes' turns)
        "sim_s": sim_s, "wall_s": wall_s, "cpu_s": cpu_s,
        "speed_x_real_time": sim_s / cpu_s if cpu_s > 0 else None,
        "records": records,
    }
