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


class _Telemetry:
    """A stand-in client: ``latest_telemetry`` plays samples (t_ns, fastest |dq|) in order."""

    def __init__(self, samples: list[tuple[int, float]]) -> None:
        self.samples = list(samples)
        self.served = 0

    def latest_telemetry(self) -> dict[str, object] | None:
        if not self.samples:
            return None
        t_ns, dq = self.samples.pop(0)
        self.served += 1
        return {"t_ns": t_ns, "motors": {"1": {"dq_rad_s": dq}, "2": {"dq_rad_s": -dq / 2}}}


def test_wait_still_counts_the_daemons_clock() -> None:
    from tiltd.teleop.script import ScriptError, execute
    ms = 1_000_000
    # moving, then still for 150 ms (not enough), a twitch, then still for 200 ms: done there
    samples = ([(i * 10 * ms, 0.5) for i in range(5)]
               + [(50 * ms + i * 10 * ms, 0.001) for i in range(16)] + [(210 * ms, 0.05)]
               + [(220 * ms + i * 10 * ms, 0.001) for i in range(21)]
               + [(430 * ms + i * 10 * ms, 0.001) for i in range(50)])
    client = _Telemetry(samples)
    assert execute(client, "wait still 5") is None  # type: ignore[arg-type]
    assert client.served == 5 + 16 + 1 + 21          # returned at the 200 ms mark, not before
    with pytest.raises(ScriptError, match="not still"):
        execute(_Telemetry([(i * ms, 0.3) for i in range(30)]), "wait still 0.3")  # type: ignore[arg-type]
