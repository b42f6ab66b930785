"""One call for a complete tilt plan: path and margins, initial tilting mode, target mobility.

Owns :class:`PlanReport` and :func:`make_plan`, the entry point for the controller, the
teleop ``plan`` queryable and the CLI. Pure computation, no process pool: a plan takes a few
tenths of a second (one 61 x 61 margin field and a few paths).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltd.mechanics.force_closure import Friction
from tiltd.mechanics.mobility import MobilityResult, mobility_at_target
from tiltd.mechanics.modes import ModeAnalysis, classify
from tiltd.mechanics.planning import TiltPlan, best_plan, evaluate_path
from tiltd.model.objects import ObjectProfile


@dataclass(frozen=True, slots=True)
class PlanReport:
    """A tilt plan with its initial mode and the mobility at its target."""

    profile: ObjectProfile
    alpha_rad: float
    friction: Friction
    plan: TiltPlan
    mode: ModeAnalysis
    mobility: MobilityResult

    def to_dict(self) -> dict[str, object]:
        """JSON-safe (infinities become None)."""
        mode = self.mode.to_dict()
        if not np.isfinite(self.mode.palm_force_n):
            mode["palm_force_n"] = None
        mob = self.mobility.to_dict()
        if not np.isfinite(self.mobility.depth):
            mob["depth"] = None
        return {
            "object": self.profile.to_dict(),
            "support_angle_deg": float(np.degrees(self.alpha_rad)),
            "mu_a": self.friction.mu_a, "mu_b": self.friction.mu_b,
            "mu_c": self.friction.mu_c,
            "plan": self.plan.to_dict(), "mode": mode, "mobility": mob,
        }


def make_plan(profile: ObjectProfile, alpha_rad: float, friction: Friction, *,
              delta0_m: float | None = None, theta1_rad: float | None = None,
              theta_target_deg: tuple[float, float] | None = None,
              delta_initial_m: tuple[float, float] | None = None,
              samples: int = 101) -> PlanReport:
    """Plan a tilt: the given path (both ``delta0_m`` and ``theta1_rad``), or the best one
    with whichever of them is given held fixed, within the optional ranges.

    Raises:
        PlanningError: best-path search found no secure path (a given path is evaluated and
            returned even when it is not secure: check ``report.plan.secure``).
    """
    if delta0_m is not None and theta1_rad is not None:
        plan = evaluate_path(profile, alpha_rad, friction, delta0_m, theta1_rad, samples)
    else:
        if delta0_m is not None:           # fixed initial contact: search the target only
            delta_initial_m = (delta0_m, delta0_m)
        if theta1_rad is not None:         # fixed target: search the initial contact only
            t = float(np.degrees(theta1_rad))
            theta_target_deg = (t, t)
        plan = best_plan(profile, alpha_rad, friction, theta_target_deg=theta_target_deg,
                         delta_initial_m=delta_initial_m, samples=samples)
    mode = classify(profile, alpha_rad, friction, plan.delta0_m)
    mobility = mobility_at_target(profile, alpha_rad, plan.theta1_rad)
    return PlanReport(profile, alpha_rad, friction, plan, mode, mobility)
