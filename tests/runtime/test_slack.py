"""The slack gate: helper threads (the recorder's writer) do their Python between ticks."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from tests.runtime.fakes import FakeMotors
from tests.runtime.test_loop import make_loop
from tiltd import names
from tiltd.motor.clock import WallClock
from tiltd.record.writer import Recorder
from tiltd.runtime.slack import SlackGate
from tiltd.runtime.wake import make_waker


def test_gate_opens_for_the_slack_minus_the_guard_and_shuts_by_itself() -> None:
    gate = SlackGate(guard_ns=300_000)
    assert gate.is_open()                       # open until a loop arms it
    gate.shut()
    assert not gate.is_open()
    now = time.monotonic_ns()
    gate.open_until(now + 200_000)              # less slack than the guard: stays shut
    assert not gate.is_open()
    gate.open_until(now + 10_000_000_000)       # 10 s of slack
    assert gate.is_open() and gate.wait_open(0.0)
    gate.open_until(time.monotonic_ns() - 600_000)   # a window already over
    assert not gate.is_open()
    gate.release()
    assert gate.is_open() and gate.windows == 3
    with pytest.raises(ValueError, match="guard_ns"):
        SlackGate(-1)


def test_wait_open_times_out_and_counts_when_the_loop_leaves_no_slack() -> None:
    gate = SlackGate(guard_ns=0)
    gate.shut()
    assert gate.wait_open(0.01) is False
    assert gate.waits == 1 and gate.forced == 1


def test_a_waiting_helper_wakes_when_the_loop_opens_a_window() -> None:
    gate = SlackGate(guard_ns=0)
    gate.shut()
    woke: list[bool] = []
    t = threading.Thread(target=lambda: woke.append(gate.wait_open(5.0)))
    t.start()
    time.sleep(0.05)
    gate.open_until(time.monotonic_ns() + 10_000_000_000)
    t.join(5.0)
    assert woke == [True] and gate.forced == 0


def test_the_wall_clock_loop_opens_a_window_every_tick_and_releases_at_the_end() -> None:
    clock = WallClock()
    waker = make_waker("timerfd", 100)
    gate = SlackGate(guard_ns=200_000)
    loop = make_loop(clock, FakeMotors(clock, {1: 0.0, 2: 0.0}), waker=waker,
                     stop_ramp_s=0.01, slack_gate=gate)
    seen: list[bool] = []
    loop.add_sink(lambda record: seen.append(gate.is_open()))
    try:
        asyncio.run(asyncio.wait_for(loop.run(0.1), 20.0))
    finally:
        waker.close()
    # during the tick's own work (the sinks run in it) the gate is shut; after each tick that
    # ended in time the loop opened one; after the stop it is open for good
    assert seen and not any(seen)
    assert 0 < gate.windows <= loop.stats.ticks
    assert gate.is_open()


def test_the_recorder_writes_only_through_the_gate(tmp_path) -> None:
    gate = SlackGate(guard_ns=0)
    gate.shut()
    rec = Recorder(tmp_path / "gated.mcap")
    rec.gate = gate
    rec.record(names.TOPIC_ESTIMATE, 1, {"t_ns": 1, "theta_rad": 0.1, "delta_m": 0.0})
    time.sleep(0.005)
    assert rec.stats.written == 0                # shut, and not yet timed out
    gate.open_until(time.monotonic_ns() + 10_000_000_000)
    deadline = time.monotonic() + 5.0
    while rec.stats.written == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rec.stats.written == 1
    gate.shut()
    # no window at all: written after the timeout
    rec.record(names.TOPIC_ESTIMATE, 2, {"t_ns": 2, "theta_rad": 0.2, "delta_m": 0.0})
    rec.close(timeout_s=10.0)
    assert rec.stats.written >= 2 and gate.forced >= 1
