"""The recorder in its own process: the same log, every tick after a SIGKILL of the core, a
restart with its gap logged, a recording failure ending the run safely."""

from __future__ import annotations

import asyncio
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from tests.runtime.fakes import FakeBus
from tiltd import names
from tiltd.config import load_config
from tiltd.errors import RecordError
from tiltd.motor.clock import WallClock
from tiltd.record import service
from tiltd.record.info import log_info
from tiltd.record.reader import read_log
from tiltd.runtime.daemon import Daemon
from tiltd.runtime.sdnotify import Notifier

ROOT = Path(__file__).resolve().parents[2]


def _cfg(tmp_path: Path, *extra: str) -> Any:
    return load_config(environ={}, overrides=[
        "control.wake=sleep", "control.rate_hz=500", "zenoh.enabled=false",
        f'record.dir="{tmp_path}"', "control.stop_ramp_s=0.02", *extra])


def _ticks(path: Path) -> list[int]:
    return [m.message["tick"] for m in read_log(path).topic(names.TOPIC_TICK)]


def _fake_daemon(tmp_path: Path) -> Daemon:
    clock = WallClock()
    return Daemon(_cfg(tmp_path), motors=FakeBus(clock, {1: 0.0, 2: 0.0}), clock=clock,
                  notifier=Notifier({}), install_signals=False, parts=(service.attach,))


def test_a_wall_clock_run_is_logged_by_the_recorder_process_and_replays_exactly(
        tmp_path: Path) -> None:
    from tiltd.app import build_daemon
    from tiltd.record.replay import check_log
    from tiltd_sim.deploy import build_motors

    cfg = load_config(None, environ={}, overrides=[
        'sim.plant="inertia"', "zenoh.enabled=false", f'record.dir="{tmp_path}"',
        "control.stop_ramp_s=0.05"])
    d = build_daemon(cfg, notifier=Notifier({}), install_signals=False, deploy=build_motors)
    assert asyncio.run(asyncio.wait_for(d.run(1.0), 120)) == 0, d.error
    summary = d.report()["recorder"]
    assert summary["service"] == "process" and summary["restarts"] == 0
    (path,) = tmp_path.glob("tiltd-*.mcap")
    assert summary["files"] == [str(path)]
    info = log_info(path)
    assert info.complete and info.dropped == 0
    ticks = _ticks(path)
    assert ticks == list(range(d.loop.stats.ticks))            # every tick, in order
    log = read_log(path)
    outcome = log.metadata_json("tiltd.outcome")
    assert outcome["exit"]["error"] is None and outcome["ticks"] == len(ticks)
    assert log.metadata["tiltd.controller"]["factory"] == "pick"
    assert log.topic(names.TOPIC_CAN_RAW) and log.topic(names.TOPIC_TF)
    result = check_log(str(path))
    assert result.ok and result.ticks_checked + result.ticks_overridden == len(ticks), result


def test_a_dead_recorder_is_restarted_and_the_gap_logged(tmp_path: Path) -> None:
    daemon = _fake_daemon(tmp_path)

    async def body() -> int:
        run = asyncio.create_task(daemon.run(None))
        for _ in range(600):
            if daemon.loop is not None and daemon.loop.stats.ticks > 200:
                break
            await asyncio.sleep(0.05)
        core = daemon.recorder                              # type: ignore[attr-defined]
        core.process.kill()
        for _ in range(600):
            if core.restarts == 1 and core.process is not None and core.process.alive():
                break
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.5)
        daemon.loop.request_stop("test over")
        return await asyncio.wait_for(run, 30)

    assert asyncio.run(asyncio.wait_for(body(), 120)) == 0, daemon.error
    summary = daemon.report()["recorder"]
    assert summary["restarts"] == 1 and len(summary["files"]) == 2
    events = [e for e in daemon.loop.events if e.kind == "recorder_restarted"]
    assert len(events) == 1 and "died" in events[0].detail
    second = Path(summary["files"][1])
    assert log_info(second).complete                       # the new file closed cleanly
    ticks = _ticks(second)
    assert ticks and ticks[-1] == daemon.loop.stats.ticks - 1
    assert ticks == list(range(ticks[0], ticks[-1] + 1))
    log = read_log(second)
    (gap,) = [m.message for m in log.topic(names.TOPIC_EVENTS)
              if m.message["kind"] == "recorder_gap"]
    assert gap["detail"]["first_tick_here"] == ticks[0]
    assert gap["detail"]["previous_file"] == summary["files"][0]
    assert gap["detail"]["gap_ticks"] == ticks[0] - gap["detail"]["last_tick_taken"] - 1
    assert any(m.message["kind"] == "recorder_restarted" for m in log.topic(names.TOPIC_EVENTS))
    # the new file replays on its own, from its first state snapshot
    from tiltd.record.replay import check_log

    assert any("state" in m.message for m in log.topic(names.TOPIC_TICK))
    assert check_log(str(second)).ok


