"""The per-object plan: every number of the pick that depends on the object, computed from
the object, the robot description, the support angle and the frictions.

:func:`plan_pick` takes the robot's own tuning (``PickParams`` with the robot file's
``[pick]`` table applied: only per-robot numbers) and returns it with the object's fields
planned (:class:`PickPlan`):

- **Where to press** (``delta0_m``): the robot's X (the contact that rolls to Y, on D, at the
  end of the tilt: ``arc_radius * (y_normal - x_normal)`` up the side) when the paper's
  planner (:func:`tiltd.mechanics.planning.best_plan` with the initial contact fixed there)
  finds a straight tilt path with a force-closure margin of at least ``fc_margin_min``;
  else the lowest height up the side, on a 5 mm grid, where it does and the linkage can roll
  the object from there (the rolling tilt plans) with the palm clear of the table on the
  approach and the tilt (the arc reaches its radius below the contact; a press that puts it
  into the table is kept only when no higher one clears it). None: the object is not
  pickable.
- **The tilt model** (``tilt_pivot``): the paper's initial tilting mode at that contact. When
  C lies in the wedge band ``{B'1 C B'2}`` and that band starts above D (``B'2 > 0``: the
  side below it is the sticky mode, so the press had to go high), the object is squeezed
  between B and C and turns about B, A lifting off the table ("B"); otherwise the object
  keeps A on the table ("A").
- **The end of tilt**: a contact that rolls from ``delta0`` to D within the arc ends there
  (theta where the linkage puts it, ``tilt_theta_rad = 0``; from X the contact ends on Y). A contact too high for that ends
  early, the contact still up the side, at the tilt where the object leans on the wall by
  itself (:func:`tiltd.mechanics.force_closure.stands_unaided`, frictions lowered by
  ``friction_spread``) plus ``lean_margin_rad``; the end-of-tilt thresholds are the planned
  path's end there (the contact's delta; theta past the target by the plan's overshoot as
  the backup).
- **The press** (``press_tau_nm``): :mod:`tiltd.control.press` (``press_margin`` times the
  torque holding the object in the tilt; in the wedge with A unloaded).
- **The tilt's duration**: the robot's ``tilt_s`` for a tilt to D; a tilt that ends up the side
  is detected from the contact's estimated delta alone, so it runs with the contact rolling
  down the side at ``contact_speed_m_s`` on average (an error of 1 mm in the estimate then
  costs 1 mm / that speed of detection time).
- **The tuck**: when the object leans on the wall by itself at the end of tilt, a joint-space
  path searched now (:mod:`tiltd.control.freetuck`) that lets go and slides the tail flush
  under its bottom, clear of table, wall and object; else the corner-following tuck the robot's
  ``[pick]`` tuning describes.
- **The lift**: after a searched tuck, the turn lift whose palm clears the table and the wall
  (:func:`tiltd.control.freetuck.turn_lift_clear`) nearest the robot's own.

Plans are cached by the numbers they depend on (a campaign plans each draw once).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.plan import JointPath
from tiltd.errors import PlanningError
from tiltd.model.kinematics import Kinematics
from tiltd.model.robot import RobotDescription

PRESS_GRID_M = 0.005          # the heights up the side tried for the press point


@dataclass(frozen=True)
class PickPlan:
    """The object's plan: ``params`` (the robot's tuning with the planned fields) and why."""

    params: PickParams
    delta0_m: float
    pivot: str
    fc_margin: float | None              # the paper's straight path's least margin from X
    fc_theta1_rad: float | None          # ... and its target tilt
    mode: str | None                     # the initial tilting mode at delta0
    leans_from_rad: float | None         # the object leans on the wall by itself from here
    tuck: str                            # "corner" or "searched"
    notes: tuple[str, ...] = field(default_factory=tuple)
    margins: MarginTable | None = None   # the paper's margin map, for the tilt's watch
    tilt: JointPath | None = None        # the planned rolling tilt (what the controller runs)

    def to_dict(self) -> dict[str, Any]:
        deg = (lambda v: None if v is None else math.degrees(v))
        p = self.params
        return {"delta0_mm": 1000 * self.delta0_m, "tilt_pivot": self.pivot,
                "fc_margin": self.fc_margin, "fc_theta1_deg": deg(self.fc_theta1_rad),
                "mode": self.mode, "leans_from_deg": deg(self.leans_from_rad),
                "tilt_theta_deg": math.degrees(p.tilt_theta_rad) if p.ends_early else None,
                "tilt_s": p.tilt_s, "eot_delta_mm": 1000 * p.eot_delta_m,
                "tuck": self.tuck, "tuck_waypoints": [list(w) for w in p.tuck_waypoints],
                "lift_crank_deg": math.degrees(p.lift_crank_rad),
                "lift_turn_deg": math.degrees(p.lift_turn_rad), "notes": list(self.notes)}


_CACHE: dict[tuple[Any, ...], PickPlan] = {}


def _key(robot: RobotDescription, obj: ObjectLike, alpha: float, p: PickParams
         ) -> tuple[Any, ...]:
    return (robot.source, robot.name, obj.name, obj.bottom_m, obj.top_m, obj.height_m,
            obj.mass_kg, tuple(obj.com_m), obj.mu_support, obj.mu_palm, round(alpha, 9), p)


def plan_pick(robot: RobotDescription, obj: ObjectLike, support_angle_rad: float,
              params: PickParams) -> PickPlan:
    """The object's plan over the robot's tuning ``params`` (module docstring). Fields the
    caller set away from the robot's tuning are kept (``delta0_m``, ``tilt_s``, ...).

    Raises:
        PlanningError: no press point from which the linkage rolls the object inside the
            force-closure region.
    """
    key = _key(robot, obj, support_angle_rad, params)
    if key not in _CACHE:
        if len(_CACHE) > 64:
            _CACHE.clear()
        _CACHE[key] = _plan(robot, obj, support_angle_rad, params)
    return _CACHE[key]


def x_delta_m(robot: RobotDescription) -> float:
    """The robot's X as a height up the side: the arc from X to Y (the contact rolls from X
    to Y as the side rolls onto D)."""
    palm = robot.palm
    return palm.arc_radius_m * (palm.y_normal_rad - palm.x_normal_rad)


def _friction(obj: ObjectLike, scale: float = 1.0) -> Any:
    from tiltd.mechanics.force_closure import Friction
    return Friction(obj.mu_support * scale, obj.mu_support * scale, obj.mu_palm * scale)


def _is_profile(obj: ObjectLike) -> bool:
    from tiltd.model.objects import ObjectProfile
    return isinstance(obj, ObjectProfile)


def fc_scores(obj: ObjectLike, alpha: float, deltas: list[float],
              field: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
              ) -> list[tuple[float, float]]:
    """Per initial contact: (estimated least margin, target tilt) of the paper's best straight
    tilt path from (0, delta) (:func:`tiltd.mechanics.planning.initial_scores`)."""
    from tiltd.mechanics.planning import initial_scores
    sc, t1 = initial_scores(obj, alpha, _friction(obj), np.array(deltas),  # type: ignore[arg-type]
                            field=field)
    return [(float(a), float(b)) for a, b in zip(sc, t1, strict=True)]


def fc_margin_exact(obj: ObjectLike, alpha: float, delta0: float, theta1: float) -> float:
    """The least margin of the straight path (0, delta0) -> (theta1, 0), by the LP."""
    from tiltd.mechanics.planning import evaluate_path
    return evaluate_path(obj, alpha, _friction(obj), delta0, theta1, 41).min_margin  # type: ignore[arg-type]


@dataclass(frozen=True)
class MarginTable:
    """The paper's force-closure margin on a (theta, delta) grid, made at plan time: the
    tilt's watch reads it by bilinear interpolation (no LP on the tick)."""

    theta0: float
    dtheta: float
    delta0: float
    ddelta: float
    values: tuple[tuple[float, ...], ...]    # [i theta][j delta]; -1 where the pose is invalid

    @classmethod
    def build(cls, obj: ObjectLike, alpha: float, n: int = 41,
              field: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
              ) -> MarginTable | None:
        """The table of :func:`tiltd.mechanics.planning.margin_field` (or ``field``); None
        when no tilt is valid."""
        from tiltd.mechanics.planning import margin_field
        th, de, f = field if field is not None else margin_field(
            obj, alpha, _friction(obj), n)  # type: ignore[arg-type]
        if th.size < 2:
            return None
        return cls(float(th[0]), float(th[1] - th[0]), float(de[0]), float(de[1] - de[0]),
                   tuple(tuple(float(v) for v in row) for row in f))

    def at(self, theta: float, delta: float) -> float:
        """The margin at (theta, delta), clamped to the grid (plain floats)."""
        v = self.values
        ni, nj = len(v) - 1, len(v[0]) - 1
        # min(max(x, 0.0), n - 1e-9) as the comparisons min and max make (NaN kept)
        fi = (theta - self.theta0) / self.dtheta
        fi = 0.0 if 0.0 > fi else fi
        hi = ni - 1e-9
        fi = hi if hi < fi else fi
        fj = (delta - self.delta0) / self.ddelta
        fj = 0.0 if 0.0 > fj else fj
        hi = nj - 1e-9
        fj = hi if hi < fj else fj
        i, j = int(fi), int(fj)
        wi, wj = fi - i, fj - j
        return ((1 - wi) * (1 - wj) * v[i][j] + wi * (1 - wj) * v[i + 1][j]
                + (1 - wi) * wj * v[i][j + 1] + wi * wj * v[i + 1][j + 1])


