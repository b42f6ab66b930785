"""Real-time process settings: SCHED_FIFO, CPU affinity, mlockall, GIL switch interval, GC.

Each setting is optional (``[realtime]`` in the config). One that cannot be applied (no
privilege, unsupported platform) is logged with the reason and the daemon goes on: the result
of every attempt is returned so the daemon can report it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import os
import sys
from dataclasses import dataclass, field

from tiltd.config import RealtimeSection

log = logging.getLogger(__name__)

_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass
class RealtimeReport:
    applied: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)

    def note(self, ok: bool, what: str) -> None:
        (self.applied if ok else self.failed).append(what)
        if ok:
            log.info("realtime: %s", what)
        else:
            log.warning("realtime: could not apply %s", what)


def apply_process_settings(rt: RealtimeSection) -> RealtimeReport:
    """Affinity, SCHED_FIFO, mlockall and the switch interval, each as configured."""
    report = RealtimeReport()
    if rt.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(rt.cpu_affinity))
            report.note(True, f"cpu_affinity {sorted(rt.cpu_affinity)}")
        except (OSError, AttributeError, ValueError) as exc:
            report.note(False, f"cpu_affinity {sorted(rt.cpu_affinity)} ({exc})")
    if rt.sched_fifo:
        try:
            # Only the calling thread (the event loop's) gets the policy: helper threads
            # (zenoh, recorder) started later inherit it, so set it after they exist when
            # that matters; the daemon calls this after building its helpers.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.priority))
            report.note(True, f"SCHED_FIFO priority {rt.priority}")
        except (OSError, AttributeError) as exc:
            report.note(False, f"SCHED_FIFO priority {rt.priority} ({exc})")
    if rt.mlockall:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            report.note(True, "mlockall")
        except (OSError, AttributeError) as exc:
            report.note(False, f"mlockall ({exc})")
    if rt.switch_interval_us > 0:
        sys.setswitchinterval(rt.switch_interval_us * 1e-6)
        report.note(True, f"GIL switch interval {rt.switch_interval_us} us")
    return report


def freeze_gc(rt: RealtimeSection, report: RealtimeReport) -> bool:
    """After start-up: move everything alive to the permanent generation and turn automatic
    collection off; the loop then collects in its slack. Returns True if applied."""
    if not rt.gc_freeze:
        return False
    gc.collect()
    gc.freeze()
    gc.disable()
    report.note(True, f"gc frozen ({gc.get_freeze_count()} objects), collections in slack")
    return True


def unfreeze_gc() -> None:
    gc.enable()
    gc.unfreeze()
