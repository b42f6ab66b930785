"""Ride through sparse reply loss, while a motor that stops answering still faults: the
windowed missed-reply rule (tiltd.motor.bus)."""

from __future__ import annotations

import random

import pytest

from tests.motor.rig import rig, run
from tiltd.errors import MotorFault
from tiltd.motor.codec import MotorCommand
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import WINDOW, MotorSpec, MotorTracker
from tiltd_sim.faults import FaultConfig

HOLD = {1: MotorCommand(0.0, 0.0, 100.0, 2.4), 2: MotorCommand(0.0, 0.0, 100.0, 2.4)}


def test_the_limit_is_max_missed_on_a_clean_link_and_grows_with_the_loss() -> None:
    t = MotorTracker(MotorSpec(1, load_profile("ht8108-j6-mit")))
    assert t.miss_limit(5) == 5
    rng = random.Random(1)
    for _ in range(WINDOW):
        t.record_exchange(rng.random() < 0.10)
    assert 6 <= t.miss_limit(5) <= 8
    for _ in range(WINDOW):
        t.record_exchange(rng.random() < 0.30)
    assert t.miss_limit(5) == 10                     # never above 2 * max_missed
    for _ in range(WINDOW):
        t.record_exchange(False)
    assert t.window_missed == 0 and t.miss_limit(5) == 5


def _dies_after(loss: float, ticks: int) -> tuple[int, int]:
    """(ticks run before the fault, missed in a row at the fault) with a motor dying."""
    async def go() -> tuple[int, int]:
        with rig(faults=FaultConfig(drop_reply_p=loss), seed=5, max_missed=5) as r:
            await r.bus.start()
            await r.tick(HOLD, ticks)                     # sparse loss: no fault
            r.sim.set_faults(FaultConfig(drop_reply_p=loss, dead_motors=frozenset({2})))
            n = 0
            with pytest.raises(MotorFault) as err:
                while n < 100:
                    n += 1
                    await r.tick(HOLD)
            assert err.value.motor == 2 and err.value.reason == "missed"
            missed = r.bus.trackers[2].missed
            await r.bus.stop()
            return n, missed
    return run(go(), 120.0)


def test_a_dead_motor_on_a_clean_link_faults_within_max_missed_periods() -> None:
    n, missed = _dies_after(0.0, 50)
    assert n == 5 and missed == 5


def test_ten_percent_loss_rides_through_and_a_dead_motor_still_faults() -> None:
    n, missed = _dies_after(0.10, 3000)     # 3000 ticks at 10 % loss: no fault
    assert missed <= 10 and n <= 10