def _pivot(obj: ObjectLike, alpha: float, delta0: float) -> tuple[str, str | None]:
    from tiltd.mechanics.modes import TiltMode, classify
    if not _is_profile(obj):
        return "A", None
    ma = classify(obj, alpha, _friction(obj), delta0)  # type: ignore[arg-type]
    band_above_d = min(ma.delta_b1_m, ma.delta_b2_m) > 0.0
    pivot = "B" if ma.mode == TiltMode.WEDGE and ma.wedged and band_above_d else "A"
    return pivot, ma.mode.value


def lean_range_rad(obj: ObjectLike, alpha: float, scale: float, theta_max: float
                   ) -> tuple[float, float] | None:
    """The tilts (0.5 deg grid up to ``theta_max``) at which the object leans on the wall by
    itself with its frictions times ``scale``: (first, last) of the first run, or None."""
    from tiltd.mechanics.force_closure import stands_unaided
    from tiltd.mechanics.geometry import contact_geometry
    if not _is_profile(obj):
        return None
    fr = _friction(obj, scale)
    run: list[float] = []
    for th in np.arange(math.radians(0.5), theta_max, math.radians(0.5)):
        # the palm's contact plays no part (its force is 0): any delta on the side will do
        g = contact_geometry(obj, alpha, float(th), 0.0)  # type: ignore[arg-type]
        if g.valid and stands_unaided(g, fr, obj.mass_kg):
            run.append(float(th))
        elif run:
            break
    return (run[0], run[-1]) if run else None


