"""A recording process killed with SIGKILL loses at most ~100 ms; the rest is recovered.

The loss has two parts: what was still in the recorder's queue (the writer thread behind the
tick; large only when the machine starves the process) and what the writer had written into
the open chunk since the last flush (bounded by ``flush_interval_s``). The test bounds the
second part by 100 ms and the whole loss by 1 s, and prints both.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

from tiltd import names
from tiltd.record.reader import read_log
from tiltd.record.recover import recover

REPO = Path(__file__).resolve().parents[2]
LOSS_BOUND_MS = 100.0      # the target with the default flush_interval_s = 0.05
TOTAL_BOUND_MS = 1000.0    # including the queue, on a loaded shared machine


def _progress(path: Path) -> tuple[int, int]:
    handed, written = struct.unpack("<qq", path.read_bytes()[:16])
    return int(handed), int(written)


def test_sigkill_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    progress = tmp_path / "progress"
    progress.write_bytes(b"\0" * 16)
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    child = subprocess.Popen([sys.executable, "-m", "tests.record.sigkill_child", str(out),
                              str(progress)], cwd=REPO, env=env, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30.0
        first = 0
        while time.monotonic() < deadline:
            t = _progress(progress)[0]
            if t and not first:
                first = t
            if first and t - first >= 1_500_000_000:     # 1.5 s of recording
                break
            assert child.poll() is None, child.stderr.read() if child.stderr else ""
            time.sleep(0.02)
        else:
            raise AssertionError("child never recorded 1.5 s")
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
        if child.stderr:
            child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    last_handed_ns, last_written_ns = _progress(progress)

    fixed = tmp_path / "fixed.mcap"
    result = recover(out, fixed)
    assert not result.was_complete
    log = read_log(fixed)
    ticks = [m.message for m in log.topic(names.TOPIC_TICK)]
    assert ticks, "nothing survived"
    # every tick up to the last survivor is there, in order, from tick 0
    assert [t["tick"] for t in ticks] == list(range(len(ticks)))
    loss_ms = (last_handed_ns - ticks[-1]["t_ns"]) / 1e6
    unflushed_ms = max(0.0, (last_written_ns - ticks[-1]["t_ns"]) / 1e6)
    print(f"SIGKILL: lost {loss_ms:.1f} ms of ticks, {unflushed_ms:.1f} ms of them written but "
          f"not flushed ({len(ticks)} survived)")
    assert unflushed_ms <= LOSS_BOUND_MS, f"lost {unflushed_ms:.1f} ms of written ticks"
    assert 0.0 <= loss_ms <= TOTAL_BOUND_MS, f"lost {loss_ms:.1f} ms of ticks"
    # the other per-tick topics survived up to about the same tick
    states = log.topic(names.TOPIC_MOTOR_STATE)
    assert abs(states[-1].message["tick"] - ticks[-1]["tick"]) <= 2
    assert log.metadata["tiltd.controller"]["factory"] == "toy"
