"""Design search: the robot variant that the verdict accepts for most of a family of objects.

A variant is the start robot with some of its numbers changed (:data:`BOX` names them): the
motor axes O (``base_x``, ``base_z``), the pin J in the palm frame (``pin_r`` at ``pin_deg``),
the palm's mount, the tail's length, the palm's arc: its radius (``arc_radius_m``; X and Y keep
their angles on it, so X's height up the side scales with it) and where it ends
(``arc_to_deg``, the tail leaves it there), point X on the arc (``x_deg``: with Y fixed, how
high up the side the palm first presses) and the robot's tuck tuning (``turn_deg``,
``lower_deg``, ``bump_rad``, ``flush_deg``: the ``[pick]`` fields ``corner_turn_rad``,
``corner_lower_rad``, ``corner_bump_rad``, ``flush_theta_rad``). The crank's length follows
from O and J: its circle passes through the pin at the slam pose on a reference object (X on
its side); the motors' zero offsets put q = 0 at that pose, as in the packaged robots.

Each variant is scored by the verdict alone (:func:`tiltd.control.design.check_design`, no
physics): ``accepted``, the number of the family's objects it accepts, and ``objective`` =
accepted + a closeness in [0, 1) of the rejected ones (how far the tuck turns before it loses
corner D, how near the tuck comes to clearing the table, how near the lift's support comes to
the tail's tip), so the count decides and the closeness guides the search between counts.

The search runs in generations of ``batch`` variants: the first holds the start robot, each
later one random variants in the box (a share ``explore``) and perturbations of the best five
so far (step ``step`` times the box's width, normal). All draws come from one generator seeded
with ``seed``, and a generation's variants are scored against the best of the generations
before it, so the result is the same for a seed whatever the number of worker processes. A
variant is dropped once it rejects more objects than the best so far (it cannot beat it).
By default the search scores one object per shape (the heaviest of those that differ only in
mass: the linkage's part of the verdict does not depend on the mass), then scores the start
and the best few variants on the whole family and keeps the best of those.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tiltd.control import tuning
from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.errors import ConfigError, TiltdError
from tiltd.model.kinematics import rot
from tiltd.model.robot import MotorJoint, PalmProfile, RobotDescription, load_robot

# the searchable numbers: (low, high); metres, degrees or radians as named
BOX: dict[str, tuple[float, float]] = {
    "base_x": (0.10, 0.42), "base_z": (0.18, 0.50),
    "pin_r": (0.03, 0.16), "pin_deg": (-60.0, 100.0),
    "mount_deg": (-200.0, -100.0),
    "tail_m": (0.15, 0.28),
    "arc_radius_m": (0.02, 0.05),
    "arc_to_deg": (282.0, 330.0),
    "x_deg": (150.0, 178.0),
    "turn_deg": (90.0, 150.0), "lower_deg": (-26.0, 6.0), "bump_rad": (-0.05, 0.30),
    "flush_deg": (0.0, 56.0),
}
# what a search varies unless told otherwise: the linkage, the tail, the arc, the tuck
DEFAULT_VARY = ("base_x", "base_z", "pin_r", "pin_deg", "tail_m", "arc_to_deg",
                "turn_deg", "lower_deg", "bump_rad")
# [pick] fields the tuck parameters set
_PICK_KEYS = {"turn_deg": "corner_turn_rad", "lower_deg": "corner_lower_rad",
              "bump_rad": "corner_bump_rad", "flush_deg": "flush_theta_rad"}
_DEG = {"turn_deg", "lower_deg", "flush_deg"}


class DesignSearchError(TiltdError):
    """A variant cannot be built (its slam pose has no linkage) or the search is misconfigured."""


@dataclass(frozen=True)
class SearchSpec:
    """What to search: the start robot, the family, which numbers vary and within what box."""

    robot: str                                  # packaged name or TOML path
    objects: tuple[ObjectLike, ...]
    reference: ObjectLike                       # the crank is fitted to the slam on it
    support_angle_rad: float = math.pi / 2
    vary: tuple[str, ...] = DEFAULT_VARY
    box: tuple[tuple[str, float, float], ...] = ()   # overrides of BOX: (name, low, high)
    name: str = "design"                        # the variant's robot name

    def bounds(self) -> dict[str, tuple[float, float]]:
        out = dict(BOX)
        out.update({k: (lo, hi) for k, lo, hi in self.box})
        return out


def start_params(robot: RobotDescription) -> dict[str, float]:
    """The variant that is ``robot`` itself."""
    p = tuning.apply_tuning(PickParams(), robot)
    return {"base_x": robot.base_m[0], "base_z": robot.base_m[1],
            "pin_r": math.hypot(*robot.pin_m),
            "pin_deg": math.degrees(math.atan2(robot.pin_m[1], robot.pin_m[0])),
            "mount_deg": math.degrees(robot.mount_rad),
            "tail_m": robot.palm.tail_length_m,
            "arc_radius_m": robot.palm.arc_radius_m,
            "arc_to_deg": math.degrees(robot.palm.arc_to_rad),
            "x_deg": math.degrees(robot.palm.x_normal_rad),
            "turn_deg": math.degrees(p.corner_turn_rad),
            "lower_deg": math.degrees(p.corner_lower_rad), "bump_rad": p.corner_bump_rad,
            "flush_deg": math.degrees(p.flush_theta_rad)}


def build_variant(base: RobotDescription, x: dict[str, float], reference: ObjectLike,
                  support_angle_rad: float = math.pi / 2, name: str = "design"
                  ) -> RobotDescription:
    """The robot of variant ``x`` (every :data:`BOX` key): the crank's length and the motors'
    zero offsets fitted to the slam pose on ``reference`` (X on its side, Y - X of arc up it).

    Raises:
        DesignSearchError: the palm's profile is invalid (X or Y off the arc) or the crank
            would be shorter than 2 cm.
    """
    palm: PalmProfile = replace(base.palm, tail_length_m=x["tail_m"],
                                arc_radius_m=x["arc_radius_m"],
                                arc_to_rad=math.radians(x["arc_to_deg"]),
                                x_normal_rad=math.radians(x["x_deg"]))
    if palm.arc_radius_m <= palm.thickness_m:
        raise DesignSearchError(f"the arc's radius ({1000 * palm.arc_radius_m:.1f} mm) must "
                                f"exceed the palm's thickness ({1000 * palm.thickness_m:.1f} mm)")
    if not palm.arc_from_rad <= palm.x_normal_rad < palm.y_normal_rad <= palm.arc_to_rad:
        raise DesignSearchError(f"X ({x['x_deg']:.1f} deg) and Y "
                                f"({math.degrees(palm.y_normal_rad):.1f} deg) must lie on the "
                                f"arc in that order (arc to {x['arc_to_deg']:.1f} deg)")
    pin = np.array([x["pin_r"] * math.cos(math.radians(x["pin_deg"])),
                    x["pin_r"] * math.sin(math.radians(x["pin_deg"]))])
    mount = math.radians(x["mount_deg"])
    geom = SceneGeometry(reference, support_angle_rad)
    rho = palm.arc_radius_m
    delta0 = rho * (palm.y_normal_rad - palm.x_normal_rad)
    c_pt = geom.contact_c(0.0, delta0)
    _, _, nf = geom.side_frame(0.0)
    centre = c_pt + rho * nf
    phi = math.atan2(-nf[1], -nf[0]) - palm.x_normal_rad
    j = centre + rot(phi) @ pin
    o = np.array([x["base_x"], x["base_z"]])
    crank = float(np.hypot(*(j - o)))
    if crank < 0.02:
        raise DesignSearchError(f"the crank would be {1000 * crank:.1f} mm long")
    a1 = math.atan2(j[1] - o[1], j[0] - o[0])
    motors = []
    for m in base.motors:
        world0 = a1 if m.role == "crank" else phi - mount
        # the same turn as the base robot's zero when the pose is the same (no 2 pi jumps)
        world0 = m.zero_offset_rad + math.remainder(world0 - m.zero_offset_rad, 2 * math.pi)
        motors.append(MotorJoint(m.motor_id, m.role, m.direction, world0,
                                 m.q_min_rad, m.q_max_rad, m.rated_torque_nm))
    return replace(base, name=name, base_m=(float(o[0]), float(o[1])), crank_m=crank,
                   pin_m=(float(pin[0]), float(pin[1])), mount_rad=mount, palm=palm,
                   motors=tuple(motors))


def variant_pick(base: RobotDescription, robot: RobotDescription,
                 x: dict[str, float]) -> dict[str, Any]:
    """The variant's ``[pick]`` table: the base robot's (without its per-object tables), the
    tuck's fields from ``x``, the tuck's press scaled with the crank's length (the same force
    at the pin)."""
    pick = dict(tuning.robot_tuning(base))
    default = PickParams()
    for k, field_name in _PICK_KEYS.items():
        v = math.radians(x[k]) if k in _DEG else float(x[k])
        if field_name in pick or v != getattr(default, field_name):
            pick[field_name] = v
    if "corner_press_tau_nm" in pick:
        pick["corner_press_tau_nm"] = pick["corner_press_tau_nm"] * robot.crank_m / base.crank_m
    return pick


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        t = f"{v:.6g}" if abs(v) >= 1e-4 or v == 0.0 else repr(v)
        return t if any(c in t for c in ".en") else t + ".0"     # stays a TOML float
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def robot_toml(robot: RobotDescription, pick: dict[str, Any], header: str = "",
               description: str = "") -> str:
    """A robot description file (the schema of :func:`tiltd.model.robot.load_robot`) for
    ``robot`` with the ``[pick]`` table ``pick``; ``header`` becomes its leading comment."""
    p = robot.palm
    lines = [f"# {ln}".rstrip() for ln in header.splitlines()] + ([""] if header else [])
    lines += ["[robot]", f"name = {_toml_value(robot.name)}",
              f"description = {_toml_value(description or robot.name)}", "",
              "[linkage]",
              f"base_m = [{robot.base_m[0]:.5f}, {robot.base_m[1]:.5f}]    # O: the motor axes",
              f"crank_m = {robot.crank_m:.5f}              # |OJ| (through J at the slam pose)",
              f"parallel_m = {robot.parallel_m:.5f}",
              f"link_mass_kg = {robot.link_mass_kg:g}",
              f"min_parallelogram_deg = {math.degrees(robot.min_parallelogram_rad):.4g}", "",
              "[palm]",
              f"arc_radius_m = {p.arc_radius_m:g}",
              f"arc_from_deg = {math.degrees(p.arc_from_rad):.3f}",
              f"arc_to_deg = {math.degrees(p.arc_to_rad):.3f}",
              f"tail_length_m = {p.tail_length_m:.4f}",
              f"width_m = {p.width_m:g}", f"thickness_m = {p.thickness_m:g}",
              f"mass_kg = {p.mass_kg:g}",
              f"x_normal_deg = {math.degrees(p.x_normal_rad):.3f}",
              f"y_normal_deg = {math.degrees(p.y_normal_rad):.3f}",
              f"pin_m = [{robot.pin_m[0]:.6f}, {robot.pin_m[1]:.6f}]    # J, palm frame",
              f"mount_deg = {math.degrees(robot.mount_rad):.3f}"]
    for m in robot.motors:
        lines += ["", "[[motors]]", f"id = {m.motor_id}", f"role = {_toml_value(m.role)}",
                  f"direction = {m.direction}",
                  f"zero_offset_rad = {m.zero_offset_rad:.5f}      # q = 0 at the slam pose",
                  f"q_min_rad = {m.q_min_rad:g}", f"q_max_rad = {m.q_max_rad:g}"]
        if m.rated_torque_nm is not None:
            lines.append(f"rated_torque_nm = {m.rated_torque_nm:g}")
    lines += ["", "[pick]"] + [f"{k} = {_toml_value(v)}" for k, v in pick.items()]
    return "\n".join(lines) + "\n"


def closeness(row: dict[str, Any]) -> float:
    """How near a rejected object's verdict comes to accepting it, in [0, 1): by the stage of
    the pick its limit is met at and the figure behind it (see module docstring)."""
    lim, f = row.get("limit"), row.get("figures") or {}
    if lim == "tuck_gap":
        turn = f.get("tuck_turn_deg") or 1.0
        return 0.1 + 0.4 * min(1.0, max(0.0, (f.get("tuck_reach_deg") or 0.0) / turn))
    if lim == "collision_table":
        c = f.get("tuck_min_table_clearance_mm", f.get("min_table_clearance_mm", -20.0))
        return 0.5 + 0.4 * min(1.0, max(0.0, 1.0 + (c if c is not None else -20.0) / 20.0))
    if lim == "lift_support":
        m = f.get("lift_margin_worst_mm")
        return 0.5 + 0.4 * min(1.0, max(0.0, 1.0 + (m if m is not None else -40.0) / 40.0))
    if lim in ("collision_wall", "collision_object"):
        return 0.1
    return 0.0


def _verdict(robot: RobotDescription, obj: ObjectLike, alpha: float) -> dict[str, Any]:
    from tiltd.control.design import check_design
    try:
        rep = check_design(robot, obj, alpha, sweep_x=False)
    except (TiltdError, ArithmeticError, ValueError) as exc:
        # a variant far from any working linkage can break the planner's numerics
        return {"object": obj.name, "pickable": False, "limit": "error",
                "reason": f"{type(exc).__name__}: {exc}", "figures": {}}
    d = rep.to_dict()
    return {"object": obj.name, "pickable": bool(d["pickable"]), "limit": d["limit"],
            "reason": d["reason"], "figures": d["limits"][0]["figures"] if d["limits"] else {}}


def screen_objects(objects: Sequence[ObjectLike]) -> tuple[ObjectLike, ...]:
    """One object per shape (every number but the mass equal): the heaviest. The linkage's
    part of the verdict does not depend on the mass; the torque's does, and grows with it."""
    groups: dict[tuple[Any, ...], ObjectLike] = {}
    for o in objects:
        key = (getattr(o, "shape", ""), o.bottom_m, o.top_m, o.height_m,
               getattr(o, "depth_m", 0.0), getattr(o, "mu_support", 0.0),
               getattr(o, "mu_palm", 0.0), tuple(getattr(o, "com_m", ()) or ()))
        if key not in groups or o.mass_kg > groups[key].mass_kg:
            groups[key] = o
    return tuple(groups.values())


