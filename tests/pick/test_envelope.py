"""``tiltd robot envelope``: a family of objects, each with its verdict (and picks)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from tiltd.cli import main
from tiltd.cli.envelope import _values
from tiltd_sim.envelope import Family, default_family, failure_kinds, run_envelope


def test_values_take_lists_and_ranges() -> None:
    assert _values("0.1,0.2") == (0.1, 0.2)
    assert _values("0.1:0.3:3") == pytest.approx((0.1, 0.2, 0.3))
    for bad in ("", "a", "0.1:0.2:0", "-1", "nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            _values(bad)


def test_a_family_is_the_grid_of_its_values() -> None:
    objs = Family(bottom_m=(0.2, 0.23), height_m=(0.07,), mass_kg=(0.2, 0.4),
                  flare_m=(0.0, 0.02)).objects()
    assert len(objs) == 8 and len({o.name for o in objs}) == 8
    frusta = [o for o in objs if o.shape == "frustum"]
    assert len(frusta) == 4 and all(abs(o.top_m - o.bottom_m - 0.02) < 1e-12 for o in frusta)
    assert len(default_family().objects()) >= 12


def test_verdicts_of_a_small_family(tmp_path: Path) -> None:
    objs = Family(bottom_m=(0.19, 0.229), height_m=(0.076,), mass_kg=(0.2,)).objects()
    res = run_envelope(objs, trials=0, workers=1)
    assert res["objects"] == 2 and len(res["results"]) == 2
    by = {r["object"]["bottom_m"]: r for r in res["results"]}
    assert by[0.229]["pickable"] is True            # the yoga block's profile
    ruled_out = [r for r in res["results"] if not r["pickable"]]
    for r in ruled_out:
        assert r["limit"] and r["reason"]
        assert res["limits"][r["limit"]] >= 1
    assert res["accepted"] == 2 - len(ruled_out)
    assert res["accepted_share"] == pytest.approx(res["accepted"] / 2)
    # the accepted object's plan in brief; no picks simulated, so no failing share
    assert by[0.229]["plan"]["tilt_pivot"] in ("A", "B")
    assert by[0.229]["plan"]["delta0_mm"] > 0
    assert res["accepted_failing_share"] is None and res["failure_kinds"] == {}


def test_failed_trials_are_counted_by_phase_and_reason() -> None:
    fails = [{"failure": "lost load: no tangency for the estimate", "failure_phase": "tilt"},
             {"failure": "held but not carried: the object is on the table (1.7 N at A)",
              "failure_phase": "hold"},
             {"failure": "lost load: no tangency for the estimate", "failure_phase": "tilt"},
             {"failure": None, "failure_phase": None}]
    assert failure_kinds(fails) == {"tilt: lost load": 2, "hold: held but not carried": 1,
                                    "?: unknown": 1}
    assert list(failure_kinds(fails))[0] == "tilt: lost load"


def test_the_command_writes_json_and_chart(tmp_path: Path) -> None:
    js, png = tmp_path / "env.json", tmp_path / "env.png"
    rc = main(["robot", "envelope", "--bottom", "0.229", "--height", "0.03,0.076",
               "--mass", "0.2", "--trials", "0", "--workers", "1", "--json", str(js),
               "--plot", str(png)])
    assert rc == 0
    data = json.loads(js.read_text())
    assert data["objects"] == 2 and data["trials"] == 0
    assert png.stat().st_size > 5_000
