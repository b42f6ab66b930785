"""The robot's pickability envelope: a family of objects, each with the design check's verdict
and, for those it accepts, the simulated outcome in both tilt modes (``tiltd robot envelope``).

A family is a grid of prisms (and frusta) over bottom edge, height, mass and frictions
(:class:`Family`); :func:`default_family` spans the paper's objects. Each object is one job:
the verdict (:func:`tiltd.control.design.check_design`), then, when it is pickable,
``trials`` randomized picks per tilt mode in the direct lockstep harness
(:func:`tiltd_sim.campaign.run_campaign` with ``CAMPAIGN_SPREAD``). Jobs run in a process pool on
all cores; results come back as they finish.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from tiltd.model.objects import ObjectProfile, make_profile

MODES = ("motion-force", "motion")


@dataclass(frozen=True, slots=True)
class Family:
    """A grid of objects: every combination of the values below (SI units). ``flare_m``:
    top minus bottom edge (0: a prism; > 0: a frustum, the beverage container's shape)."""

    bottom_m: tuple[float, ...] = (0.15, 0.19, 0.23)
    height_m: tuple[float, ...] = (0.05, 0.076, 0.10)
    mass_kg: tuple[float, ...] = (0.2, 0.5)
    mu_support: tuple[float, ...] = (0.4,)
    mu_palm: tuple[float, ...] = (0.8,)
    flare_m: tuple[float, ...] = (0.0,)
    depth_m: float = 0.15

    def objects(self) -> list[ObjectProfile]:
        out = []
        for b, h, m, ms, mp, fl in itertools.product(self.bottom_m, self.height_m,
                                                     self.mass_kg, self.mu_support,
                                                     self.mu_palm, self.flare_m):
            shape = "frustum" if fl > 0.0 else "prism"
            name = (f"{shape}-b{1000 * b:.0f}-h{1000 * h:.0f}-m{1000 * m:.0f}"
                    f"-s{ms:g}-p{mp:g}" + (f"-f{1000 * fl:.0f}" if fl > 0 else ""))
            out.append(make_profile(name, b, b + fl, h, depth_m=self.depth_m, mass_kg=m,
                                    mu_support=ms, mu_palm=mp, shape=shape,
                                    source="tiltd robot envelope"))
        return out


_FAMILY_KEYS = ("bottom_m", "height_m", "mass_kg", "mu_support", "mu_palm", "flare_m")


def load_family(path: str) -> Family:
    """A family from a TOML file: a ``[family]`` table with any of ``bottom_m``, ``height_m``,
    ``mass_kg``, ``mu_support``, ``mu_palm``, ``flare_m`` (a number or a list of numbers >= 0)
    and ``depth_m`` (a number); keys left out keep :func:`default_family`'s values.

    Raises:
        ConfigError: unreadable file, bad TOML, an unknown key or a bad value (naming the
            file and the key).
    """
    import tomllib

    from tiltd.errors import ConfigError

    source = path
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(source, "<file>", f"cannot read: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<toml>", f"invalid TOML: {exc}") from exc
    table = data.get("family")
    if not isinstance(table, dict):
        raise ConfigError(source, "family", "expected a [family] table")
    fam = default_family()
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key == "depth_m":
            ok = isinstance(value, int | float) and not isinstance(value, bool) and value > 0
            if not ok or not math.isfinite(value):
                raise ConfigError(source, "family.depth_m", f"expected a number > 0, got "
                                                            f"{value!r}")
            out[key] = float(value)
            continue
        if key not in _FAMILY_KEYS:
            raise ConfigError(source, f"family.{key}", "unknown key; expected one of "
                              f"{list(_FAMILY_KEYS) + ['depth_m']}")
        vals = value if isinstance(value, list) else [value]
        if not vals or not all(isinstance(v, int | float) and not isinstance(v, bool)
                               and math.isfinite(v) and v >= 0 for v in vals):
            raise ConfigError(source, f"family.{key}",
                              f"expected a number >= 0 or a list of them, got {value!r}")
        out[key] = tuple(float(v) for v in vals)
    from dataclasses import replace
    return replace(fam, **out)


def default_family() -> Family:
    """Prisms around the yoga block (0.229 x 0.076 m, 0.2 kg) and the steel boxes
    (0.18-0.24 x 0.06-0.09 m, 0.6-0.9 kg), catalogue frictions of the yoga block."""
    return Family()


def failure_kind(failure: dict[str, Any]) -> str:
    """A failed trial's reason without its figures: the phase it failed in and the reason's
    head (``"tilt: lost load"``, ``"hold: held but not carried"``)."""
    reason = str(failure.get("failure") or "unknown")
    return f"{failure.get('failure_phase') or '?'}: {reason.split(':')[0].strip()}"


def failure_kinds(failures: Iterable[dict[str, Any]]) -> dict[str, int]:
    """How many failed trials of each :func:`failure_kind`, most frequent first."""
    counts: dict[str, int] = {}
    for f in failures:
        k = failure_kind(f)
        counts[k] = counts.get(k, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def _plan_summary(plan: dict[str, Any] | None) -> dict[str, Any] | None:
    """The verdict's plan in brief: where it presses, the tilt's pivot and end, the tuck."""
    if not plan:
        return None
    keys = ("delta0_mm", "tilt_pivot", "fc_margin", "tilt_theta_deg", "tuck")
    return {k: plan.get(k) for k in keys}


def envelope_job(args: tuple[str, ObjectProfile, float, int, int, Sequence[str]]
                 ) -> dict[str, Any]:
    """One object: the verdict and, when pickable, ``trials`` picks per mode (worker side)."""
    from tiltd.control.design import check_design
    from tiltd.control.phases import PickParams
    from tiltd.errors import ControlError, PlanningError
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import Scenario
    from tiltd_sim.campaign import run_campaign

    robot_name, obj, alpha_rad, trials, seed, modes = args
    t0 = time.perf_counter()
    robot = load_robot(robot_name)
    rep = check_design(robot, obj, alpha_rad, sweep_x=False).to_dict()
    out: dict[str, Any] = {
        "object": obj.to_dict(), "pickable": rep["pickable"], "limit": rep["limit"],
        "reason": rep["reason"], "figures": rep["limits"][0]["figures"] if rep["limits"]
        else {}, "plan": _plan_summary(rep.get("plan")), "picks": {}, "failures": {},
        "failure_kinds": {}, "sim_s": 0.0, "wall_s": 0.0, "cpu_s": 0.0}
    if rep["pickable"] and trials > 0:
        sc = Scenario(f"{obj.name}-{math.degrees(alpha_rad):g}", obj.name, alpha_rad)
        for mode in modes:
            picks, fails = 0, []
            for i in range(trials):
                # one trial at a time: a draw (mass, frictions) the planner finds no plan
                # for is that trial's failure, not the object's
                try:
                    res = run_campaign(robot, sc, PickParams(mode=mode), 1, seed + i, obj=obj)
                except ControlError as exc:
                    if not isinstance(exc.__cause__, PlanningError):
                        raise
                    fails.append({"trial": i, "seed": seed + i,
                                  "failure": f"no plan for this draw: {exc}",
                                  "failure_phase": "plan", "theta_planned_deg": None,
                                  "theta_achieved_deg": None, "theta_estimated_deg": None})
                    continue
                picks += res["successes"]
                fails += [{**f, "trial": i} for f in res["failures"]]
                out["sim_s"] += res["sim_s"]
                out["wall_s"] += res["wall_s"]
                out["cpu_s"] += res["cpu_s"]
            out["picks"][mode] = picks
            out["failures"][mode] = fails
            out["failure_kinds"][mode] = failure_kinds(fails)
    out["job_s"] = time.perf_counter() - t0
    return out


def run_envelope(objects: Iterable[ObjectProfile], *, robot: str = "default",
                 support_angle_deg: float = 90.0, trials: int = 10, seed: int = 0,
                 modes: Sequence[str] = MODES, workers: int | None = None,
                 progress: Callable[[dict[str, Any]], None] | None = None
                 ) -> dict[str, Any]:
    """Every object's verdict and picks (see module docstring), in the family's order, with
    the totals: accepted share, accepted objects picked >= 90 % in the first mode and the
    share of them that are not, the failed trials' kinds (:func:`failure_kind`) in that mode,
    speed."""
    objs = list(objects)
    alpha = math.radians(support_angle_deg)
    workers = workers or os.cpu_count() or 1
    jobs = [(robot, o, alpha, trials, seed, tuple(modes)) for o in objs]
    t0 = time.perf_counter()
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    if workers <= 1:
        for i, job in enumerate(jobs):
            results[i] = envelope_job(job)
            if progress is not None:
                progress(results[i])  # type: ignore[arg-type]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(envelope_job, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                if progress is not None:
                    progress(fut.result())
    wall = time.perf_counter() - t0
    rows = [r for r in results if r is not None]
    accepted = [r for r in rows if r["pickable"]]
    first = modes[0] if modes else None
    good = [r for r in accepted if first is not None and trials > 0
            and r["picks"].get(first, 0) >= math.ceil(0.9 * trials)]
    # the accepted objects' failed trials in the first mode, by kind
    kinds: dict[str, int] = {}
    for r in accepted:
        for k, n in r["failure_kinds"].get(first, {}).items():
            kinds[k] = kinds.get(k, 0) + n
    limits: dict[str, int] = {}
    for r in rows:
        if not r["pickable"]:
            limits[r["limit"]] = limits.get(r["limit"], 0) + 1
    sim_s = sum(r["sim_s"] for r in rows)
    trial_wall = sum(r["wall_s"] for r in rows)
    trial_cpu = sum(r["cpu_s"] for r in rows)
    return {
        "robot": robot, "support_angle_deg": support_angle_deg, "trials": trials,
        "seed": seed, "modes": list(modes), "workers": workers, "objects": len(rows),
        "accepted": len(accepted),
        "accepted_share": len(accepted) / len(rows) if rows else 0.0,
        "accepted_picked_90pct": len(good), "first_mode": first,
        "accepted_failing_share": ((len(accepted) - len(good)) / len(accepted)
                                   if accepted and trials > 0 and first else None),
        "failure_kinds": dict(sorted(kinds.items(), key=lambda kv: (-kv[1], kv[0]))),
        "limits": dict(sorted(limits.items(), key=lambda kv: -kv[1])),
        "sim_s": sim_s, "trial_wall_s": trial_wall, "trial_cpu_s": trial_cpu,
        "speed_x_real_time_per_core": sim_s / trial_cpu if trial_cpu > 0 else None,
        "wall_s": wall, "results": rows,
    }


def plot_envelope(res: dict[str, Any], path: str) -> None:
    """The envelope as a chart: bottom edge against height, one panel per mass; rejected
    objects marked by their limit, accepted ones coloured by their picks in the first mode
    and labelled with them ("B": the plan tilts the object about B, wedged)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["results"]
    masses = sorted({r["object"]["mass_kg"] for r in rows})
    fig, axes = plt.subplots(1, max(1, len(masses)), figsize=(5 * max(1, len(masses)), 4.5),
                             squeeze=False)
    markers = {"reach": "x", "torque_rating": "s", "friction_cone": "v",
               "collision_table": "^", "collision_wall": "<", "collision_object": ">",
               "tuck_gap": "D", "lift_support": "P"}
    first = res.get("first_mode")
    trials = max(1, res["trials"])
    for ax, m in zip(axes[0], masses, strict=False):
        seen: set[str] = set()
        for r in (r for r in rows if r["object"]["mass_kg"] == m):
            b, h = 1000 * r["object"]["bottom_m"], 1000 * r["object"]["height_m"]
            if r["pickable"]:
                share = r["picks"].get(first, 0) / trials if first else 0.0
                sc = ax.scatter([b], [h], c=[share], cmap="RdYlGn", vmin=0, vmax=1, s=120,
                                edgecolors="k", label=None if "ok" in seen else "pickable")
                seen.add("ok")
                # the picks out of the trials, and "B" for a tilt about B (the wedge)
                label = (f"{r['picks'][first]}/{res['trials']}" if first in r["picks"]
                         else "")
                if (r.get("plan") or {}).get("tilt_pivot") == "B":
                    label += " B"
                if label:
                    ax.annotate(label.strip(), (b, h), xytext=(8, 6),
                                textcoords="offset points", fontsize=7)
            else:
                lim = str(r["limit"])
                ax.scatter([b], [h], marker=markers.get(lim, "o"), c="grey", s=70,
                           label=None if lim in seen else lim)
                seen.add(lim)
        ax.set_title(f"mass {m:g} kg")
        ax.set_xlabel("bottom edge (mm)")
        ax.set_ylabel("height (mm)")
        ax.margins(0.15)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3)
        if "ok" in seen:
            fig.colorbar(sc, ax=ax, label=f"picks / trial ({first})")
    fig.suptitle(f"robot {res['robot']}: {res['accepted']}/{res['objects']} accepted "
                 f"at {res['support_angle_deg']:g} deg (labels: picks / trials in {first}; "
                 "B: tilted about B, wedged)" if first and res["trials"] else
                 f"robot {res['robot']}: {res['accepted']}/{res['objects']} accepted "
                 f"at {res['support_angle_deg']:g} deg")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