def evaluate(spec: SearchSpec, x: dict[str, float], max_rejected: int | None = None,
             workdir: str | None = None,
             objects: Sequence[ObjectLike] | None = None) -> dict[str, Any]:
    """Score variant ``x`` over ``objects`` (default ``spec.objects``; module docstring);
    stops early (``pruned``) once more than ``max_rejected`` objects are rejected."""
    base = load_robot(spec.robot)
    out: dict[str, Any] = {"x": x, "accepted": 0, "objective": -1.0, "pruned": False,
                           "verdicts": [], "limits": {}}
    try:
        robot = build_variant(base, x, spec.reference, spec.support_angle_rad, spec.name)
    except DesignSearchError as exc:
        out["why"] = str(exc)
        return out
    text = robot_toml(robot, variant_pick(base, robot, x))
    fd, path = tempfile.mkstemp(suffix=".toml", prefix="tiltd-design-", dir=workdir)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        try:
            robot = load_robot(path)
        except ConfigError as exc:
            out["why"] = str(exc)
            return out
        rejected = 0
        for obj in (spec.objects if objects is None else objects):
            v = _verdict(robot, obj, spec.support_angle_rad)
            out["verdicts"].append(v)
            if v["pickable"]:
                out["accepted"] += 1
            else:
                rejected += 1
                out["limits"][v["limit"]] = out["limits"].get(v["limit"], 0) + 1
                if max_rejected is not None and rejected > max_rejected:
                    out["pruned"] = True
                    break
    finally:
        os.unlink(path)
    rej = [v for v in out["verdicts"] if not v["pickable"]]
    if out["pruned"]:
        # below the best so far by construction: ranked by what it accepted before it stopped
        out["objective"] = out["accepted"] - 1.0
    else:
        out["objective"] = out["accepted"] + (
            0.99 * sum(closeness(v) for v in rej) / len(rej) if rej else 0.0)
    return out


