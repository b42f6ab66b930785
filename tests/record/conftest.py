"""Fixtures of the recording tests: toy run logs written through the real Recorder."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.record import toy
from tiltd.config import RecordSection
from tiltd.record.writer import Recorder

ToyLog = Callable[..., Path]


@pytest.fixture
def toy_log(tmp_path: Path) -> ToyLog:
    """Make a toy run log: ``toy_log(name, n_ticks=..., controller=..., metadata=...)``."""

    def make(name: str = "run", n_ticks: int = 1500, controller: toy.ToyController | None = None,
             metadata: dict[str, Any] | None = None, success: bool = True,
             **options: Any) -> Path:
        meta = {"tiltd.controller": {"factory": "toy"},
                "tiltd.config": {"toy": {}}}
        meta.update(metadata or {})
        path = tmp_path / f"{name}.mcap"
        options.setdefault("validate", False)    # schema checks cost ~10x the write
        rec = Recorder(path, RecordSection(**options), metadata=meta,
                       attachments={"config.toml": "[robot]\nname = \"palm\"\n"})
        toy.simulate(rec, n_ticks, controller, success=success)
        stats = rec.close()
        assert stats.dropped == 0
        return path

    return make
