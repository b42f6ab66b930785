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
    """What holds for the whole process, applied at start: mlockall, the switch interval."""
    report = RealtimeReport()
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


def apply_loop_thread_settings(rt: RealtimeSection, report: RealtimeReport) -> None:
    """CPU affinity and SCHED_FIFO for the calling thread (the event loop's), applied just
    before the loop starts, after the helper threads (CAN reader, recorder, zenoh) exist.

    On Linux both calls act on the calling thread only. SCHED_FIFO is set with
    ``SCHED_RESET_ON_FORK`` so that threads started later (executor, zenoh) run as ordinary
    threads instead of inheriting the loop's priority and competing with it. Threads started
    later do inherit the affinity.
    """
    if rt.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(rt.cpu_affinity))
            report.note(True, f"cpu_affinity {sorted(rt.cpu_affinity)}")
        except (OSError, AttributeError, ValueError) as exc:
            report.note(False, f"cpu_affinity {sorted(rt.cpu_affinity)} ({exc})")
    if rt.sched_fifo:
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(rt.priority))
            report.note(True, f"SCHED_FIFO priority {rt.priority} (loop thread)")
        except (OSError, AttributeError) as exc:
            report.note(False, f"SCHED_FIFO priority {rt.priority} ({exc})")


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