def _job(args: tuple[SearchSpec, dict[str, float], int | None,
                    Sequence[ObjectLike] | None]) -> dict[str, Any]:
    spec, x, max_rej, objects = args
    return evaluate(spec, x, max_rej, objects=objects)


def search(spec: SearchSpec, *, samples: int = 64, batch: int = 8, seed: int = 0,
           explore: float = 0.25, step: float = 0.06, workers: int = 1, screen: bool = True,
           final: int = 4,
           progress: Callable[[dict[str, Any], dict[str, Any]], None] | None = None
           ) -> dict[str, Any]:
    """Search ``samples`` variants (the start robot first) for the largest accepted share of
    ``spec.objects``; deterministic for ``seed`` (module docstring). With ``screen`` the
    search scores each variant on :func:`screen_objects` (one mass per shape), then the best
    ``final`` variants and the start again on the whole family, the best of those winning.
    ``progress(result, best)`` after each variant. Returns the start's and the best's
    results (on the whole family), the history (on the screen) and the settings.

    Raises:
        DesignSearchError: an unknown parameter in ``spec.vary`` or ``spec.box``, or an empty
            family.
    """
    bounds = spec.bounds()
    unknown = sorted((set(spec.vary) | {k for k, _, _ in spec.box}) - set(BOX))
    if unknown:
        raise DesignSearchError(f"unknown design parameters {unknown}; expected some of "
                                f"{sorted(BOX)}")
    if not spec.objects:
        raise DesignSearchError("the family has no objects")
    for k, lo, hi in spec.box:
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise DesignSearchError(f"box of {k}: expected low < high, got {lo}, {hi}")
    base = load_robot(spec.robot)
    x0 = start_params(base)
    rng = np.random.default_rng(seed)
    scored = screen_objects(spec.objects) if screen else tuple(spec.objects)
    n_obj = len(scored)
    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    pool = ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        while len(history) < samples:
            k = min(batch, samples - len(history))
            xs: list[dict[str, float]] = []
            for _ in range(k):
                if not history and not xs:
                    xs.append(dict(x0))
                    continue
                x = dict(x0)
                if best is None or rng.random() < explore:
                    for p in spec.vary:
                        x[p] = float(rng.uniform(*bounds[p]))
                else:
                    top = sorted(history, key=lambda r: -r["objective"])[:5]
                    parent = top[int(rng.integers(len(top)))]["x"]
                    for p in spec.vary:
                        lo, hi = bounds[p]
                        x[p] = float(np.clip(parent[p] + step * (hi - lo) * rng.normal(),
                                             lo, hi))
                xs.append(x)
            max_rej = None if best is None else n_obj - best["accepted"]
            jobs = [(spec, x, max_rej, scored) for x in xs]
            results = (list(pool.map(_job, jobs)) if pool is not None
                       else [_job(j) for j in jobs])
            for r in results:
                r["index"] = len(history)
                history.append(r)
                if best is None or r["objective"] > best["objective"]:
                    best = r
                if progress is not None:
                    progress(r, best)
        assert best is not None
        start = history[0]
        if len(scored) < len(spec.objects):
            # the finalists on the whole family: the start and the best distinct variants
            ranked = sorted((r for r in history[1:] if not r["pruned"]),
                            key=lambda r: (-r["objective"], r["index"]))
            finalists = [start] + ranked[:final]
            jobs = [(spec, r["x"], None, None) for r in finalists]
            full = (list(pool.map(_job, jobs)) if pool is not None
                    else [_job(j) for j in jobs])
            for r, f in zip(finalists, full, strict=True):
                f["index"] = r["index"]
            start = full[0]
            best = max(full, key=lambda r: (r["objective"], -r["index"]))
    finally:
        if pool is not None:
            pool.shutdown()
    n_obj = len(spec.objects)
    return {
        "robot": spec.robot, "name": spec.name, "reference": spec.reference.name,
        "support_angle_deg": math.degrees(spec.support_angle_rad),
        "objects": [o.name for o in spec.objects],
        "screen": [o.name for o in scored], "vary": list(spec.vary),
        "box": {k: list(bounds[k]) for k in spec.vary}, "samples": len(history),
        "batch": batch, "seed": seed, "explore": explore, "step": step,
        "start": _summary(start, n_obj), "best": _summary(best, n_obj),
        "history": [{"index": r["index"], "accepted": r["accepted"],
                     "objective": round(r["objective"], 4), "pruned": r["pruned"],
                     "limits": r["limits"], "x": {p: round(r["x"][p], 6) for p in spec.vary}}
                    for r in history],
    }


