"""The tick journal: a process that drains the core's ring, survives the core, restarts."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from mcap.reader import make_reader

from tests.runtime.fakes import FakeBus
from tiltd.config import load_config
from tiltd.motor.clock import WallClock
from tiltd.runtime.daemon import Daemon
from tiltd.runtime.journal import TOPIC
from tiltd.runtime.sdnotify import Notifier


def read_ticks(path: Path) -> list[int]:
    with path.open("rb") as fh:           # the seeking reader refuses an unclosed file
        return [json.loads(m.data)["tick"]
                for _s, _c, m in make_reader(fh).iter_messages(topics=[TOPIC])]


def journal_cfg(tmp_path: Path, *extra: str):  # type: ignore[no-untyped-def]
    return load_config(environ={}, overrides=[
        "control.wake=sleep", "control.rate_hz=500", "zenoh.enabled=false",
        "record.journal=true", f'record.dir="{tmp_path}"', "control.stop_ramp_s=0.02",
        *extra])


def test_journal_holds_every_tick_of_a_run(tmp_path: Path) -> None:
    from tiltd.runtime import journal

    cfg = journal_cfg(tmp_path)
    clock = WallClock()
    daemon = Daemon(cfg, motors=FakeBus(clock, {1: 0.0, 2: 0.0}), clock=clock,
                    notifier=Notifier({}), install_signals=False, parts=(journal.attach,))
    assert asyncio.run(asyncio.wait_for(daemon.run(1.0), 60)) == 0
    files = daemon.journal.files                      # type: ignore[attr-defined]
    assert len(files) == 1
    ticks = read_ticks(files[0])
    assert ticks == list(range(daemon.loop.stats.ticks))


def test_a_dead_journal_is_restarted_on_a_new_file(tmp_path: Path) -> None:
    from tiltd.runtime import journal

    cfg = journal_cfg(tmp_path)
    clock = WallClock()
    daemon = Daemon(cfg, motors=FakeBus(clock, {1: 0.0, 2: 0.0}), clock=clock,
                    notifier=Notifier({}), install_signals=False, parts=(journal.attach,))

    async def body() -> int:
        run = asyncio.create_task(daemon.run(None))
        sink = None
        for _ in range(600):
            sink = getattr(daemon, "journal", None)
            if sink is not None and sink.process is not None and daemon.loop is not None \
                    and daemon.loop.stats.ticks > 50:
                break
            await asyncio.sleep(0.05)
        assert sink is not None and sink.process is not None
        sink.process.kill()
        for _ in range(600):
            if sink.restarts == 1 and sink.process is not None and sink.process.alive():
                break
            await asyncio.sleep(0.05)
        assert sink.restarts == 1
        await asyncio.sleep(0.3)
        daemon.loop.request_stop("test over")
        return await asyncio.wait_for(run, 30)

    assert asyncio.run(asyncio.wait_for(body(), 90)) == 0
    files = daemon.journal.files                      # type: ignore[attr-defined]
    assert len(files) == 2
    second = read_ticks(files[1])                     # the second file closed cleanly
    assert second and second[-1] == daemon.loop.stats.ticks - 1
    assert second == list(range(second[0], second[-1] + 1))


def test_a_sigkilled_core_loses_no_tick(tmp_path: Path) -> None:
    """The core (a child here) is SIGKILLed; the journal still closes a file holding every
    tick the core had written, up to the last one."""
    code = textwrap.dedent(f"""
        import asyncio, sys
        from tiltd.config import load_config
        from tiltd.motor.clock import WallClock
        from tiltd.runtime import journal
        from tiltd.runtime.daemon import Daemon
        from tiltd.runtime.sdnotify import Notifier
        sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})
        from tests.runtime.fakes import FakeBus
        cfg = load_config(environ={{}}, overrides=[
            "control.wake=sleep", "control.rate_hz=500", "zenoh.enabled=false",
            "record.journal=true", 'record.dir="{tmp_path}"'])
        clock = WallClock()
        ticks_file = open({str(tmp_path / "ticks")!r}, "w")
        d = Daemon(cfg, motors=FakeBus(clock, {{1: 0.0, 2: 0.0}}), clock=clock,
                   notifier=Notifier({{}}), install_signals=False, parts=(journal.attach,))
        def sink(record):
            # marks only once the journal process is up (ticks before that wait in the ring)
            up = getattr(d, "journal", None) is not None and d.journal.process is not None
            if up and record.tick % 50 == 0:
                ticks_file.write(f"{{record.tick}}\\n"); ticks_file.flush()
        d.extras.sinks.append(sink)
        asyncio.run(d.run(None))
    """)
    core = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        marks: list[str] = []
        while time.monotonic() < deadline:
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
    files = []
    not_yet: Exception | None = None
    for _ in range(200):                               # the journal finishes on its own
        files = sorted(tmp_path.glob("journal-*.mcap"))
        if files:
            try:
                ticks = read_ticks(files[0])
                break
            except Exception as exc:  # noqa: BLE001 - not closed yet
                not_yet = exc
        time.sleep(0.05)
    else:
        raise AssertionError(f"no closed journal in {tmp_path}: {files} ({not_yet!r})")
    assert ticks[0] == 0 and ticks == list(range(len(ticks)))
    assert ticks[-1] >= last_mark            # every tick the core had written before the kill
