"""The teleop pick harness against the fake daemon (the real one: test_pick_by_hand.py)."""

from __future__ import annotations

import asyncio

import pytest

from tests.teleop.harness import served
from tests.teleop.pick_harness import run_teleop_pick

FAKE_SCRIPT = """take
mode pos_t
jog m2_torque -1
jog m2_torque -1
jog m2_torque -1
jog m1_pos +1
jog m1_pos +1
jog m1_pos +1
jog m1_pos +1
jog m1_pos +1
mode pos_pos
jog m2_pos -1
jog m2_pos -1
jog m1_pos +1
release-control
"""


def test_by_hand_script_counts_commands(tmp_path) -> None:  # type: ignore[no-untyped-def]
    script = tmp_path / "by_hand.txt"
    script.write_text(FAKE_SCRIPT)

    async def body() -> None:
        async with served() as (server, fake, ep):
            run = await asyncio.wait_for(asyncio.to_thread(run_teleop_pick, ep, script), 90)
            assert run.returncode == 0, run.stderr
            # take + 11 jogs + 2 mode switches + release-control; the fake clamps tau2 at -0.3 N m.
            assert (run.sent, run.refused) == (15, 0)
            assert fake.tau2_nm == pytest.approx(-0.3) and fake.mode == "pos_pos"
            assert fake.q1_rad == pytest.approx(0.24) and fake.q2_rad == pytest.approx(-0.08)
            assert server.counters["accepted_jog"] == 11
    asyncio.run(asyncio.wait_for(body(), 120))


def test_wait_phase_times_out_with_a_reason(tmp_path) -> None:  # type: ignore[no-untyped-def]
    async def body() -> None:
        async with served() as (_server, fake, ep):
            script = tmp_path / "s.txt"
            script.write_text("take\nphase tilt\nwait phase tilt 5\nwait phase hold 0.3\n")
            run = await asyncio.wait_for(asyncio.to_thread(run_teleop_pick, ep, script), 90)
            assert run.returncode == 1 and "phase 'hold' not reached" in run.stderr
            assert fake.phase == "tilt"
    asyncio.run(asyncio.wait_for(body(), 120))
