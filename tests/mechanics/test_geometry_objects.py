"""Object catalogue and contact geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tiltd.errors import ConfigError
from tiltd.mechanics.geometry import contact_arrays, contact_geometry, theta_range_rad
from tiltd.model.objects import get_object, load_catalogue, make_profile

from .helpers import random_config

PAPER_OBJECTS = {"yoga-block", "beverage-container", "steel-box-3", "steel-box-4",
                 "steel-box-6", "cardboard-box"}


def test_catalogue_has_the_papers_objects_marked_as_estimates() -> None:
    cat = load_catalogue()
    assert PAPER_OBJECTS <= set(cat)
    for obj in cat.values():
        assert obj.estimate
        assert obj.top_m >= obj.bottom_m > 0 and obj.height_m > 0 and obj.mass_kg > 0
        assert 0 <= obj.com_m[1] <= obj.height_m


def test_bad_catalogue_names_file_key_and_expectation(tmp_path: Path) -> None:
    bad = tmp_path / "objects.toml"
    bad.write_text("[objects.box]\nbottom_m = 0.2\ntop_m = 0.1\nheight_m = 0.1\nmass_kg = 1\n")
    with pytest.raises(ConfigError) as exc:
        load_catalogue(bad)
    assert str(bad) in str(exc.value) and "top_m" in str(exc.value)
    assert ">= bottom_m" in str(exc.value)
    bad.write_text("[objects.box]\nbottom_m = 'x'\n")
    with pytest.raises(ConfigError, match="bottom_m: expected a number"):
        load_catalogue(bad)
    with pytest.raises(ConfigError, match="unknown object"):
        get_object("no-such-thing")


def test_upright_rectangle_at_theta_zero() -> None:
    box = make_profile("box", 0.2, 0.2, 0.1)
    g = contact_geometry(box, np.pi / 2, 0.0, 0.04)
    assert g.valid
    assert np.allclose(g.p_a, [0.0, 0.0]) and np.allclose(g.p_b, [0.0, 0.1])
    assert np.allclose(g.p_c, [0.2, 0.04])
    assert np.allclose(g.normals, [[0, 1], [1, 0], [-1, 0]])


def test_trapezoid_overhang_keeps_a_off_the_corner() -> None:
    cup = make_profile("cup", 0.07, 0.09, 0.15)
    g = contact_geometry(cup, np.pi / 2, 0.0, 0.0)
    assert g.p_a[0] == pytest.approx(0.01)
    assert np.allclose(g.p_c, [0.08, 0.0])
    # The palm-side edge leans outwards: its inward normal points left and up.
    assert g.n_c[0] < 0 < g.n_c[1]


def test_contacts_lie_on_their_surfaces_for_random_poses() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        _prof, g = random_config(rng)
        n2 = np.array([np.sin(g.alpha_rad), -np.cos(g.alpha_rad)])
        assert g.p_a[1] == pytest.approx(0.0, abs=1e-12)
        assert float(g.p_b @ n2) == pytest.approx(0.0, abs=1e-12)
        assert np.allclose(np.linalg.norm(g.normals, axis=1), 1.0)
        # C is delta along the edge from the bottom-right corner, normal perpendicular to it.
        assert np.linalg.norm(g.p_c - g.corners_m[1]) == pytest.approx(g.delta_m)
        assert float((g.corners_m[2] - g.corners_m[1]) @ g.n_c) == pytest.approx(0, abs=1e-12)
        # The normal at C points into the object (towards its centre of mass).
        assert float((g.com_m - g.p_c) @ g.n_c) > 0
        # Bottom edge at angle theta to support #1.
        e = g.corners_m[1] - g.corners_m[0]
        assert np.arctan2(e[1], e[0]) == pytest.approx(g.theta_rad)


def test_vectorised_geometry_matches_single_calls() -> None:
    box = get_object("steel-box-4")
    th = np.linspace(0, 1.2, 7)
    de = np.linspace(0, box.side_length_m, 7)
    arr = contact_arrays(box, np.radians(61), th, de)
    for i in range(7):
        g = contact_geometry(box, np.radians(61), th[i], de[i])
        assert np.allclose(arr.points[i], g.points) and np.allclose(arr.normals[i], g.normals)
        assert arr.valid[i] == g.valid


def test_gravity_wrench_and_theta_range() -> None:
    box = make_profile("box", 0.2, 0.2, 0.1, mass_kg=2.0)
    g = contact_geometry(box, np.pi / 2, 0.0, 0.0)
    w = g.gravity_wrench(2.0)
    assert w[1] == pytest.approx(-2.0 * 9.80665)
    assert w[2] == pytest.approx(-0.1 * 2.0 * 9.80665)   # centre of mass at x = 0.1
    assert theta_range_rad(box, np.pi / 2) == pytest.approx(np.pi / 2)
    # A support leaning over the object stops the tilt before 90 deg.
    assert theta_range_rad(box, np.radians(61)) < np.pi / 2
