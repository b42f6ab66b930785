"""The pick plugged into ``tiltd run``: ``attach(daemon)`` replaces the daemon's hold controller
with the phase controller for the configured robot and scenario (see ``tiltd.runtime.daemon``),
after the design check (``tiltd.control.design.require_pickable``: an object a physical limit
rules out is refused, with that limit, before the daemon moves anything).

An autonomous pick is then one operator command ("pick"); "abort", "estop", "release" and
"reset" do what the controller's phases say. The pick is wrapped in
``tiltd.control.manual.ManualController`` (jogs, jog modes and phases by hand from teleop;
without them it is the pick unchanged), clamped to the motors' firmware profile ranges.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger(__name__)


def _manual(pick: Any, cfg: Any) -> Any:
    """The teleop wrapper around ``pick``, with the motors' firmware profile ranges."""
    from tiltd.control.manual import ManualController
    from tiltd.errors import ProfileError
    from tiltd.motor.profiles import load_profile

    p_range: dict[int, tuple[float, float]] = {}
    t_range: dict[int, tuple[float, float]] = {}
    for m in getattr(cfg, "motors", ()):
        prof = load_profile(m.profile)
        lim = prof.torque_limit_nm
        t_range[int(m.id)] = (-lim, lim)
        try:
            p_range[int(m.id)] = prof.range_of("p_rad")
        except ProfileError:      # torque-only firmware: no position field on the wire
            pass
    ids = {pick.palm_id, pick.crank_id}
    return ManualController(pick, p_range_rad={k: v for k, v in p_range.items() if k in ids},
                            t_range_nm={k: v for k, v in t_range.items() if k in ids})


def _torque_limit_nm(cfg: Any, default: float) -> float:
    """The torque every pick command is clipped to: the smallest of the motors' host bounds
    (``motors.<id>.torque_bound_nm``, else the profile's rated torque)."""
    from tiltd.motor.profiles import load_profile

    bounds = [m.torque_bound_nm or load_profile(m.profile).mechanics.rated_torque_nm
              for m in getattr(cfg, "motors", ())]
    return min(bounds) if bounds else default


def attach(daemon: Any) -> None:
    from tiltd.control.controller import PickController
    from tiltd.control.design import require_pickable
    from tiltd.control.phases import PickParams
    from tiltd.control.tuning import checked_tuning
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import nominal_object, pick_scenario

    cfg = daemon.cfg
    robot = load_robot(cfg.robot.description)
    # the robot's tuning before any motor is enabled: finite, gains within the profiles'
    # ranges (refused, not clamped by the host's bound later)
    checked_tuning(robot, [m.profile for m in getattr(cfg, "motors", ())])
    scenario = pick_scenario(cfg)
    # the object as the catalogue describes it: what the robot knows, the design check's and
    # the plan's input (a scenario's mass and friction overrides are the simulated world's
    # draw, which the controller does not know)
    obj = nominal_object(scenario)
    # the design check before any motion: an object it rules out is refused with the reason
    require_pickable(robot, obj, scenario.support_angle_rad)
    params = PickParams(torque_limit_nm=_torque_limit_nm(cfg, PickParams().torque_limit_nm))
    # the time law's steps from rest made here, before the loop (fixed: nothing grows on the
    # tick)
    daemon.controller = PickController(robot, obj, scenario.support_angle_rad, params,
                                       dt_s=1.0 / cfg.control.rate_hz, time_law_table=True)
    # read back: a daemon may swap the pick on assignment (tiltd demo's tilt mode)
    daemon.controller = _manual(daemon.controller, cfg)
    info = dict(getattr(daemon, "run_info", None) or {})
    info.setdefault("object", obj.name)
    info.setdefault("tilt_control", params.mode)
    info.setdefault("support_angle_deg", round(scenario.support_angle_rad * 57.29577951308232, 3))
    daemon.run_info = info
    log.info("pick controller attached: robot %s, %s at %.0f deg", robot.name, obj.name,
             scenario.support_angle_rad * 57.29577951308232)
