"""Planning, initial tilting modes and target mobility."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from tiltd.errors import PlanningError
from tiltd.mechanics.force_closure import Friction
from tiltd.mechanics.geometry import contact_geometry, cross2, perp
from tiltd.mechanics.mobility import critical_palm_normal, mobility_at_target, ungrasp_depth
from tiltd.mechanics.modes import TiltMode, classify, three_contact_palm_force
from tiltd.mechanics.planning import best_plan, evaluate_path
from tiltd.model.objects import get_object

from .helpers import closed_by_edges, random_config


def test_best_plan_is_secure_by_an_independent_check() -> None:
    obj = get_object("yoga-block")
    fr = Friction(0.1, 0.1, 0.1)
    plan = best_plan(obj, np.pi / 2, fr)
    assert plan.secure
    assert plan.path[0, 0] == 0.0 and plan.path[-1, 1] == 0.0
    assert plan.path[0, 1] == pytest.approx(plan.delta0_m)
    assert plan.path[-1, 0] == pytest.approx(plan.theta1_rad)
    for th, de in plan.path:
        g = contact_geometry(obj, np.pi / 2, th, de)
        assert closed_by_edges(g, fr.as_array())
    # A path that starts low and ends early leaves the set.
    assert not evaluate_path(obj, np.pi / 2, fr, 0.005, np.radians(5.0)).secure


def test_best_plan_beats_other_secure_pairs() -> None:
    obj = get_object("yoga-block")
    fr = Friction(0.1, 0.1, 0.2)
    plan = best_plan(obj, np.pi / 2, fr)
    rng = np.random.default_rng(0)
    others = [evaluate_path(obj, np.pi / 2, fr, rng.uniform(0.01, obj.side_length_m),
                            np.radians(rng.uniform(5, 89))) for _ in range(30)]
    secure = [p.min_margin for p in others if p.secure]
    assert secure
    assert plan.min_margin >= max(secure) - 2e-3


def test_ranges_constrain_the_plan_and_no_friction_has_no_plan() -> None:
    obj = get_object("yoga-block")
    fr = Friction(0.1, 0.1, 0.2)
    plan = best_plan(obj, np.pi / 2, fr, theta_target_deg=(40.0, 50.0),
                     delta_initial_m=(0.05, 0.07))
    assert 40.0 - 1e-9 <= np.degrees(plan.theta1_rad) <= 50.0 + 1e-9
    assert 0.05 - 1e-9 <= plan.delta0_m <= 0.07 + 1e-9
    with pytest.raises(PlanningError):
        best_plan(obj, np.pi / 2, Friction(0.0, 0.0, 0.0))


def test_modes_of_the_upright_block_and_the_acute_support() -> None:
    block = get_object("yoga-block-upright")
    fr = Friction(0.3, 0.3, 0.5)
    low = classify(block, np.pi / 2, fr, 0.02)
    assert low.mode is TiltMode.STICKY and not low.three_contact_feasible
    assert low.delta_b1_m > low.delta_b2_m                 # B'1 above B'2
    near_b = classify(block, np.pi / 2, fr, 0.95 * block.height_m)
    assert near_b.mode is TiltMode.WEDGE and near_b.wedged
    # An acute support turns B's cone downwards: C above both images, three-contact works.
    box = get_object("steel-box-4")
    acute = classify(box, np.radians(61.0), Friction(0.1, 0.1, 0.1), box.height_m)
    assert acute.mode is TiltMode.THREE_CONTACT
    assert acute.three_contact_feasible and 0 < acute.palm_force_n < np.inf


def test_three_contact_feasibility_agrees_with_highs() -> None:
    rng = np.random.default_rng(8)
    for _ in range(200):
        prof, g = random_config(rng)
        mu = rng.uniform(0.05, 0.8, 3)
        t = perp(g.normals)
        dirs = [g.n_a + mu[0] * t[0], g.n_b + mu[1] * t[1], g.n_c + mu[2] * t[2],
                g.n_c - mu[2] * t[2]]
        pts = [g.p_a, g.p_b, g.p_c, g.p_c]
        w = np.array([[d[0], d[1], float(cross2(p, d))] for p, d in zip(pts, dirs)]).T
        res = linprog([0, 0, 1, 1], A_eq=w, b_eq=-g.gravity_wrench(prof.mass_kg),
                      bounds=[(0, None)] * 4, method="highs")
        ours = three_contact_palm_force(g, Friction(*mu), prof.mass_kg)
        if res.status == 0:
            assert ours == pytest.approx(res.fun, rel=1e-4, abs=1e-6)
        else:
            assert res.status == 2 and ours == np.inf


def _ungrasp_brute(points: np.ndarray, normals: np.ndarray) -> bool:
    """A clockwise rotation centre with every contact strictly separating or sliding."""
    res = linprog([0, 0, -1], A_ub=np.column_stack([
        -np.stack([normals[:, 1], -normals[:, 0]], 1), np.ones(3)]),
        b_ub=-cross2(points, normals), bounds=[(None, None), (None, None), (None, 1.0)],
        method="highs")
    return res.status == 3 or (res.status == 0 and -res.fun > 1e-9)


def test_ungrasp_flips_at_the_critical_palm_orientation() -> None:
    obj = get_object("yoga-block")
    for theta_deg in (30.0, 50.0, 70.0):
        th = np.radians(theta_deg)
        g = contact_geometry(obj, np.pi / 2, th, 0.0)
        crit = critical_palm_normal(g)
        mob = mobility_at_target(obj, np.pi / 2, th)
        assert mob.critical_palm_normal_rad == pytest.approx(crit)
        signs = []
        for dphi in (-10.0, -2.0, 2.0, 10.0):
            phi = crit + np.radians(dphi)
            r = mobility_at_target(obj, np.pi / 2, th, phi)
            nrm = np.stack([g.n_a, g.n_b, [np.cos(phi), np.sin(phi)]])
            assert r.ungrasp_possible == _ungrasp_brute(g.points, nrm)
            signs.append(r.ungrasp_possible)
        assert signs[0] == signs[1] != signs[2] == signs[3]
        # At the critical angle the three normal lines meet: the depth vanishes.
        nrm = np.stack([g.n_a, g.n_b, [np.cos(crit), np.sin(crit)]])
        assert ungrasp_depth(g.points, nrm) == pytest.approx(0.0, abs=1e-12)


def test_make_plan_reports_everything_as_json() -> None:
    import json

    from tiltd.mechanics.plan_report import make_plan

    box = get_object("steel-box-4")
    fr = Friction(0.1, 0.1, 0.1)
    right = make_plan(box, np.pi / 2, fr)
    acute = make_plan(box, np.radians(61.0), fr)
    # The acute support (paper: 0/5 at 90 deg, 5/5 at 61 deg) gives the larger margin and
    # three-contact tilting {C B'1 B'2}.
    assert acute.plan.min_margin > right.plan.min_margin > 0
    assert acute.mode.mode is TiltMode.THREE_CONTACT
    data = json.loads(json.dumps(acute.to_dict(), allow_nan=False))
    assert data["plan"]["secure"] is True and data["mode"]["mode"] == "{C B'1 B'2}"
    given = make_plan(box, np.pi / 2, fr, delta0_m=0.005, theta1_rad=np.radians(5.0))
    assert not given.plan.secure


def test_one_end_fixed_and_sticky_c() -> None:
    from tiltd.mechanics.plan_report import make_plan

    obj = get_object("yoga-block")
    fr = Friction(0.1, 0.1, 0.2)
    fixed0 = make_plan(obj, np.pi / 2, fr, delta0_m=0.06)
    assert fixed0.plan.delta0_m == pytest.approx(0.06) and fixed0.plan.secure
    fixed1 = make_plan(obj, np.pi / 2, fr, theta1_rad=np.radians(45.0))
    assert np.degrees(fixed1.plan.theta1_rad) == pytest.approx(45.0) and fixed1.plan.secure
    # {B'1 B'2 C} needs a "sticky" C: infeasible with ordinary palm friction, feasible when
    # mu_C is very large.
    block = get_object("yoga-block-upright")
    assert not classify(block, np.pi / 2, Friction(0.1, 0.1, 1.0), 0.05).three_contact_feasible
    sticky = classify(block, np.pi / 2, Friction(0.1, 0.1, 5.0), 0.05)
    assert sticky.mode is TiltMode.STICKY and sticky.three_contact_feasible


def test_restraining_palm_normal_restrains() -> None:
    from tiltd.mechanics.mobility import restraining_palm_normal

    obj = get_object("steel-box-4")
    for alpha_deg, theta_deg in ((90.0, 40.0), (90.0, 70.0), (61.0, 50.0)):
        a, th = np.radians(alpha_deg), np.radians(theta_deg)
        phi = restraining_palm_normal(obj, a, th)
        assert not mobility_at_target(obj, a, th, phi).ungrasp_possible
        crit = mobility_at_target(obj, a, th).critical_palm_normal_rad
        assert mobility_at_target(obj, a, th, 2 * crit - phi).ungrasp_possible
