"""Maps: the fast interval search equals LPs at every grid point."""

from __future__ import annotations

import numpy as np
import pytest

from tiltd.mechanics.force_closure import MARGIN_TOL, Friction
from tiltd.mechanics.geometry import contact_arrays
from tiltd.mechanics.maps import (
    force_closure_map,
    grid_axes,
    margin_map,
    naive_map,
    necessary_mask,
)
from tiltd.model.objects import get_object, make_profile

CASES = [
    ("yoga-block", 90.0, Friction(0.1, 0.1, 0.1)),
    ("yoga-block", 90.0, Friction(0.1, 0.1, 0.2)),
    ("yoga-block-upright", 90.0, Friction(0.3, 0.2, 0.6)),
    ("steel-box-4", 61.0, Friction(0.1, 0.1, 0.1)),
    ("beverage-container", 90.0, Friction(0.2, 0.2, 0.5)),
]


@pytest.mark.parametrize("name,alpha_deg,friction", CASES)
def test_fast_map_equals_every_point_lp(name: str, alpha_deg: float,
                                        friction: Friction) -> None:
    obj = get_object(name)
    th, de = grid_axes(obj, 41, 37)
    full = margin_map(obj, np.radians(alpha_deg), friction, th, de) > MARGIN_TOL
    fast = force_closure_map(obj, np.radians(alpha_deg), friction, th, de, workers=1,
                             stride=5)
    assert 0 < full.sum() < full.size
    assert np.array_equal(fast.closed, full)
    assert fast.lp_count < full.size
    # Each row (fixed theta) is one interval of delta: the property the search relies on.
    for row in full:
        assert np.count_nonzero(np.diff(row.astype(int))) <= 2


def test_two_workers_give_the_same_map() -> None:
    obj = get_object("yoga-block")
    th, de = grid_axes(obj, 30)
    fr = Friction(0.1, 0.1, 0.2)
    one = force_closure_map(obj, np.pi / 2, fr, th, de, workers=1)
    two = force_closure_map(obj, np.pi / 2, fr, th, de, workers=2)
    assert np.array_equal(one.closed, two.closed)


def test_naive_baseline_agrees() -> None:
    obj = get_object("steel-box-3")
    th, de = grid_axes(obj, 12)
    fr = Friction(0.1, 0.1, 0.2)
    assert np.array_equal(naive_map(obj, np.radians(61), fr, th, de).closed,
                          force_closure_map(obj, np.radians(61), fr, th, de, workers=1).closed)


def test_larger_palm_friction_gives_a_larger_region() -> None:
    obj = get_object("yoga-block")
    th, de = grid_axes(obj, 50)
    small = force_closure_map(obj, np.pi / 2, Friction(0.1, 0.1, 0.1), th, de, workers=1)
    large = force_closure_map(obj, np.pi / 2, Friction(0.1, 0.1, 0.2), th, de, workers=1)
    assert np.all(large.closed[small.closed])
    assert large.closed.sum() > small.closed.sum()


def test_necessary_conditions_never_drop_a_closed_configuration() -> None:
    rng = np.random.default_rng(7)
    for _ in range(5):
        obj = make_profile("r", rng.uniform(0.05, 0.3), 0.3, rng.uniform(0.05, 0.3))
        alpha = np.radians(rng.uniform(55, 90))
        th, de = grid_axes(obj, 25)
        mu = rng.uniform(0.05, 0.6, 3)
        full = margin_map(obj, alpha, Friction(*mu), th, de) > MARGIN_TOL
        tt, dd = np.meshgrid(th, de, indexing="ij")
        arr = contact_arrays(obj, alpha, tt.ravel(), dd.ravel())
        need = necessary_mask(arr.points, arr.normals, mu).reshape(full.shape)
        assert np.all(need[full])
        assert not np.all(need)       # and they do prune something


def test_fast_map_is_exact_on_random_objects_and_frictions() -> None:
    rng = np.random.default_rng(11)
    for _ in range(8):
        bottom = rng.uniform(0.04, 0.3)
        obj = make_profile("r", bottom, bottom + rng.uniform(0.0, 0.06), rng.uniform(0.03, 0.3))
        alpha = np.radians(rng.uniform(50, 90))
        fr = Friction(*rng.uniform(0.02, 0.7, 3))
        th, de = grid_axes(obj, 45, 31)
        full = margin_map(obj, alpha, fr, th, de) > MARGIN_TOL
        fast = force_closure_map(obj, alpha, fr, th, de, workers=1, stride=6)
        assert np.array_equal(fast.closed, full)


def test_map_without_friction_is_empty() -> None:
    obj = get_object("yoga-block")
    th, de = grid_axes(obj, 25)
    fr = Friction(0.0, 0.0, 0.0)
    assert not force_closure_map(obj, np.pi / 2, fr, th, de, workers=1).closed.any()
    assert np.all(margin_map(obj, np.pi / 2, fr, th, de) <= MARGIN_TOL)
