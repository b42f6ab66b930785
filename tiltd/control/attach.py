"""The pick plugged into ``tiltd run``: ``attach(daemon)`` replaces the daemon's hold controller
with the phase controller for the configured robot and scenario (see ``tiltd.runtime.daemon``).

An autonomous pick is then one operator command ("pick"); "abort", "estop", "release" and
"reset" do what the controller's phases say.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger(__name__)


def attach(daemon: Any) -> None:
    from tiltd_sim.plant import load_scenario, resolve_object

    from tiltd.control.controller import PickController
    from tiltd.control.phases import PickParams
    from tiltd.robot import load_robot

    cfg = daemon.cfg
    robot = load_robot(cfg.robot.description)
    scenario = load_scenario(cfg.sim.scenario)
    obj = resolve_object(scenario)
    params = PickParams()
    daemon.controller = PickController(robot, obj, scenario.support_angle_rad, params,
                                       dt_s=1.0 / cfg.control.rate_hz)
    info = dict(getattr(daemon, "run_info", None) or {})
    info.setdefault("object", obj.name)
    info.setdefault("tilt_control", params.mode)
    info.setdefault("support_angle_deg", round(scenario.support_angle_rad * 57.29577951308232, 3))
    daemon.run_info = info
    log.info("pick controller attached: robot %s, %s at %.0f deg", robot.name, obj.name,
             scenario.support_angle_rad * 57.29577951308232)
