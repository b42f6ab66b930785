"""End-to-end runs of ``tiltd plan`` and ``tiltd plan point``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tiltd.cli import main


def test_plan_writes_json_and_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, png = tmp_path / "plan.json", tmp_path / "plan.png"
    rc = main(["plan", "--object", "yoga-block", "--support-angle", "90", "--mu-a", "0.1",
               "--mu-b", "0.1", "--mu-c", "0.1,0.2", "--grid", "40", "--workers", "1",
               "--json", str(js), "--plot", str(png)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "{B'1 C B'2}" in out and "min margin" in out
    data = json.loads(js.read_text())
    assert len(data["theta_deg"]) == 40 and len(data["delta_m"]) == 40
    assert set(data["maps"]) == {"0.1", "0.2"}
    for grid in data["maps"].values():
        assert len(grid) == 40 and all(len(row) == 40 for row in grid)
        assert all(isinstance(v, bool) for row in grid for v in row)
    # The larger friction gives the larger region.
    n = {k: sum(map(sum, g)) for k, g in data["maps"].items()}
    assert n["0.2"] > n["0.1"] > 0
    assert data["path"][0][0] == 0.0 and data["path"][-1][1] == 0.0
    assert all(len(p) == 2 for p in data["path"])
    assert data["mode"] == "{B'1 C B'2}"
    assert data["elapsed_s"] > 0
    assert png.stat().st_size > 10_000


def test_plan_point_prints_verdict_and_margin(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["plan", "point", "--theta", "30", "--delta", "0.03", "--mu-a", "0.1",
               "--mu-b", "0.1", "--mu-c", "0.2"])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert data["closed"] is True and data["margin"] > 0
    assert data["geometry"]["valid"] is True
    rc = main(["plan", "point", "--theta", "0", "--delta", "0.0", "--mu-a", "0", "--mu-b", "0",
               "--mu-c", "0"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["closed"] is False and "mobility" in data


def test_plan_with_no_secure_path_and_bad_input(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    js = tmp_path / "p.json"
    rc = main(["plan", "--mu-a", "0", "--mu-b", "0", "--mu-c", "0", "--grid", "10",
               "--workers", "1", "--json", str(js)])
    assert rc == 1          # no secure path: the job failed (exit 1, not 3)
    data = json.loads(js.read_text())
    assert data["path"] == [] and "path_error" in data
    capsys.readouterr()
    rc = main(["plan", "--object", "no-such-object", "--grid", "10"])
    assert rc == 1
    assert "objects.no-such-object" in capsys.readouterr().err


def test_options_before_point_are_kept(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["plan", "--object", "steel-box-4", "--support-angle", "61", "point",
               "--theta", "10", "--delta", "0.02", "--mu-c", "0.3"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert data["object"] == "steel-box-4" and data["support_angle_deg"] == 61.0
    assert data["mu_c"] == 0.3 and data["mu_a"] == 0.2      # catalogue default for mu_A


def test_given_path_through_invalid_poses_is_reported_not_secure(tmp_path: Path) -> None:
    js = tmp_path / "p.json"
    rc = main(["plan", "--object", "steel-box-4", "--support-angle", "61", "--grid", "20",
               "--delta0", "0.05", "--theta1", "85", "--workers", "1", "--json", str(js)])
    assert rc == 1          # no secure path: the job failed (exit 1, not 3)
    data = json.loads(js.read_text())       # strict JSON: no Infinity
    assert data["plan"]["secure"] is False and data["plan"]["min_margin"] is None
    assert len(data["path"]) == 101