def _end_of_tilt(robot: RobotDescription, obj: ObjectLike, alpha: float, p: PickParams,
                 delta0: float) -> tuple[float, tuple[float, float] | None]:
    """(target tilt, lean range): 0 (roll to D) when the contact reaches D on the arc; else
    the tilt past the least one at which the object leans on the wall by itself."""
    palm = robot.palm
    if p.tilt_theta_rad > 0.0:
        return p.tilt_theta_rad, None                  # the robot (or caller) says
    if palm.x_normal_rad + delta0 / palm.arc_radius_m <= palm.arc_to_rad - 1e-6:
        return 0.0, None                               # the contact rolls to D on the arc
    from tiltd.mechanics.geometry import theta_range_rad
    th_max = theta_range_rad(obj, alpha) if _is_profile(obj) else math.radians(60)  # type: ignore[arg-type]
    lean = lean_range_rad(obj, alpha, 1.0 - p.friction_spread, th_max)
    if lean is None:
        raise PlanningError(f"pressed {1000 * delta0:.0f} mm up its side the contact rolls past "
                            "the end of the arc and the object does not lean on the wall by "
                            "itself")
    return min(lean[0] + p.lean_margin_rad, 0.5 * (lean[0] + lean[1])), lean


_TUCKS: dict[tuple[Any, ...], tuple[list[list[float]], float, float] | str] = {}


def _searched_tuck(kin: Kinematics, obj: ObjectLike, alpha: float, theta_end: float,
                   q_end: np.ndarray, p: PickParams) -> tuple[list[list[float]], float, float]:
    """(path corners, lift crank, lift turn) of the searched tuck, cached by the geometry
    (a campaign's draws of mass and friction share it)."""
    from tiltd.control import freetuck
    key = (kin.robot.source, kin.robot.name, obj.bottom_m, obj.top_m, obj.height_m,
           tuple(obj.com_m), round(alpha, 9), round(theta_end, 9),
           round(float(q_end[0]), 6), round(float(q_end[1]), 6), p.lift_crank_rad,
           p.lift_turn_rad)
    if key not in _TUCKS:
        if len(_TUCKS) > 64:
            _TUCKS.clear()
        rest = SceneGeometry(obj, alpha)               # let go: A on the table, B on the wall
        try:
            goals = freetuck.insertion_goals(kin, rest, theta_end, q_end)
            _, pts = freetuck.search_path(kin, rest, theta_end, q_end, [g for g, _ in goals])
            dc, dt, _ = freetuck.turn_lift_clear(kin, rest, np.array(pts[-1]),
                                                 p.lift_crank_rad, p.lift_turn_rad,
                                                 wall_m=0.5 * obj.bottom_m + 0.003)
            _TUCKS[key] = (pts, dc, dt)
        except PlanningError as exc:
            _TUCKS[key] = str(exc)
    got = _TUCKS[key]
    if isinstance(got, str):
        raise PlanningError(got)
    return got