def test_a_sigkilled_core_loses_no_tick(tmp_path: Path) -> None:
    """The core (a child here) is SIGKILLed; the recorder still closes a log holding every
    tick the core had handed over, up to the last one."""
    code = textwrap.dedent(f"""
        import asyncio, sys
        sys.path.insert(0, {str(ROOT)!r})
        from tests.record.test_record_process import _fake_daemon
        from pathlib import Path
        d = _fake_daemon(Path({str(tmp_path)!r}))
        marks = open({str(tmp_path / "ticks")!r}, "w")
        def sink(record):
            if record.tick % 50 == 0:
                marks.write(f"{{record.tick}}\\n"); marks.flush()
        d.extras.sinks.append(sink)
        asyncio.run(d.run(None))
    """)
    core = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90
        marks: list[str] = []
        while time.monotonic() < deadline and core.poll() is None:
            if (tmp_path / "ticks").exists():
                marks = (tmp_path / "ticks").read_text().split()
                if len(marks) >= 4:
                    break
            time.sleep(0.05)
        assert len(marks) >= 4, core.stderr.read().decode()[-2000:] if core.poll() else ""
        os.kill(core.pid, signal.SIGKILL)
        core.wait(10)
    finally:
        if core.poll() is None:
            core.kill()
    last_mark = int((tmp_path / "ticks").read_text().split()[-1])
    for _ in range(400):                                 # the recorder finishes on its own
        files = sorted(tmp_path.glob("tiltd-*.mcap"))
        if files and log_info(files[0]).complete:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"no closed log in {tmp_path}")
    ticks = _ticks(files[0])
    assert ticks[0] == 0 and ticks == list(range(len(ticks)))
    assert ticks[-1] >= last_mark           # every tick the core had written before the kill
    outcome = read_log(files[0]).metadata_json("tiltd.outcome")
    assert "without closing the log" in outcome["exit"]["reason"]


def test_a_recording_failure_in_the_process_ends_the_run_in_a_safe_stop(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A file size limit (as a full disk: the write fails) mid-run: the recorder reports it,
    the daemon stops under control with the error, exit 1."""
    from tiltd.record import process

    start = process.start_service

    def limited(*args: Any, **kwargs: Any) -> Any:
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, hard))   # the child inherits it
        try:
            return start(*args, **kwargs)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))

    monkeypatch.setattr(process, "start_service", limited)
    daemon = _fake_daemon(tmp_path)
    code = asyncio.run(asyncio.wait_for(daemon.run(60.0), 120))
    assert code == 1
    assert isinstance(daemon.error, RecordError) and "recording failed" in str(daemon.error)
    assert "recording failed" in daemon.stop_reason
    assert daemon.loop is not None and daemon.loop.stats.ticks < 500 * 50   # stopped early
    assert daemon.motors.calls[-1] == "stop"                     # type: ignore[attr-defined]
    assert daemon.report()["recorder"]["restarts"] == 0          # a failure is not restarted
    assert json.loads(json.dumps(daemon.report()))["exit"]["error"].startswith("RecordError")
