"""Real-time settings: each optional, a refused one is reported and the daemon goes on."""

from __future__ import annotations

import gc
import logging
import os
import sys

import pytest

from tiltd.config import RealtimeSection
from tiltd.runtime.rt import (
    apply_loop_thread_settings,
    apply_process_settings,
    freeze_gc,
    unfreeze_gc,
)


def test_refused_setting_is_reported_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    before = os.sched_getaffinity(0)
    with caplog.at_level(logging.WARNING):
        report = apply_process_settings(RealtimeSection(cpu_affinity=(4096,), gc_freeze=False))
        apply_loop_thread_settings(RealtimeSection(cpu_affinity=(4096,)), report)
    assert report.applied == []
    assert len(report.failed) == 1 and report.failed[0].startswith("cpu_affinity [4096]")
    assert "could not apply cpu_affinity" in caplog.text
    assert os.sched_getaffinity(0) == before


def test_switch_interval_and_affinity_apply() -> None:
    interval, affinity = sys.getswitchinterval(), os.sched_getaffinity(0)
    try:
        cpu = min(affinity)
        rt = RealtimeSection(cpu_affinity=(cpu,), switch_interval_us=100)
        report = apply_process_settings(rt)
        apply_loop_thread_settings(rt, report)
        assert report.failed == []
        assert sys.getswitchinterval() == pytest.approx(100e-6, abs=2e-6)   # us-rounded
        assert os.sched_getaffinity(0) == {cpu}
    finally:
        sys.setswitchinterval(interval)
        os.sched_setaffinity(0, affinity)


def test_gc_freeze_and_unfreeze() -> None:
    report = apply_process_settings(RealtimeSection())
    try:
        assert freeze_gc(RealtimeSection(gc_freeze=True), report)
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        assert any("gc frozen" in a for a in report.applied)
    finally:
        unfreeze_gc()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert not freeze_gc(RealtimeSection(gc_freeze=False), report)