# _into_table's answers by what they depend on (the robot, the wall, the clearance and the
# paths' tables): a campaign's trials differ in mass and friction, and mostly plan the same
# approach and tilt
_INTO_TABLE: dict[tuple[Any, ...], bool] = {}
_INTO_TABLE_MAX = 256


def _into_table(planner: Any, *paths: JointPath) -> bool:
    """Whether the palm comes nearer the table than the planner's clearance on ``paths``
    (kept by their exact inputs)."""
    key = (planner.kin.robot, tuple(planner.geom.wall_normal.tolist()), planner.clear,
           *((path.sigma.tobytes(), path.q.tobytes(), path.q.shape) for path in paths))
    hit = _INTO_TABLE.get(key)
    if hit is None:
        if len(_INTO_TABLE) >= _INTO_TABLE_MAX:
            _INTO_TABLE.clear()
        hit = _INTO_TABLE[key] = any("from the table" in prob for path in paths
                                     for prob in planner.check(path, skip_object=True))
    return hit


def _plan(robot: RobotDescription, obj: ObjectLike, alpha: float, p: PickParams) -> PickPlan:
    from tiltd.control.plan import PickPlanner
    kin = Kinematics(robot)
    base = PickParams()
    notes: list[str] = []
    # where to press ------------------------------------------------------------------
    x_d = x_delta_m(robot)
    side = getattr(obj, "side_length_m", obj.height_m)
    if p.delta0_m != base.delta0_m:
        candidates = [p.delta0_m]                      # the caller chose it
    else:
        candidates = [x_d] + [float(d) for d in np.arange(
            PRESS_GRID_M * math.ceil(0.02 / PRESS_GRID_M), side - 0.002, PRESS_GRID_M)
            if abs(d - x_d) > 1e-9]
    profile = _is_profile(obj)
    field = None
    if profile:
        from tiltd.mechanics.planning import margin_field
        field = margin_field(obj, alpha, _friction(obj))  # type: ignore[arg-type]
    scores = fc_scores(obj, alpha, candidates, field) if profile else [(math.inf, 0.0)] * len(
        candidates)
    secure: list[float] = []             # press heights with a secure straight tilt
    wedged_to_d: list[float] = []        # ... where the tilt is about B and rolls to D
    best_seen, why = -math.inf, ""
    chosen = fallback = None
    for d0, (score, theta1) in zip(candidates, scores, strict=True):
        best_seen = max(best_seen, score)
        if d0 > side + robot.palm.arc_radius_m or score < p.fc_margin_min:
            continue
        margin = fc_margin_exact(obj, alpha, d0, theta1) if profile else math.inf
        if margin < p.fc_margin_min:
            continue
        secure.append(d0)
        piv, md = _pivot(obj, alpha, d0)
        planner = PickPlanner(kin, SceneGeometry(obj, alpha, pivot=piv))
        try:
            theta_end, lean = _end_of_tilt(robot, obj, alpha, p, d0)
            # an early end: planned a little past the target so the end of tilt (theta past
            # the target) fires on the path, not at its end
            tilt = planner.tilt_rolling(d0, None, theta_end + p.tilt_overshoot_rad
                                        if theta_end > 0.0 else None)
            approach = planner.approach(d0, p.standoff_m, p.overtravel_m, tilt.q[0])
        except PlanningError as exc:
            why = why or f"{1000 * d0:.0f} mm: {exc}"
            continue
        if piv == "B" and theta_end == 0.0:
            # wedged with A off the table, the object's height on the wall is a degree of
            # freedom of its own; the estimate takes B as fixed, which holds for a short tilt
            # that ends where the object leans by itself, not for one rolled down to D
            wedged_to_d.append(d0)
            continue
        cand = (d0, margin, theta1, piv, md, planner, theta_end, lean, tilt)
        if len(candidates) > 1 and _into_table(planner, approach, tilt):
            # the arc reaches its radius below the contact: a press this low puts the palm
            # into the table; kept only when no higher press clears it
            fallback = fallback or cand
            continue
        chosen = cand
        break
    if chosen is None:
        chosen = fallback
    if chosen is None:
        where = (f"pressed {1000 * candidates[0]:.0f} mm up the side of {obj.name}"
                 if len(candidates) == 1 else f"pressed anywhere up the side of {obj.name}")
        if not secure:
            raise NoSecurePress(
                f"friction cone: {where}, the paper's planner finds no straight tilt path "
                f"with a force-closure margin of {p.fc_margin_min:.2f} (the best: "
                f"{max(best_seen, 0.0):.3f})", secure)
        if wedged_to_d:
            raise NoSecurePress(
                f"wedge: pressed {_span_mm(wedged_to_d)} up the {1000 * side:.0f} mm side "
                f"of {obj.name}, where the paper's planner finds a secure tilt, the object is "
                "wedged between wall and palm with A off the table, and its tilt rolls the "
                "contact to D: the object's height on the wall is then free, and the "
                "encoders do not see it (the estimate holds B fixed, which only a tilt ending "
                "where the object leans by itself keeps)"
                + (f"; elsewhere the linkage does not roll it (at {why})" if why else ""),
                secure)
        raise NoSecurePress(
            f"the paper's planner finds a secure tilt only pressed {_span_mm(secure)} up the "
            f"{1000 * side:.0f} mm side of {obj.name}, and the linkage rolls the object from "
            f"none of them (at {why})", secure)
    delta0, margin, theta1, pivot, mode, planner, theta_end, lean, tilt = chosen
    if abs(delta0 - x_d) > 1e-9:
        notes.append(f"pressed {1000 * delta0:.0f} mm up the side, not at the robot's X "
                     f"({1000 * x_d:.1f} mm): there the paper's planner finds no path with "
                     f"margin {p.fc_margin_min:.2f}")
    new: dict[str, Any] = {"delta0_m": delta0, "tilt_pivot": pivot}
    # the end of tilt -------------------------------------------------------------------
    tuck = "corner"
    if theta_end > 0.0:
        new["tilt_theta_rad"] = theta_end
        q_end, delta_end, _ = planner.contact_on_path(tilt, theta_end)
        new["eot_delta_m"] = delta_end
        new["eot_theta_margin_rad"] = p.tilt_overshoot_rad
        if p.tilt_s == base.tilt_s or p.tilt_s == robot_tilt_s(robot, base):
            rolled = max(0.0, delta0 - delta_end)
            new["tilt_s"] = min(p.tilt_s, max(0.3, rolled / p.contact_speed_m_s))
        if lean is not None and lean[0] <= theta_end <= lean[1] and not p.tuck_waypoints:
            try:
                pts, dc, dt = _searched_tuck(kin, obj, alpha, theta_end, q_end, p)
            except PlanningError as exc:
                notes.append(f"no searched tuck ({exc}): the corner tuck")
            else:
                travel = float(np.sum(np.abs(np.diff(np.array(pts), axis=0)).max(axis=1)))
                new.update(tuck_waypoints=tuple((a, b) for a, b in pts[1:]),
                           corner_tuck_s=max(p.corner_tuck_s,
                                             travel / p.free_tuck_speed_rad_s),
                           lift_style="turn", lift_crank_rad=dc, lift_turn_rad=dt)
                tuck = "searched"
    out = replace(p, **new)
    table = MarginTable.build(obj, alpha, field=field) if profile else None
    return PickPlan(out, delta0, pivot, None if not profile else float(margin),
                    None if not profile else float(theta1), mode,
                    None if lean is None else lean[0], tuck, tuple(notes), table, tilt)


class NoSecurePress(PlanningError):
    """No press point from which the linkage rolls the object inside the force-closure
    region; ``secure_m``: the heights up the side where the paper's planner finds a secure
    straight tilt (empty: none, the friction cone rules the object out)."""

    def __init__(self, message: str, secure_m: list[float]) -> None:
        super().__init__(message)
        self.secure_m = tuple(secure_m)


def _span_mm(heights: list[float]) -> str:
    """Press heights on the grid as "280-295 mm" (one run) or "20, 35-40 mm"."""
    runs: list[list[float]] = []
    for d in sorted(heights):
        if runs and d - runs[-1][-1] <= PRESS_GRID_M + 1e-9:
            runs[-1].append(d)
        else:
            runs.append([d])
    return ", ".join(f"{1000 * r[0]:.0f}" if len(r) == 1 else
                     f"{1000 * r[0]:.0f}-{1000 * r[-1]:.0f}" for r in runs) + " mm"


def robot_tilt_s(robot: RobotDescription, base: PickParams) -> float:
    """The robot file's own ``tilt_s`` (the default when it sets none)."""
    from tiltd.control.tuning import robot_tuning
    return float(robot_tuning(robot).get("tilt_s", base.tilt_s))
