"""Force closure: agreement with an independent formulation and solver, and its properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tiltd.mechanics.force_closure import (
    MARGIN_TOL,
    BatchSolver,
    ForceClosureSolver,
    Friction,
    force_closure,
    holding_force,
    margins_batch,
)
from tiltd.mechanics.geometry import contact_geometry
from tiltd.model.objects import get_object, make_profile

from .helpers import closed_by_edges, margin_by_linprog, random_config


def test_agrees_with_cone_edge_lp_on_thousands_of_random_configurations() -> None:
    rng = np.random.default_rng(1)
    solver = ForceClosureSolver()
    n, ambiguous, closed_count = 2500, 0, 0
    for _ in range(n):
        _, g = random_config(rng)
        mu = rng.uniform(0.01, 1.0, 3)
        res = solver.solve(g, Friction(*mu))
        if abs(res.margin) < 1e-5:       # on the boundary: both solvers are at their tolerance
            ambiguous += 1
            continue
        assert res.closed == closed_by_edges(g, mu), (g.to_dict(), mu, res.margin)
        closed_count += res.closed
    assert ambiguous < n * 0.01
    # Both verdicts occur often enough for the agreement to mean something.
    assert 0.1 * n < closed_count < 0.9 * n


def test_margin_equals_an_independently_built_lp_solved_by_highs() -> None:
    rng = np.random.default_rng(2)
    solver = ForceClosureSolver()
    for _ in range(300):
        _, g = random_config(rng)
        mu = rng.uniform(0.0, 1.0, 3)
        ours = solver.solve(g, Friction(*mu)).margin
        theirs = margin_by_linprog(g, mu)
        if np.isinf(theirs):
            assert ours == -np.inf
        else:
            assert ours == pytest.approx(theirs, abs=1e-6)


def test_batched_margins_equal_single_solves() -> None:
    rng = np.random.default_rng(3)
    cfgs = [random_config(rng)[1] for _ in range(150)]
    mu = rng.uniform(0.05, 0.8, (150, 3))
    pts = np.stack([g.points for g in cfgs])
    nrm = np.stack([g.normals for g in cfgs])
    single = ForceClosureSolver()
    ref = np.array([single.solve(g, Friction(*m)).margin for g, m in zip(cfgs, mu)])
    assert np.allclose(BatchSolver(chunk=16).margins(pts, nrm, mu), ref, atol=1e-6)
    assert np.allclose(margins_batch(pts, nrm, mu), ref, atol=1e-6)


def test_no_friction_anywhere_means_no_force_closure() -> None:
    rng = np.random.default_rng(4)
    solver = ForceClosureSolver()
    for _ in range(500):
        _, g = random_config(rng)
        res = solver.solve(g, Friction(0.0, 0.0, 0.0))
        assert not res.closed
        assert res.margin <= MARGIN_TOL


def test_raising_any_friction_never_removes_a_configuration() -> None:
    rng = np.random.default_rng(5)
    solver = ForceClosureSolver()
    gained = 0
    for _ in range(800):
        _, g = random_config(rng)
        mu = rng.uniform(0.0, 0.6, 3)
        raised = mu.copy()
        raised[rng.integers(3)] += rng.uniform(0.0, 0.6)
        before = solver.solve(g, Friction(*mu))
        after = solver.solve(g, Friction(*raised))
        assert after.margin >= before.margin - 1e-7
        if before.closed:
            assert after.closed
        gained += after.closed and not before.closed
    assert gained > 0      # raising friction does add configurations


def test_wedged_configuration_by_hand() -> None:
    # Upright rectangle in a 90 deg corner, palm at the height of B: horizontal squeeze
    # between B and C plus A below: force closure for moderate friction, none without.
    box = get_object("yoga-block-upright")
    g = contact_geometry(box, np.pi / 2, np.radians(5.0), 0.9 * box.height_m)
    assert force_closure(g, Friction(0.3, 0.3, 0.5)).closed
    assert not force_closure(g, Friction(0.0, 0.0, 0.0)).closed
    # The internal force the LP returns is self-balanced and inside every cone.
    res = force_closure(g, Friction(0.3, 0.3, 0.5))
    f = res.internal_force
    assert f[:, 0].sum() == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.abs(f[:, 1]) <= np.array([0.3, 0.3, 0.5]) * f[:, 0] + 1e-7)


def test_invalid_pose_is_never_closed() -> None:
    box = get_object("yoga-block")
    g = contact_geometry(box, np.pi / 2, 0.3, 2.0 * box.side_length_m)
    assert not g.valid
    assert not force_closure(g, Friction(1.0, 1.0, 1.0)).closed


def test_holding_force_scales_with_mass_and_is_finite_in_force_closure() -> None:
    box = get_object("yoga-block")
    fr = Friction(0.1, 0.1, 0.2)
    g = contact_geometry(box, np.pi / 2, np.radians(40.0), 0.5 * box.height_m)
    assert force_closure(g, fr).closed
    f1 = holding_force(g, fr, 1.0)
    f2 = holding_force(g, fr, 2.0)
    assert 0.0 < f1 < np.inf
    assert f2 == pytest.approx(2.0 * f1, rel=1e-5)


@settings(max_examples=150, deadline=None)
@given(bottom=st.floats(0.04, 0.3), extra=st.floats(0.0, 0.08), height=st.floats(0.03, 0.3),
       alpha_deg=st.floats(50.0, 90.0), theta_deg=st.floats(0.0, 90.0), s=st.floats(0.0, 1.0),
       scale=st.floats(0.1, 10.0), mu=st.tuples(*[st.floats(0.0, 1.0)] * 3))
def test_margin_does_not_depend_on_size_or_mass(bottom: float, extra: float, height: float,
                                               alpha_deg: float, theta_deg: float, s: float,
                                               scale: float,
                                               mu: tuple[float, float, float]) -> None:
    small = make_profile("a", bottom, bottom + extra, height, mass_kg=1.0)
    big = make_profile("b", scale * bottom, scale * (bottom + extra), scale * height,
                       mass_kg=7.0)
    alpha, theta = np.radians(alpha_deg), np.radians(theta_deg)
    g1 = contact_geometry(small, alpha, theta, s * small.side_length_m)
    g2 = contact_geometry(big, alpha, theta, s * big.side_length_m)
    assert g1.valid == g2.valid
    r1 = force_closure(g1, Friction(*mu))
    r2 = force_closure(g2, Friction(*mu))
    if np.isfinite(r1.margin) and np.isfinite(r2.margin):
        assert r1.margin == pytest.approx(r2.margin, rel=1e-6, abs=1e-6)
    if abs(r1.margin) > 1e-5:
        assert r1.closed == r2.closed


@settings(max_examples=300, deadline=None)
@example(bottom=0.125, extra=0.015625, height=0.125, alpha_deg=64.0, theta_deg=0.0, s=5e-10,
         mu=(1.0, 0.25, 0.5))          # C 0.1 nm from D: the reference LP's simplex is undecided
@given(bottom=st.floats(0.04, 0.3), extra=st.floats(0.0, 0.08), height=st.floats(0.03, 0.3),
       alpha_deg=st.floats(50.0, 90.0), theta_deg=st.floats(0.0, 90.0), s=st.floats(0.0, 1.0),
       mu=st.tuples(*[st.floats(0.01, 1.0)] * 3))
def test_verdict_agrees_with_highs_including_edge_poses(bottom: float, extra: float,
                                                       height: float, alpha_deg: float,
                                                       theta_deg: float, s: float,
                                                       mu: tuple[float, float, float]) -> None:
    obj = make_profile("h", bottom, bottom + extra, height)
    g = contact_geometry(obj, np.radians(alpha_deg), np.radians(theta_deg),
                         s * obj.side_length_m)
    res = force_closure(g, Friction(*mu))
    if g.valid and abs(res.margin) > 1e-5:
        assert res.closed == closed_by_edges(g, np.array(mu))
