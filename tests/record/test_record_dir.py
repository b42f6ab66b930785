"""``record.dir`` is always a directory, and no run overwrites another's log."""

from __future__ import annotations

from pathlib import Path

import pytest

from tiltd.config import RecordSection
from tiltd.errors import RecordError
from tiltd.record.runlog import open_run_log
from tiltd.record.writer import new_log_path


def _write(section: RecordSection, n: int) -> Path:
    rec = open_run_log(section, config={"run": n})
    assert rec is not None
    rec.record("/tiltd/test", 1, {"n": n})
    rec.close()
    return rec.stats.files[0]


def test_a_dir_with_a_dot_is_a_directory_and_runs_never_overwrite(tmp_path: Path) -> None:
    section = RecordSection(dir=str(tmp_path / "logs.v2"))
    paths = [_write(section, n) for n in range(3)]        # three runs within one second
    assert (tmp_path / "logs.v2").is_dir()
    assert len(set(paths)) == 3 and all(p.parent == tmp_path / "logs.v2" for p in paths)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)


def test_a_file_in_the_way_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "logs"
    blocker.write_text("not a directory")
    with pytest.raises(RecordError, match="not a directory"):
        new_log_path(blocker)
    assert blocker.read_text() == "not a directory"        # nothing lost


def test_a_recording_failure_ends_the_run_in_a_safe_stop_with_the_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Disk full mid-run: the run does not go on unlogged."""
    import asyncio
    import errno

    from tiltd.config import load_config
    from tiltd.record import mcapfile, service
    from tiltd.runtime.daemon import Daemon
    from tiltd.runtime.sdnotify import Notifier
    from tiltd_sim.deploy import build_motors

    calls = {"n": 0}
    add = mcapfile.McapFile.add

    def full_after_a_while(self: object, *args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] > 100:
            raise OSError(errno.ENOSPC, "No space left on device")
        return add(self, *args, **kwargs)

    monkeypatch.setattr(mcapfile.McapFile, "add", full_after_a_while)
    cfg = load_config(None, environ={}, overrides=[
        'sim.plant="inertia"', "zenoh.enabled=false", "control.wake=sleep",
        f'record.dir="{tmp_path / "logs"}"', "control.stop_ramp_s=0.05",
        'record.service="inline"'])   # the in-process writer (the process: test_record_process)
    daemon = Daemon(cfg, notifier=Notifier({}), install_signals=False, deploy=build_motors,
                    parts=(service.attach,))
    code = asyncio.run(asyncio.wait_for(daemon.run(10.0), 60.0))     # wall clock
    assert code == 1
    assert isinstance(daemon.error, RecordError) and "No space left" in str(daemon.error)
    assert "recording failed" in daemon.stop_reason
    assert daemon.loop is not None and daemon.loop.stats.ticks < 9000    # stopped early
    assert daemon.deployment.sim_motor_mode() == {1: False, 2: False}