def _summary(r: dict[str, Any], n_obj: int) -> dict[str, Any]:
    return {"index": r.get("index", 0), "x": r["x"], "accepted": r["accepted"],
            "objects": n_obj, "accepted_share": r["accepted"] / n_obj,
            "objective": r["objective"], "pruned": r["pruned"], "limits": r["limits"],
            "verdicts": r["verdicts"], **({"why": r["why"]} if "why" in r else {})}


def write_variant(spec: SearchSpec, x: dict[str, float], path: str | Path,
                  header: str = "", description: str = "") -> RobotDescription:
    """Write variant ``x`` as a robot file at ``path``; returns it as loaded from there."""
    base = load_robot(spec.robot)
    robot = build_variant(base, x, spec.reference, spec.support_angle_rad, spec.name)
    text = robot_toml(robot, variant_pick(base, robot, x), header, description)
    Path(path).write_text(text, encoding="utf-8")
    return load_robot(path)


def describe_change(base: dict[str, float], x: dict[str, float],
                    vary: Sequence[str]) -> list[str]:
    """The variant's changes from the start, one line per changed number."""
    units = {"base_x": ("mm", 1000), "base_z": ("mm", 1000), "pin_r": ("mm", 1000),
             "tail_m": ("mm", 1000), "arc_radius_m": ("mm", 1000)}
    out = []
    for p in vary:
        u, f = units.get(p, ("deg" if p.endswith("_deg") else "rad", 1))
        a, b = base[p] * f, x[p] * f
        if abs(b - a) > 1e-6 * max(1.0, abs(a)):
            out.append(f"{p}: {a:.4g} -> {b:.4g} {u} ({b - a:+.3g})")
    return out
