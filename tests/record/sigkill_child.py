"""Child process of the SIGKILL test: record the toy run at 1 kHz wall time until killed.

Usage: python -m tests.record.sigkill_child OUT.mcap PROGRESS_FILE
After every tick the child writes two int64 into PROGRESS_FILE (memory-mapped): the tick's
t_ns (wall clock) and the newest t_ns the writer thread had written, so the parent knows what
had been handed to the recorder, and what the writer had taken from the queue, at the kill.
"""

from __future__ import annotations

import mmap
import struct
import sys
import time

from tests.record.toy import ToyRun
from tiltd.config import RecordSection
from tiltd.record.writer import Recorder


def main(out: str, progress: str) -> None:
    with open(progress, "r+b") as f:
        mem = mmap.mmap(f.fileno(), 16)
    rec = Recorder(out, RecordSection(),
                   metadata={"tiltd.controller": {"factory": "toy"}})
    run = ToyRun(rec)
    period_ns = 1_000_000
    next_ns = time.time_ns()
    while True:
        t_ns = time.time_ns()
        run.tick(t_ns)
        mem[:16] = struct.pack("<qq", t_ns, rec.last_written_t_ns or 0)
        next_ns += period_ns
        delay = (next_ns - time.time_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
        else:
            next_ns = time.time_ns()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
